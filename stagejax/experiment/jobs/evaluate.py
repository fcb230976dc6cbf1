"""The evaluation jobs: checkpoints evaluated as one program (`run_eval`, the one
`rollout.evaluate` call; one checkpoint is the group of one), a cell's eval folder files
(`write_eval`: episodes.csv, provenance.json, summary.json, records) and its videos
(`write_videos`). What an evaluation runs with is an `EvalInputs`: the run folder's
checkpoints' (`cell_inputs`) or a standalone checkpoint's (`experiment.jobs.standalone`).
Every job takes the run's `Sources` first.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from stagejax.experiment.files import RECORDS_FILE
from stagejax import config as config_mod
from stagejax import rollout
from stagejax._host import provenance, select_devices
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment.jobs.sources import Sources
from stagejax.experiment.jobs.training import load_params, load_tokenizer
from stagejax.model import checkpoint
from stagejax.rollout import csv as rollout_csv
from stagejax.rollout import video as rollout_video
from stagejax.rollout.evaluation import EpisodeRecords, Views, stack_params


Log = Callable[[str], None]


class EvalInputs(NamedTuple):
    """What an evaluation of M checkpoints runs with: their prompts and norm stats (shared),
    their params stacked on a leading member axis (`rollout.stack_params`), the progress
    model's params (the policy's for the oracle pointer, which never runs them), the stage
    phrases (for videos) and each model's view (`rollout.Views`: the crop it was trained
    with, read from its own checkpoint; shared by the members)."""

    prompts: Any
    norm_stats: Any
    params: dict
    progress_params: dict
    phrases: list
    views: Any = Views()

    def agent(self, interfaces):
        """The `rollout.Agent` that evaluates these inputs, member j with interfaces[j]."""
        return rollout.Agent(policy_params=self.params, progress_params=self.progress_params,
                             interface=list(interfaces), prompts=self.prompts,
                             norm_stats=self.norm_stats, views=self.views)


def checkpoint_views(ckpts, progress_ckpt: Path | None):
    """The `rollout.Views` of policy checkpoints `ckpts` (evaluated as one program: they must
    share one crop) beside `progress_ckpt` (None: the oracle pointer, no progress model)."""
    crops = {float(checkpoint.view_crop(p)) for p in ckpts}
    if len(crops) != 1:
        raise ConfigError(f"checkpoints {[str(p) for p in ckpts]} were trained with different "
                          f"crops {sorted(crops)}; evaluate them apart (--eval-group cell)")
    progress_crop = 1.0 if progress_ckpt is None else checkpoint.view_crop(progress_ckpt)
    return Views(crops.pop(), progress_crop)


def cell_inputs(src: Sources, ckpts: list[Path], progress_ckpt: Path | None) -> EvalInputs:
    """EvalInputs of checkpoints of this run folder, to be evaluated as one program: the
    demos' prompts under their one tokenizer, the demos' norm stats, their params stacked."""
    fps = {load_tokenizer(p).fingerprint for p in ckpts}
    if len(fps) != 1:  # one prompt table is shared by every member
        raise ConfigError(f"checkpoints {[str(p) for p in ckpts]} use different tokenizers")
    return EvalInputs(src.task_prompts(load_tokenizer(ckpts[0])), src.norm_stats(),
                      stack_params([load_params(src, p) for p in ckpts]),
                      load_params(src, progress_ckpt), src.stage_phrases(),
                      checkpoint_views(ckpts, progress_ckpt))


def run_eval(src: Sources, inputs: EvalInputs, interfaces, *, label: str, log: Log,
             devices: int | None):
    """`rollout.evaluate` of `inputs`' M checkpoints, member j with interfaces[j], on the
    run's tasks and episodes -> ([EpisodeRecords] per member, seconds)."""
    cfg = src.cfg
    t0 = time.perf_counter()
    records = rollout.evaluate(src.scene(), inputs.agent(interfaces), cfg, cfg.rollout.tasks,
                               cfg.rollout.episodes_per_task, n_envs=cfg.rollout.n_envs,
                               log=log, devices=select_devices(devices), label=label)
    return records, time.perf_counter() - t0


