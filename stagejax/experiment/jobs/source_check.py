"""The source-check job (OUT/pretrain/quality): the source checkpoint as the direct fine-tune's
step 0, with every interface of the run; what is measured, the programs and the files are
`experiment.source_quality`'s."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from stagejax._host import fmt_seconds
from stagejax.config import INTERFACE_LABELS
from stagejax.experiment import artifacts as art
from stagejax.experiment import source_quality
from stagejax.experiment.jobs.evaluate import cell_inputs, run_eval
from stagejax.experiment.jobs.sources import Sources
from stagejax.sim.tasks import libero_goal_names


def check_source(src: Sources, source: Path, progress_ckpt: Path, dest: Path, *, log,
                 devices: int | None = None) -> dict:
    """OUT/pretrain/quality's files (source_quality.json and .md) for `src`'s run: the source
    checkpoint `source` with each interface, the pointer driven by `progress_ckpt`. Returns
    the figures for timings.json."""
    cfg = source_quality.check_config(src.cfg)
    check_src = dataclasses.replace(src, cfg=cfg)  # same demos, annotation and cache
    inputs = cell_inputs(check_src, [source], progress_ckpt)  # the fine-tune's step-0 inputs
    wanted = source_quality.check_interfaces(cfg)
    programs = source_quality.check_programs(cfg)
    per_interface, t0, seconds = {}, time.perf_counter(), []
    for j, members in enumerate(programs):
        # the cells' group program, the source in every member's place
        source_m = jax.tree_util.tree_map(lambda x, m=len(members): jnp.concatenate([x] * m),
                                          inputs.params)
        label = f"source check {members[0]}" if len(members) == 1 else \
            f"source check x{len(members)}"
        recs, sec = run_eval(check_src, inputs._replace(params=source_m), members, label=label,
                             log=log, devices=devices)
        seconds.append(sec)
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
