"""The training jobs: the source checkpoint (`train_pretrain`, from the corpus), the progress
model (`train_progress`), one cell's fine-tune (`train_finetune`; `finetune` trains without
saving, e.g. for a learning curve's `on_chunk` checkpoints) and a vmapped group of fine-tunes
(`train_group`, then `save_member` per checkpoint), with the checkpoint writers they share
(`save_checkpoint`, `save_weights`).

Each job writes into the folder it is given (the runner's temp folder, published whole by
`artifacts.publish_step`) and knows nothing of the run's schedule or cache keys.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from stagejax._host import select_devices
from stagejax.config import StudyConfig
from stagejax.data import pretrain_corpus
from stagejax.data.stages import ANNOTATION_SETS
from stagejax.errors import ConfigError, InputError
from stagejax.experiment import artifacts as art
from stagejax.experiment.jobs.sources import Sources, demo_tasks, interface_spec
from stagejax.model import checkpoint, policy, train
from stagejax.model.interfaces import PromptTable
from stagejax.model.tokenizer import Tokenizer

TRAIN_LOG = "train_log.json"
PRETRAIN_SUMMARY = "summary.json"  # in pretrain/ckpt: training figures, corpus coverage

Log = Callable[[str], None]


# ---------------------------------------------------------------------------------------
# checkpoints


def load_tokenizer(folder: Path):
    return checkpoint.load_tokenizer(folder)


def load_params(ckpt: Path, cfg: StudyConfig):
    return checkpoint.load(ckpt, cfg).params


def _interface_name(extra: dict) -> str | None:
    return {"pretrain": "original", "progress": None}.get(extra.get("phase"),
                                                          extra.get("interface"))


def save_weights(folder: Path, params, step: int, cfg: StudyConfig, tok, extra: dict, *,
                 src: Sources | None, opt_state=None, norm_stats=None) -> None:
    """A standalone checkpoint of `params` at `step` (config + interface, tokenizer, norm
    stats; the optimizer state under training_state/ when given). src: the run's demos (None
    for the source checkpoint, which has none: then pass the corpus's `norm_stats`);
    norm_stats default to the fine-tuning demos'. The interface: `extra`'s phase and
    interface, with the prompts of `interface_spec`."""
    if norm_stats is None:
        norm_stats = src.finetune_data()[1]
    checkpoint.save(folder, params, opt_state, step, cfg, extra, tokenizer=tok,
                    norm_stats=norm_stats, interface=interface_spec(cfg, _interface_name(extra), src))


def save_checkpoint(folder: Path, result, cfg: StudyConfig, tok, extra: dict, *,
                    src: Sources | None, norm_stats=None) -> dict:
    """A training result's checkpoint (`save_weights`, with its optimizer state) and its
    training log; returns the training figures for timings.json."""
    # checkpoint.save publishes the folder as a whole (replacing it), so the log goes in
    # afterwards.
    save_weights(folder, result.params, int(result.step), cfg, tok, extra, src=src,
                 opt_state=result.opt_state, norm_stats=norm_stats)
    log = result.log
    train.write_log(Path(folder) / TRAIN_LOG, log)
    return {"train_steps": int(result.step),
            "train_compile_s": round(sum(log.get("compile_s", {}).values()), 3),
            "train_s": round(float(log.get("train_s", 0.0)), 3),
            "train_steps_per_s": round(float(log.get("steps_per_s", 0.0)), 3)}


def train_logs(snapshot, jsonl_dir: Path | None = None, *, out: Path,
               tensorboard: bool = False) -> dict:
    """`train.TrainOptions` fields for the live logs: `train_log.jsonl` in the folder being
    built (jsonl_dir, so it is published with the checkpoint; a group, trained before its
    members' folders exist, keeps it beside its snapshot) and, with `tensorboard`, event
    files under OUT/tensorboard/<the step's path> (e.g. direct/101/original/ckpt)."""
    snap = Path(snapshot.path)
    jsonl = (Path(jsonl_dir) / "train_log.jsonl" if jsonl_dir is not None
             else Path(snapshot.path + ".train_log.jsonl"))
    tb = None
    if tensorboard:
        step = snap.name.removeprefix(".").removesuffix(".snapshot")
        tb = Path(out) / "tensorboard" / snap.parent.relative_to(out) / step
    return {"jsonl_path": jsonl, "tensorboard": tb}


# ---------------------------------------------------------------------------------------
# the source checkpoint


def corpus_coverage(cfg: StudyConfig, corpus_dir: Path) -> dict:
    """How the corpus in `corpus_dir` (its corpus.json episodes) covers the words and token
    positions of the run's study prompts (its tasks' instructions and TaskCtx / progress
    prompts under every annotation set): `pretrain_corpus.coverage`."""
    path = Path(corpus_dir) / "corpus.json"
    try:
        meta = json.loads(path.read_text())
        texts = pretrain_corpus.corpus_json_prompts(meta)
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        raise InputError(f"{path}: cannot read the corpus episodes' prompts ({e})") from None
    cov = pretrain_corpus.coverage(texts, pretrain_corpus.study_prompts(demo_tasks(cfg)))
    return {**cov, "tasks": list(demo_tasks(cfg)), "annotation_sets": list(ANNOTATION_SETS)}


def train_pretrain(cfg: StudyConfig, corpus_dir: Path, dest: Path, *, snapshot,
                   logs: dict, log: Log = print) -> dict:
    """The source checkpoint: the policy pretrained on the corpus (`logs`: `train_logs`).
    Its summary.json holds the training figures and the corpus's coverage of the study's
    words and positions (`corpus_coverage`), which is also logged before training."""
    coverage = corpus_coverage(cfg, corpus_dir)
    log(f"[pretrain] corpus coverage: {pretrain_corpus.coverage_line(coverage)}")
    corpus = pretrain_corpus.load_corpus(corpus_dir, horizon=cfg.data.horizon)
    tok = Tokenizer.build(tuple(corpus.instructions))
    prompts = PromptTable.build(tok, cfg.model, list(corpus.instructions), list(corpus.phrases))
    params = policy.init(jax.random.PRNGKey(cfg.train.pretrain_seed), cfg.model)
    # the corpus has no stages: the source trains as the baseline interface reads (no z)
    result = train.train(params, cfg.train.recipe("pretrain"), cfg,
                         train.TrainData(corpus.dataset, prompts), cfg.train.pretrain_seed,
                         "original", train.TrainOptions("pretrain", snapshot=snapshot, **logs))
    # Its interface: the LIBERO-10 prompts it is evaluated with (the selected set's phrases;
    # the pretraining corpus prompts are never LIBERO's).
    info = save_checkpoint(dest, result, cfg, tok, {"phase": "pretrain"}, src=None,
                           norm_stats=corpus.norm_stats)
    art.atomic_write_json(Path(dest) / PRETRAIN_SUMMARY, {**info, "corpus_coverage": coverage})
    return info


# ---------------------------------------------------------------------------------------
# on the demos


def finetune(src: Sources, init_ckpt: Path, recipe, *, interface: str, seed: int,
             name: str, snapshot=None, logs: dict | None = None,
             on_chunk: Callable | None = None):
    """`init_ckpt` trained on the demos as `recipe` says (a fine-tune's, or the progress
    model's) -> (TrainResult, tokenizer); nothing is saved. on_chunk: `train.TrainOptions`'
    (after every compiled chunk)."""
    cfg = src.cfg
    tok = load_tokenizer(init_ckpt)
    dataset, _ = src.finetune_data()
    params = load_params(init_ckpt, cfg)
    options = train.TrainOptions(name, snapshot=snapshot, on_chunk=on_chunk, **(logs or {}))
    result = train.train(params, recipe, cfg, train.TrainData(dataset, src.task_prompts(tok)),
                         seed, interface, options)
    return result, tok


def finetune_recipe(cfg: StudyConfig, steps: int):
    """The fine-tune recipe (`train.finetune`) with an arrangement's budget of `steps`."""
    return cfg.train.recipe("finetune", steps=steps)


def train_progress(src: Sources, source: Path, dest: Path, *, snapshot, logs: dict) -> dict:
    """The progress model, trained on the demos from the source checkpoint."""
    cfg = src.cfg
    # (the progress loss reads no interface: "original" only fills the step's code table)
    result, tok = finetune(src, source, cfg.train.recipe("progress"), interface="original",
                           seed=cfg.train.progress_seed, name="progress", snapshot=snapshot,
                           logs=logs)
    return save_checkpoint(dest, result, cfg, tok, {"phase": "progress"}, src=src)


def finetune_extra(init_ckpt: Path, seed: int, interface: str, group=None) -> dict:
    """What a fine-tuned checkpoint records of how it was made."""
    extra = {"phase": "finetune", "interface": interface, "seed": seed, "init": str(init_ckpt)}
    if group is not None:
        extra["group"] = [list(m) for m in group]
    return extra


def train_finetune(src: Sources, init_ckpt: Path, dest: Path, *, interface: str, steps: int,
                   seed: int, snapshot, logs: dict) -> dict:
    """One cell's checkpoint: `init_ckpt` fine-tuned on the demos with `interface`."""
    result, tok = finetune(src, init_ckpt, finetune_recipe(src.cfg, steps), interface=interface,
                           seed=seed, name=f"finetune {seed} {interface}", snapshot=snapshot,
                           logs=logs)
    return save_checkpoint(dest, result, src.cfg, tok, finetune_extra(init_ckpt, seed, interface),
                           src=src)


def train_group(src: Sources, inits: list[Path], members, steps: int, *, devices: int | None,
                snapshot, logs: dict):
    """train_many over members (seed, interface); member j starts from inits[j]. Returns
    ([TrainResult] per member, tokenizer)."""
    cfg = src.cfg
    toks = {load_tokenizer(p).fingerprint: load_tokenizer(p) for p in inits}
    if len(toks) != 1:
        raise ConfigError(f"checkpoints {inits} use different tokenizers")
    tok = next(iter(toks.values()))
    dataset, _ = src.finetune_data()
    unique = {str(p): load_params(p, cfg) for p in inits}
    if len(unique) == 1:
        params = next(iter(unique.values()))
    else:
        params = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs),
                                        *[unique[str(p)] for p in inits])
    # The members are split over the selected devices (`--devices`); results do not depend
    # on how many.
    options = train.TrainOptions(f"finetune x{len(members)}", snapshot=snapshot,
                                 devices=select_devices(devices), **logs)
    result = train.train_many(params, finetune_recipe(cfg, steps), cfg,
                              train.TrainData(dataset, src.task_prompts(tok)),
                              [s for s, _ in members], [i for _, i in members], options)
    per_member = [train.TrainResult(train.member(result.params, j),
                                    train.member(result.opt_state, j), result.step, result.log)
                  for j in range(len(members))]
    return per_member, tok


def save_member(folder: Path, result, tok, src: Sources, *, cell, init_ckpt: Path,
                members) -> dict:
    """One member's checkpoint of a group trained by `train_group`."""
    seed, interface = cell
    return save_checkpoint(folder, result, src.cfg, tok,
                           finetune_extra(init_ckpt, seed, interface, group=members), src=src)
