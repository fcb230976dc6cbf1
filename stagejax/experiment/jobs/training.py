"""The training jobs: the source checkpoint (`train_pretrain`, from the corpus), the progress
model (`train_progress`) and fine-tunes (`finetune`: M members, each from its own start
checkpoint, as one program; one fine-tune is the group of one; nothing saved, so a learning
curve's `on_chunk` can keep its own checkpoints), with the checkpoint writers they share
(`save_checkpoint`, `save_weights`, `save_cell` for an arrangement cell's).

Every job takes the run's `Sources` (its config, demos and annotation) first, writes into the
folder it is given (the runner's temp folder, published whole by `artifacts.publish_step`) and
knows nothing of the run's schedule or cache keys.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from stagejax import interface_registry
from stagejax._host import select_devices
from stagejax.data import pretrain_corpus
from stagejax.data.stages import ANNOTATION_SETS
from stagejax.data.dataset import demo_tasks
from stagejax.errors import ConfigError, InputError
from stagejax.experiment import artifacts as art
from stagejax.experiment.jobs.sources import Sources, interface_spec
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


def load_params(src: Sources, ckpt: Path):
    """A checkpoint's params, checked against the run's config."""
    return checkpoint.load(ckpt, src.cfg).params


def _interface_name(extra: dict) -> str | None:
    return {"pretrain": interface_registry.baseline(), "progress": None}.get(
        extra.get("phase"), extra.get("interface"))


def save_weights(src: Sources, folder: Path, params, step: int, tok, extra: dict, *,
                 opt_state=None, corpus=None) -> None:
    """A standalone checkpoint of `params` at `step` (config + interface, tokenizer, norm
    stats; the optimizer state under training_state/ when given). corpus: the pretraining
    corpus of the source checkpoint, made before the demos: then the norm stats are the
    corpus's and the interface's phrases the selected set's; otherwise both are the demos'.
    The interface: `extra`'s phase and interface, with the prompts of `interface_spec`."""
    norm_stats = src.finetune_data()[1] if corpus is None else corpus.norm_stats
    checkpoint.save(folder, params, opt_state, step, src.cfg, extra, tokenizer=tok,
                    norm_stats=norm_stats,
                    interface=interface_spec(src, _interface_name(extra), demos=corpus is None))


def train_figures(result) -> dict:
    """A training result's figures for timings.json (the same for every member of a group)."""
    log = result.log
    return {"train_steps": int(result.step),
            "train_compile_s": round(sum(log.get("compile_s", {}).values()), 3),
            "train_s": round(float(log.get("train_s", 0.0)), 3),
            "train_steps_per_s": round(float(log.get("steps_per_s", 0.0)), 3)}


def save_checkpoint(src: Sources, folder: Path, result, tok, extra: dict, *,
                    corpus=None) -> dict:
    """A training result's checkpoint (`save_weights`, with its optimizer state) and its
    training log; returns the training figures for timings.json (`train_figures`)."""
    # checkpoint.save publishes the folder as a whole (replacing it), so the log goes in
    # afterwards.
    save_weights(src, folder, result.params, int(result.step), tok, extra,
                 opt_state=result.opt_state, corpus=corpus)
    train.write_log(Path(folder) / TRAIN_LOG, result.log)
    return train_figures(result)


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


def corpus_coverage(src: Sources, corpus_dir: Path) -> dict:
    """How the corpus in `corpus_dir` (its corpus.json episodes) covers the words and token
    positions of the run's study prompts (its tasks' instructions and TaskCtx / progress
    prompts under every annotation set): `pretrain_corpus.coverage`."""
    path = Path(corpus_dir) / "corpus.json"
    try:
        meta = json.loads(path.read_text())
        texts = pretrain_corpus.corpus_json_prompts(meta)
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        raise InputError(f"{path}: cannot read the corpus episodes' prompts ({e})") from None
    tasks = demo_tasks(src.cfg)
    cov = pretrain_corpus.coverage(texts, pretrain_corpus.study_prompts(tasks))
    return {**cov, "tasks": list(tasks), "annotation_sets": list(ANNOTATION_SETS)}


