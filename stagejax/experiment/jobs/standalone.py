"""Evaluating one checkpoint folder on its own (`eval --ckpt`): the config it runs under
(`eval_config`), its inputs (`standalone_inputs`) and the progress model beside it
(`choose_progress`); its eval folder's key is the `checkpoint_eval` step's
(`experiment.steps`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from stagejax import config as config_mod
from stagejax.config import StudyConfig
from stagejax.data.stages import ANNOTATION_SETS
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment.jobs.evaluate import EvalInputs, Log
from stagejax.experiment.jobs.sources import Sources
from stagejax.model import checkpoint
from stagejax.model.interfaces import PromptTable
from stagejax.rollout.evaluation import Views, stack_params


def standalone_inputs(src: Sources, bundle, progress) -> EvalInputs:
    """EvalInputs of a standalone checkpoint (`checkpoint.load_pretrained`): everything from
    its own folder (the prompts' stage phrases from the user's annotation file, `src`'s, when
    one is given)."""
    phrases = [list(p) for p in bundle.interface.stage_phrases]
    if src.annotations:
        phrases = src.stage_phrases()
    prompts = PromptTable.build(bundle.tokenizer, src.cfg.model,
                                list(bundle.interface.instructions), phrases)
    # each model sees the crop it was trained with (its own config.json's recipe)
    views = Views(bundle.crop_scale, 1.0 if progress is None else progress.crop_scale)
    return EvalInputs(prompts, bundle.norm_stats, stack_params([bundle.params]),
                      bundle.params if progress is None else progress.params, phrases, views)


def eval_config(src: Sources, bundle, *, log: Log) -> StudyConfig:
    """The config a standalone checkpoint is evaluated under: the checkpoint's model (but the
    evaluator's numerics: compute dtype, sampler steps), camera and data settings (what its
    inputs were trained on), with this run's (`src.cfg`'s) sim and rollout settings."""
    cfg = src.cfg
    model = dataclasses.replace(bundle.model, **{
        f: getattr(cfg.model, f) for f in checkpoint.COMPATIBLE_MODEL_FIELDS})
    kw = {"model": model}
    if bundle.config is not None:
        kw["camera"], kw["data"] = bundle.config.camera, bundle.config.data
    data = kw.get("data", cfg.data)
    kw["data"] = dataclasses.replace(data, k_max=bundle.interface.k_max, horizon=model.horizon)
    new = dataclasses.replace(cfg, **kw)
    before, after = config_mod.to_dict(cfg), config_mod.to_dict(new)
    diffs = [f"{sec}.{k}" for sec in ("model", "camera", "data")
             for k in after[sec] if before[sec].get(k) != after[sec][k]]
    if diffs:
        log(f"[eval] from the checkpoint, not the preset: {', '.join(diffs)}")
    return new


def progress_mismatch(bundle, progress) -> str | None:
    """Why a progress model cannot run beside a policy (one prompt table, one set of norm
    stats and one model config are shared by the rollout), or None."""
    skip = checkpoint.COMPATIBLE_MODEL_FIELDS
    a, b = config_mod.to_dict(bundle.model), config_mod.to_dict(progress.model)
    bad = [f"model.{k} {b[k]!r} vs {a[k]!r}" for k in a if k not in skip and a[k] != b[k]]
    if bad:
        return "another model config (" + "; ".join(bad) + ")"
    if progress.tokenizer.fingerprint != bundle.tokenizer.fingerprint:
        return (f"another tokenizer ({progress.tokenizer.fingerprint} vs "
                f"{bundle.tokenizer.fingerprint})")
    for f in dataclasses.fields(bundle.norm_stats):
        if not np.array_equal(np.asarray(getattr(bundle.norm_stats, f.name)),
                              np.asarray(getattr(progress.norm_stats, f.name))):
            return f"other normalisation stats ({f.name} differs)"
    return None


def choose_progress(src: Sources, bundle, progress_ckpt: Path | None, pointer: str | None,
                    *, own: Path, own_hash: str, log: Log):
    """(progress model bundle or None, pointer) of a standalone evaluation of `bundle`:
    `progress_ckpt` if given, else the run folder's finished progress model (`own`, complete
    for `own_hash`) when it fits, else the oracle pointer. pointer: None (choose), "learned"
    or "oracle" (forced; `rollout.pointer` other than learned forces it too)."""
    cfg = src.cfg
    if pointer is None and cfg.rollout.pointer != "learned":
        pointer = cfg.rollout.pointer  # --set rollout.pointer=oracle
    if progress_ckpt is not None:
        if pointer == "oracle":
            raise ConfigError("--pointer oracle does not use a progress model; leave out "
                              "--progress-ckpt or --pointer oracle")
        progress = checkpoint.load_pretrained(progress_ckpt)
        problem = progress_mismatch(bundle, progress)
        if problem:
            raise ConfigError(f"--progress-ckpt {progress_ckpt} does not fit --ckpt "
                              f"{bundle.path}: {problem}")
        return progress, "learned"
    if pointer == "oracle":
        return None, "oracle"
    marker = art.read_marker(own)
    if marker is not None and marker.get("hash") == own_hash:
        progress = checkpoint.load_pretrained(own)
        problem = progress_mismatch(bundle, progress)
        if not problem:
            log(f"[eval] progress model: {own}")
            return progress, "learned"
        log(f"[eval] not using {own}: {problem}")
    if pointer == "learned":
        raise ConfigError(f"--pointer learned needs a progress model: pass --progress-ckpt "
                          f"DIR (the progress/ckpt folder of the run that made --ckpt); "
                          f"{own} has none that fits")
    if bundle.interface.annotations not in ANNOTATION_SETS:  # a user's file: no predicates
        raise ConfigError(f"--ckpt {bundle.path} was trained on the annotation file "
                          f"{bundle.interface.annotations!r}, which has no oracle stage "
                          "predicates: pass --progress-ckpt DIR for the learned pointer")
    log("[eval] no progress model (no --progress-ckpt, none that fits in "
        f"{own}): the stage pointer is the oracle's (the simulator's stage "
        "predicates); pass --progress-ckpt DIR for the learned pointer")
    return None, "oracle"