def eval_summary(src: Sources, records_list, eval_s: float) -> dict:
    """Counts and throughput of the records evaluated in `eval_s` seconds (one cell, or
    every member of a group: then the rates are the group program's)."""
    cfg = src.cfg
    n = sum(len(rec) for rec in records_list)
    k = sum(int(np.sum(rec.success)) for rec in records_list)
    executed = sum(int(np.sum(rec.steps)) for rec in records_list)
    simulated = n * (cfg.rollout.max_steps + cfg.sim.wait_steps)
    return {"episodes": n, "successes": k, "success_rate": k / n if n else None,
            "eval_s": round(eval_s, 3), "executed_env_steps": executed,
            "executed_env_steps_per_s": round(executed / eval_s, 1),
            "simulated_env_steps_per_s": round(simulated / eval_s, 1)}


def write_eval(src: Sources, records, ckpt: Path, progress_ckpt: Path | None, dest: Path, *,
               interface: str, arrangement: str, seed: int, eval_s: float,
               key_hash: str | None, group=None, group_records=None) -> dict:
    """One cell's eval folder contents: episodes.csv, provenance.json (`key_hash`: the eval
    artifact's hash, None outside an arrangement), summary.json and the records. With `group`
    (the members evaluated together, when several) and `group_records` (all their records)
    eval_s and the rates in the summary are the group's; the counts are this cell's."""
    cfg = src.cfg
    run = cfg.train.seeds.index(seed) + 1 if seed in cfg.train.seeds else 0
    rows = rollout_csv.records_to_rows(records, arrangement=arrangement, interface=interface,
                                       run=run, train_seed=seed)
    rollout_csv.write_rows(dest / "episodes.csv", rows)
    extra = {} if group is None else {"eval_group": [list(m) for m in group]}
    art.atomic_write_json(dest / "provenance.json", provenance(
        config_hash=key_hash,
        study_config_hash=config_mod.config_hash(cfg), checkpoint=str(ckpt),
        progress_checkpoint=None if progress_ckpt is None else str(progress_ckpt),
        pointer=cfg.rollout.pointer, interface=interface, arrangement=arrangement,
        train_seed=seed, **extra))
    summary = eval_summary(src, [records], eval_s)
    if group is not None:  # the seconds were spent on every member: rates of the program
        whole = eval_summary(src, group_records, eval_s)
        summary.update(executed_env_steps_per_s=whole["executed_env_steps_per_s"],
                       simulated_env_steps_per_s=whole["simulated_env_steps_per_s"],
                       eval_group_members=len(group))
    art.atomic_write_json(dest / "summary.json", summary)
    save_records(dest / RECORDS_FILE, records)
    return summary


def write_videos(src: Sources, ckpt: Path, progress_ckpt: Path | None, eval_dir: Path,
                 interface: str, *, mode: str, log: Log, devices: int | None,
                 inputs: EvalInputs | None = None) -> None:
    """Videos of the chosen episodes (`mode`: failures | all) into eval_dir/videos; a marker
    per mode lets a later run with videos fill in a reused evaluation. inputs: default the
    run folder's (`cell_inputs`)."""
    marker = eval_dir / "videos" / f".{mode}.done"
    if marker.exists() or (mode == "failures" and (eval_dir / "videos" / ".all.done").exists()):
        return
    cfg = src.cfg
    if inputs is None:
        inputs = cell_inputs(src, [ckpt], progress_ckpt)
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": log, "devices": select_devices(devices),
              "phrases": inputs.phrases}
    paths = rollout_video.save_videos(src.scene(), inputs.agent([interface]), cfg,
                                      load_records(eval_dir / RECORDS_FILE), eval_dir / "videos",
                                      mode, **kwargs)
    art.atomic_write_json(marker, {"videos": [p.name for p in paths]})
    log(f"[video] {len(paths)} video(s) in {eval_dir / 'videos'}")


def save_records(path: Path, records) -> None:
    arrays = {f.name: getattr(records, f.name) for f in dataclasses.fields(records)}
    with art.atomic_writer(path, "wb") as f:
        np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})


def load_records(path: Path):
    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    for name in ("interface", "rollout_seed"):
        fields[name] = int(fields[name])
    return EpisodeRecords(**fields)
