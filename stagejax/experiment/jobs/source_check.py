"""The source-check job (OUT/pretrain/quality): the source checkpoint as the direct fine-tune's
step 0, with every interface of the run; what is measured, the programs and the files are
`experiment.source_quality`'s."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from stagejax import rollout
from stagejax._host import fmt_seconds, select_devices
from stagejax.config import INTERFACE_LABELS
from stagejax.experiment import artifacts as art
from stagejax.experiment import source_quality
from stagejax.experiment.jobs.evaluate import run_inputs
from stagejax.experiment.jobs.sources import Sources
from stagejax.rollout.evaluation import stack_params
from stagejax.sim.tasks import libero_goal_names


def check_source(src: Sources, source: Path, progress_ckpt: Path, dest: Path, *, log,
                 devices: int | None = None) -> dict:
    """OUT/pretrain/quality's files (source_quality.json and .md) for `src`'s run: the source
    checkpoint `source` with each interface, the pointer driven by `progress_ckpt`. Returns
    the figures for timings.json."""
    cfg = source_quality.check_config(src.cfg)
    check_src = dataclasses.replace(src, cfg=cfg)  # same demos, annotation and cache
    inputs = run_inputs(check_src, source, progress_ckpt)  # the fine-tune's step-0 inputs
    scene = check_src.scene()
    wanted = source_quality.check_interfaces(cfg)
    programs = source_quality.check_programs(cfg)
    kwargs = {"n_envs": cfg.rollout.n_envs, "devices": select_devices(devices), "log": log}
    per_interface, t0, seconds = {}, time.perf_counter(), []
    for j, members in enumerate(programs):
        t_program = time.perf_counter()
        if len(members) == 1:
            recs = [rollout.evaluate(scene, inputs.agent(members[0]), cfg, cfg.rollout.tasks,
                                     cfg.rollout.episodes_per_task,
                                     label=f"source check {members[0]}", **kwargs)]
        else:  # the cells' group program, the source in every member's place
            agent = rollout.Agent(policy_params=stack_params([inputs.params] * len(members)),
                                  progress_params=inputs.progress_params,
                                  interface=list(members), prompts=inputs.prompts,
                                  norm_stats=inputs.norm_stats, views=inputs.views)
            recs = rollout.evaluate_many(scene, agent, cfg, cfg.rollout.tasks,
                                         cfg.rollout.episodes_per_task,
                                         label=f"source check x{len(members)}", **kwargs)
        seconds.append(time.perf_counter() - t_program)
        elapsed, left = time.perf_counter() - t0, len(programs) - j - 1
        # the first program carries the compile: the rate starts after it (as `drive`'s)
        eta = 0.0 if not left else (sum(seconds[1:]) / j * left if j else None)
        for name, rec in zip(members, recs):
            if name in per_interface or name not in wanted:
                continue  # a duplicate member of a grouped program
            per_interface[name] = (rec.task_id, rec.success,
                                   source_quality.first_subgoal_done(rec.task_id,
                                                                     rec.goal_terms_ever))
            row = source_quality.result(cfg, {name: per_interface[name]}, _goal_names(cfg))
            log(f"[source check] {len(per_interface)}/{len(wanted)} step 0, "
                + source_quality.summary_line(name, row["results"][name],
                                              INTERFACE_LABELS[name])
                + f" | {fmt_seconds(elapsed)} elapsed, ETA {fmt_seconds(eta)}")
    res = source_quality.result(cfg, per_interface, _goal_names(cfg))
    art.atomic_write_json(Path(dest) / source_quality.FILE, res)
    art.atomic_write_text(Path(dest) / source_quality.MARKDOWN, source_quality.markdown(res))
    log(source_quality.markdown(res, per_task=False).rstrip())
    return {"episodes": sum(r["whole_task"]["episodes"] for r in res["results"].values()),
            "programs": [list(m) for m in programs],
            **{f"{i}_{m}": r[m]["successes"] for i, r in res["results"].items()
               for m in source_quality.MEASURES}}


def _goal_names(cfg) -> dict:
    return {int(t): libero_goal_names(int(t)) for t in cfg.rollout.tasks}