def train_pretrain(src: Sources, corpus_dir: Path, dest: Path, *, snapshot, logs: dict,
                   log: Log = print) -> dict:
    """The source checkpoint: the policy pretrained on the corpus (`logs`: `train_logs`).
    Its summary.json holds the training figures and the corpus's coverage of the study's
    words and positions (`corpus_coverage`), which is also logged before training."""
    cfg = src.cfg
    coverage = corpus_coverage(src, corpus_dir)
    log(f"[pretrain] corpus coverage: {pretrain_corpus.coverage_line(coverage)}")
    corpus = pretrain_corpus.load_corpus(corpus_dir, horizon=cfg.data.horizon)
    tok = Tokenizer.build(tuple(corpus.instructions))
    prompts = PromptTable.build(tok, cfg.model, list(corpus.instructions), list(corpus.phrases))
    params = policy.init(jax.random.PRNGKey(cfg.train.pretrain_seed), cfg.model)
    # the corpus has no stages: the source trains as the baseline interface reads (no z)
    result = train.train(params, cfg.train.recipe("pretrain"), cfg,
                         train.TrainData(corpus.dataset, prompts), [cfg.train.pretrain_seed],
                         [interface_registry.baseline()], train.TrainOptions("pretrain", snapshot=snapshot, **logs))
    # Its interface: the LIBERO-10 prompts it is evaluated with (the selected set's phrases;
    # the pretraining corpus prompts are never LIBERO's).
    info = save_checkpoint(src, dest, _member_result(result, 0), tok, {"phase": "pretrain"},
                           corpus=corpus)
    art.atomic_write_json(Path(dest) / PRETRAIN_SUMMARY, {**info, "corpus_coverage": coverage})
    return info


# ---------------------------------------------------------------------------------------
# on the demos


def finetune(src: Sources, inits: list[Path], recipe, cells, *, name: str,
             devices: int | None = None, snapshot=None, logs: dict | None = None,
             on_chunk: Callable | None = None):
    """Checkpoints `inits` trained on the demos as `recipe` says (a fine-tune's, or the
    progress model's), member j from inits[j] with cells[j] = (seed, interface), as one
    program (`train.train`; one member: the group of one) -> ([TrainResult] per member,
    tokenizer); nothing is saved. The members share one tokenizer; with several `devices`
    the member axis is split over them (results do not depend on how many). on_chunk:
    `train.TrainOptions`' (after every compiled chunk, the state with the member axis)."""
    cfg = src.cfg
    toks = {load_tokenizer(p).fingerprint: load_tokenizer(p) for p in inits}
    if len(toks) != 1:
        raise ConfigError(f"checkpoints {inits} use different tokenizers")
    tok = next(iter(toks.values()))
    dataset, _ = src.finetune_data()
    unique = {str(p): load_params(src, p) for p in inits}
    if len(unique) == 1:  # one start for every member: broadcast by train.train
        params = next(iter(unique.values()))
    else:
        params = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs),
                                        *[unique[str(p)] for p in inits])
    options = train.TrainOptions(name, snapshot=snapshot, on_chunk=on_chunk,
                                 devices=select_devices(devices), **(logs or {}))
    result = train.train(params, recipe, cfg, train.TrainData(dataset, src.task_prompts(tok)),
                         [s for s, _ in cells], [i for _, i in cells], options)
    return [_member_result(result, j) for j in range(len(cells))], tok


def _member_result(result, j: int):
    """Member j of a `train.train` result as a TrainResult of its own."""
    return train.TrainResult(train.member(result.params, j), train.member(result.opt_state, j),
                             result.step, result.log)


def train_progress(src: Sources, source: Path, dest: Path, *, snapshot, logs: dict) -> dict:
    """The progress model, trained on the demos from the source checkpoint."""
    cfg = src.cfg
    # (the progress loss reads no interface: the baseline only fills the step's code table)
    (result,), tok = finetune(src, [source], cfg.train.recipe("progress"),
                              [(cfg.train.progress_seed, interface_registry.baseline())],
                              name="progress", snapshot=snapshot, logs=logs)
    return save_checkpoint(src, dest, result, tok, {"phase": "progress"})


def cells_name(cells) -> str:
    """A fine-tune's name in progress lines: its cell, or the group's size."""
    if len(cells) == 1:
        return f"finetune {cells[0][0]} {cells[0][1]}"
    return f"finetune x{len(cells)}"


def save_cell(src: Sources, folder: Path, result, tok, *, cell, init_ckpt: Path,
              members) -> dict:
    """An arrangement cell's checkpoint (seed, interface) = `cell`, one of `members` trained
    together by `finetune`; what it records of how it was made: its start checkpoint and,
    for a group of several, the group."""
    seed, interface = cell
    extra = {"phase": "finetune", "interface": interface, "seed": seed, "init": str(init_ckpt)}
    if len(members) > 1:
        extra["group"] = [list(m) for m in members]
    return save_checkpoint(src, folder, result, tok, extra)
