"""The study's real work, as functions of explicit inputs: training (pretrain, progress,
fine-tune, a vmapped group of fine-tunes), the source checkpoint's check, evaluation (one
checkpoint, or several as one program) and the eval folder's files, videos.

Each job writes into the folder it is given (the runner's temp folder, published whole by
`artifacts.publish_step`) and knows nothing of the run's schedule or cache keys. What every job
reads from the run folder (the demos, the stage annotation in use) and what it builds from them
once per process (the scene, the fine-tuning dataset, prompt tables) is a `Sources`.

JAX-importing modules are imported inside the functions, so that importing the runner (as the
`report` command does) stays light.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from stagejax import config as config_mod
from stagejax._host import NUM_TASKS, provenance, select_devices
from stagejax.config import StudyConfig
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import source_quality

TRAIN_LOG = "train_log.json"
RECORDS_FILE = "records.npz"
ANNOTATION_INFO = "annotation_set.json"  # beside episodes.csv: the stages the run used

Log = Callable[[str], None]


def demo_tasks(cfg: StudyConfig) -> tuple[int, ...]:
    """Tasks with demonstrations (and corpus episodes): all ten unless the config's data
    section names fewer (`data.tasks`, for tiny presets)."""
    return tuple(getattr(cfg.data, "tasks", None) or range(NUM_TASKS))


@dataclass
class Sources:
    """What the jobs read from a run folder: its demos (`demos_dir`) and the stage annotation
    in use (`annotations`: a user's file, else the demos' annotations.json). `cache` holds what
    is built from them once per process (it may be shared between Sources of one run folder)."""

    cfg: StudyConfig
    demos_dir: Path
    annotations: Path | None = None
    cache: dict = field(default_factory=dict)

    def _cached(self, name, make):
        if name not in self.cache:
            self.cache[name] = make()
        return self.cache[name]

    @property
    def annotations_path(self) -> Path:
        return Path(self.annotations) if self.annotations else Path(self.demos_dir) / "annotations.json"

    def scene(self):
        from stagejax import sim

        return self._cached("scene", lambda: sim.build_scene(self.cfg.sim))

    def recorder(self):
        """The experts' compiled recorder, one per process: the demos and the corpus run the
        same program (same batch shape), so the second step neither retraces nor compiles."""
        from stagejax.data import demos

        return self._cached("recorder", lambda: demos.Recorder(self.cfg, scene=self.scene()))

    def finetune_data(self):
        """(Dataset, NormStats) of the fine-tuning demos (first data.demos_per_task per task)."""
        from stagejax.data import dataset

        cfg = self.cfg

        def make():
            return dataset.load_dataset(
                self.demos_dir, annotations_path=self.annotations_path,
                demos_per_task=cfg.data.demos_per_task, tasks=list(demo_tasks(cfg)),
                k_max=cfg.data.k_max, horizon=cfg.data.horizon)

        return self._cached(("finetune_data", str(self.demos_dir)), make)

    def stage_phrases(self) -> list:
        """Every LIBERO-10 task's stage phrases: from the annotation file in use (which may be
        a user's), the selected annotation set's (`data.annotations`) for tasks it leaves out."""
        from stagejax.data import annotations
        from stagejax.data.stages import annotation_set

        fallback = annotation_set(self.cfg.data.annotations).phrases
        ann = annotations.load(self.annotations_path, k_max=self.cfg.data.k_max)
        have = set(ann.task_ids)
        return [ann.task(t).phrases if t in have else fallback[t] for t in range(len(fallback))]

    def task_prompts(self, tok):
        """One prompt row per LIBERO-10 task: its instruction and its stage phrases."""
        from stagejax.model.interfaces import PromptTable
        from stagejax.model.tokenizer import task_languages

        def make():
            return PromptTable.build(tok, self.cfg.model, list(task_languages()),
                                     self.stage_phrases())

        return self._cached(("task_prompts", tok.fingerprint, str(self.demos_dir)), make)

    def norm_stats(self):
        """The demos' normalisation statistics, as the evaluation reads them (from the file)."""
        from stagejax.data.dataset import NormStats

        return NormStats.load(Path(self.demos_dir) / "norm_stats.json")

    def annotation_info(self) -> dict:
        """Which stage annotation a run used, for its report: the set's name, or the user's
        file (with its sha256, and the set named inside it, if any); stages per task."""
        from stagejax.data import annotations
        from stagejax.data.stages import annotation_set

        cfg, path = self.cfg, self.annotations_path
        info = {"set": cfg.data.annotations, "file": None, "file_set": None, "sha256": None,
                "k_max": cfg.data.k_max,
                "stages_per_task": {str(t): k for t, k in
                                    enumerate(annotation_set(cfg.data.annotations).stages_per_task)}}
        if self.annotations:
            info.update(set=None, file=str(Path(self.annotations).resolve()))
        if Path(path).is_file():  # the file in use (always there after a real run)
            ann = annotations.load(path, k_max=cfg.data.k_max)
            info.update(file_set=ann.set_name,
                        sha256=hashlib.sha256(Path(path).read_bytes()).hexdigest(),
                        stages_per_task={str(t.task_id): len(t.phrases) for t in ann.tasks})
        return info


def interface_spec(cfg: StudyConfig, interface: str | None, src: Sources | None):
    """The interface a checkpoint records: its name and the LIBERO-10 prompts it runs with
    (the annotation in use when there are demos, `src`, else the selected set's phrases)."""
    from stagejax.data.stages import annotation_set
    from stagejax.model.checkpoint import InterfaceSpec
    from stagejax.model.tokenizer import task_languages

    if src is None:
        phrases, source = annotation_set(cfg.data.annotations).phrases, cfg.data.annotations
    else:
        phrases = src.stage_phrases()
        source = Path(src.annotations).name if src.annotations else cfg.data.annotations
    return InterfaceSpec(interface, cfg.data.k_max, tuple(task_languages()),
                         tuple(tuple(p) for p in phrases), source)


# ---------------------------------------------------------------------------------------
# checkpoint and records I/O


def load_tokenizer(folder: Path):
    from stagejax.model import checkpoint

    return checkpoint.load_tokenizer(folder)


def load_params(ckpt: Path, cfg: StudyConfig):
    from stagejax.model import checkpoint

    return checkpoint.load(ckpt, cfg).params


def save_checkpoint(folder: Path, result, cfg: StudyConfig, tok, extra: dict, *,
                    src: Sources | None, norm_stats=None) -> dict:
    """A standalone checkpoint (weights, config + interface, tokenizer, norm stats; the
    optimizer state under training_state/) and its training log. src: the run's demos (None
    for the source checkpoint, which has none: then pass the corpus's `norm_stats`);
    norm_stats default to the fine-tuning demos'. The interface: `extra`'s phase and
    interface, with the prompts of `interface_spec`."""
    from stagejax.model import checkpoint, train

    if norm_stats is None:
        norm_stats = src.finetune_data()[1]
    name = {"pretrain": "original", "progress": None}.get(extra.get("phase"),
                                                          extra.get("interface"))
    # checkpoint.save publishes the folder as a whole (replacing it), so the log goes in
    # afterwards.
    checkpoint.save(folder, result.params, result.opt_state, int(result.step), cfg, extra,
                    tokenizer=tok, norm_stats=norm_stats,
                    interface=interface_spec(cfg, name, src))
    log = result.log
    train.write_log(Path(folder) / TRAIN_LOG, log)
    return {"train_steps": int(result.step),
            "train_compile_s": round(sum(log.get("compile_s", {}).values()), 3),
            "train_s": round(float(log.get("train_s", 0.0)), 3),
            "train_steps_per_s": round(float(log.get("steps_per_s", 0.0)), 3)}


def save_records(path: Path, records) -> None:
    arrays = {f.name: getattr(records, f.name) for f in dataclasses.fields(records)}
    with art.atomic_writer(path, "wb") as f:
        np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})


def load_records(path: Path):
    from stagejax.rollout.evaluation import EpisodeRecords

    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    for name in ("interface", "rollout_seed"):
        fields[name] = int(fields[name])
    return EpisodeRecords(**fields)


# ---------------------------------------------------------------------------------------
# training


def train_logs(snapshot, jsonl_dir: Path | None = None, *, out: Path,
               tensorboard: bool = False) -> dict:
    """`train.train` keywords for the live logs: `train_log.jsonl` in the folder being built
    (jsonl_dir, so it is published with the checkpoint; a group, trained before its members'
    folders exist, keeps it beside its snapshot) and, with `tensorboard`, event files under
    OUT/tensorboard/<the step's path> (e.g. direct/101/original/ckpt)."""
    snap = Path(snapshot.path)
    jsonl = (Path(jsonl_dir) / "train_log.jsonl" if jsonl_dir is not None
             else Path(snapshot.path + ".train_log.jsonl"))
    tb = None
    if tensorboard:
        step = snap.name.removeprefix(".").removesuffix(".snapshot")
        tb = Path(out) / "tensorboard" / snap.parent.relative_to(out) / step
    return {"jsonl_path": jsonl, "tensorboard": tb}


PRETRAIN_SUMMARY = "summary.json"  # in pretrain/ckpt: training figures, corpus coverage


def corpus_coverage(cfg: StudyConfig, corpus_dir: Path) -> dict:
    """How the corpus in `corpus_dir` (its corpus.json episodes) covers the words and token
    positions of the run's study prompts (its tasks' instructions and TaskCtx / progress
    prompts under every annotation set): `pretrain_corpus.coverage`."""
    import json

    from stagejax.data import pretrain_corpus
    from stagejax.data.stages import ANNOTATION_SETS
    from stagejax.errors import InputError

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
    import jax

    from stagejax.data import pretrain_corpus
    from stagejax.model import policy, train
    from stagejax.model.interfaces import PromptTable
    from stagejax.model.tokenizer import Tokenizer

    coverage = corpus_coverage(cfg, corpus_dir)
    log(f"[pretrain] corpus coverage: {pretrain_corpus.coverage_line(coverage)}")
    corpus = pretrain_corpus.load_corpus(corpus_dir, horizon=cfg.data.horizon)
    tok = Tokenizer.build(tuple(corpus.instructions))
    prompts = PromptTable.build(tok, cfg.model, list(corpus.instructions), list(corpus.phrases))
    params = policy.init(jax.random.PRNGKey(cfg.train.pretrain_seed), cfg.model)
    mask = policy.trainable_mask(params, "pretrain")
    result = train.train(params, mask, loss_name="flow", dataset=corpus.dataset, prompts=prompts,
                         interface="original", cfg=cfg, steps=cfg.train.pretrain_steps,
                         seed=cfg.train.pretrain_seed, lr=cfg.train.pretrain_lr, name="pretrain",
                         snapshot=snapshot, state_dropout=0.0, **logs)
    # (state_dropout 0: it is a fine-tuning recipe item, and the source checkpoint's key
    # does not hold it)
    # Its interface: the LIBERO-10 prompts it is evaluated with (the selected set's phrases;
    # the pretraining corpus prompts are never LIBERO's).
    info = save_checkpoint(dest, result, cfg, tok, {"phase": "pretrain"}, src=None,
                           norm_stats=corpus.norm_stats)
    art.atomic_write_json(Path(dest) / PRETRAIN_SUMMARY, {**info, "corpus_coverage": coverage})
    return info


def _train_on_demos(src: Sources, init_ckpt: Path, dest: Path, *, part: str, loss_name: str,
                    interface: str, steps: int, seed: int, name: str, extra: dict, snapshot,
                    logs: dict) -> dict:
    """`init_ckpt`'s `part` (`policy.trainable_mask`) trained on the demos, saved in `dest`
    as a checkpoint with `extra`."""
    from stagejax.model import policy, train

    cfg = src.cfg
    tok = load_tokenizer(init_ckpt)
    dataset, _ = src.finetune_data()
    params = load_params(init_ckpt, cfg)
    mask = policy.trainable_mask(params, part)
    result = train.train(params, mask, loss_name=loss_name, dataset=dataset,
                         prompts=src.task_prompts(tok), interface=interface, cfg=cfg,
                         steps=steps, seed=seed, name=name, snapshot=snapshot, **logs)
    return save_checkpoint(dest, result, cfg, tok, extra, src=src)


def train_progress(src: Sources, source: Path, dest: Path, *, snapshot, logs: dict) -> dict:
    """The progress model, trained on the demos from the source checkpoint."""
    cfg = src.cfg
    return _train_on_demos(src, source, dest, part="progress", loss_name="progress",
                           interface="original", steps=cfg.train.progress_steps,
                           seed=cfg.train.progress_seed, name="progress",
                           extra={"phase": "progress"}, snapshot=snapshot, logs=logs)


def train_finetune(src: Sources, init_ckpt: Path, dest: Path, *, interface: str, steps: int,
                   seed: int, snapshot, logs: dict) -> dict:
    """One cell's checkpoint: `init_ckpt` fine-tuned on the demos with `interface`."""
    return _train_on_demos(src, init_ckpt, dest, part="finetune", loss_name="flow",
                           interface=interface, steps=steps, seed=seed,
                           name=f"finetune {seed} {interface}",
                           extra={"phase": "finetune", "interface": interface, "seed": seed,
                                  "init": str(init_ckpt)}, snapshot=snapshot, logs=logs)


def train_group(src: Sources, inits: list[Path], members, steps: int, *, devices: int | None,
                snapshot, logs: dict):
    """train_many over members (seed, interface); member j starts from inits[j]. Returns
    ([TrainResult] per member, tokenizer)."""
    import jax
    import jax.numpy as jnp

    from stagejax.model import policy, train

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
    mask = policy.trainable_mask(next(iter(unique.values())), "finetune")
    # The members are split over the selected devices (`--devices`); results do not depend
    # on how many.
    result = train.train_many(params, mask, loss_name="flow", dataset=dataset,
                              prompts=src.task_prompts(tok), interfaces_=[i for _, i in members],
                              cfg=cfg, steps=steps, seeds=[s for s, _ in members],
                              name=f"finetune x{len(members)}", devices=select_devices(devices),
                              snapshot=snapshot, **logs)
    per_member = [train.TrainResult(train.member(result.params, j),
                                    train.member(result.opt_state, j), result.step, result.log)
                  for j in range(len(members))]
    return per_member, tok


def check_source(src: Sources, source: Path, corpus_dir: Path, dest: Path, *, log: Log) -> dict:
    """OUT/pretrain/quality's files: the source checkpoint on its own first sub-tasks."""
    from stagejax.model import checkpoint

    ckpt = checkpoint.load_pretrained(source)
    res = source_quality.measure(src.scene(), ckpt, corpus_dir, src.cfg, log=log)
    res["step0"] = source_quality.measure_step0(src.scene(), ckpt, src.task_prompts(ckpt.tokenizer),
                                                src.norm_stats(), src.cfg, log=log)
    art.atomic_write_json(Path(dest) / source_quality.FILE, res)
    art.atomic_write_text(Path(dest) / "source_quality.md", source_quality.markdown(res))
    log(f"[source check] first sub-task done in {res['mean_success']:.0%} of "
        f"{sum(v['episodes'] for v in res['per_task'].values())} episodes; the whole task at "
        f"step 0 (Original) in {res['step0']['mean_success']:.0%}")
    return {"mean_success": res["mean_success"], "step0_success": res["step0"]["mean_success"]}


# ---------------------------------------------------------------------------------------
# evaluation


class EvalInputs(NamedTuple):
    """What an evaluation of one checkpoint runs with: its prompts, norm stats, params, the
    progress model's params (the policy's for the oracle pointer, which never runs them) and
    the stage phrases (for videos)."""

    prompts: Any
    norm_stats: Any
    params: dict
    progress_params: dict
    phrases: list

    def agent(self, interface):
        """The `rollout.Agent` that evaluates these inputs with `interface`."""
        from stagejax import rollout

        return rollout.Agent(policy_params=self.params, progress_params=self.progress_params,
                             interface=interface, prompts=self.prompts,
                             norm_stats=self.norm_stats)


def run_inputs(src: Sources, ckpt: Path, progress_ckpt: Path | None) -> EvalInputs:
    """EvalInputs of a checkpoint of this run folder (the demos' prompts with its tokenizer
    and norm stats)."""
    cfg = src.cfg
    return EvalInputs(src.task_prompts(load_tokenizer(ckpt)), src.norm_stats(),
                      load_params(ckpt, cfg), load_params(progress_ckpt, cfg),
                      src.stage_phrases())


def standalone_inputs(src: Sources, bundle, progress) -> EvalInputs:
    """EvalInputs of a standalone checkpoint (`checkpoint.load_pretrained`): everything from
    its own folder (the prompts' stage phrases from the user's annotation file, `src`'s, when
    one is given)."""
    from stagejax.model.interfaces import PromptTable

    phrases = [list(p) for p in bundle.interface.stage_phrases]
    if src.annotations:
        phrases = src.stage_phrases()
    prompts = PromptTable.build(bundle.tokenizer, src.cfg.model,
                                list(bundle.interface.instructions), phrases)
    return EvalInputs(prompts, bundle.norm_stats, bundle.params,
                      bundle.params if progress is None else progress.params, phrases)


def eval_config(cfg: StudyConfig, bundle, *, log: Log) -> StudyConfig:
    """The config a standalone checkpoint is evaluated under: the checkpoint's model (but the
    evaluator's numerics: compute dtype, sampler steps), camera and data settings (what its
    inputs were trained on), with this run's (`cfg`'s) sim and rollout settings."""
    from stagejax.model import checkpoint

    model = dataclasses.replace(bundle.model, **{
        f: getattr(cfg.model, f) for f in checkpoint._COMPATIBLE_MODEL_FIELDS})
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
    from stagejax.model import checkpoint

    skip = checkpoint._COMPATIBLE_MODEL_FIELDS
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


def choose_progress(cfg: StudyConfig, bundle, progress_ckpt: Path | None, pointer: str | None,
                    *, own: Path, own_hash: str, log: Log):
    """(progress model bundle or None, pointer) of a standalone evaluation of `bundle`:
    `progress_ckpt` if given, else the run folder's finished progress model (`own`, complete
    for `own_hash`) when it fits, else the oracle pointer. pointer: None (choose), "learned"
    or "oracle" (forced; `cfg.rollout.pointer` other than learned forces it too)."""
    from stagejax.data.stages import ANNOTATION_SETS
    from stagejax.model import checkpoint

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


def run_eval(src: Sources, ckpt: Path, progress_ckpt: Path | None, dest: Path, *,
             interface: str, arrangement: str, seed: int, key_hash: str | None, log: Log,
             devices: int | None, video: str = "none", inputs: EvalInputs | None = None) -> dict:
    """One checkpoint's evaluation (`rollout.evaluate`) and its eval folder's files
    (`write_eval`; `key_hash` goes into provenance.json), then its videos (`video`). inputs:
    default the run folder's (`run_inputs`)."""
    from stagejax import rollout

    cfg = src.cfg
    if inputs is None:  # loaded once, for the evaluation and its videos
        inputs = run_inputs(src, ckpt, progress_ckpt)
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": log, "devices": select_devices(devices),
              "label": f"{arrangement} {seed} {interface}"}
    t0 = time.perf_counter()
    records = rollout.evaluate(src.scene(), inputs.agent(interface), cfg, cfg.rollout.tasks,
                               cfg.rollout.episodes_per_task, **kwargs)
    eval_s = time.perf_counter() - t0
    summary = write_eval(cfg, records, ckpt, progress_ckpt, dest, interface=interface,
                         arrangement=arrangement, seed=seed, eval_s=eval_s, key_hash=key_hash)
    if video != "none":
        write_videos(src, ckpt, progress_ckpt, dest, interface, mode=video, log=log,
                     devices=devices, inputs=inputs)
    return summary


def eval_many(src: Sources, ckpts: list[Path], progress_ckpt: Path, members, arrangement: str,
              *, log: Log, devices: int | None):
    """rollout.evaluate_many over the members' checkpoints -> ([records] per member, seconds)."""
    from stagejax import rollout
    from stagejax.rollout.evaluation import stack_params

    cfg = src.cfg
    fps = {load_tokenizer(p).fingerprint for p in ckpts}
    if len(fps) != 1:  # one prompt table is shared by every member
        raise ConfigError(f"checkpoints {[str(p) for p in ckpts]} use different tokenizers")
    prompts, norm = src.task_prompts(load_tokenizer(ckpts[0])), src.norm_stats()
    params = stack_params([load_params(p, cfg) for p in ckpts])
    progress_params = load_params(progress_ckpt, cfg)
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": log, "devices": select_devices(devices),
              "label": f"{arrangement} x{len(members)}"}
    t0 = time.perf_counter()
    agent = rollout.Agent(policy_params=params, progress_params=progress_params,
                          interface=[i for _, i in members], prompts=prompts, norm_stats=norm)
    records = rollout.evaluate_many(src.scene(), agent, cfg, cfg.rollout.tasks,
                                    cfg.rollout.episodes_per_task, **kwargs)
    return records, time.perf_counter() - t0


def eval_summary(cfg: StudyConfig, records_list, eval_s: float) -> dict:
    """Counts and throughput of the records evaluated in `eval_s` seconds (one cell, or
    every member of a group: then the rates are the group program's)."""
    n = sum(len(rec) for rec in records_list)
    k = sum(int(np.sum(rec.success)) for rec in records_list)
    executed = sum(int(np.sum(rec.steps)) for rec in records_list)
    simulated = n * (cfg.rollout.max_steps + cfg.sim.wait_steps)
    return {"episodes": n, "successes": k, "success_rate": k / n if n else None,
            "eval_s": round(eval_s, 3), "executed_env_steps": executed,
            "executed_env_steps_per_s": round(executed / eval_s, 1),
            "simulated_env_steps_per_s": round(simulated / eval_s, 1)}


def write_eval(cfg: StudyConfig, records, ckpt: Path, progress_ckpt: Path | None, dest: Path, *,
               interface: str, arrangement: str, seed: int, eval_s: float,
               key_hash: str | None, group=None, group_records=None) -> dict:
    """One cell's eval folder contents: episodes.csv, provenance.json (`key_hash`: the eval
    artifact's hash, None outside an arrangement), summary.json and the records. With `group`
    (the members evaluated together) and `group_records` (all their records) eval_s and the
    rates in the summary are the group's; the counts are this cell's."""
    from stagejax.rollout import csv as rollout_csv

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
    summary = eval_summary(cfg, [records], eval_s)
    if group is not None:  # the seconds were spent on every member: rates of the program
        whole = eval_summary(cfg, group_records, eval_s)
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
    run folder's (`run_inputs`)."""
    from stagejax.rollout import video

    marker = eval_dir / "videos" / f".{mode}.done"
    if marker.exists() or (mode == "failures" and (eval_dir / "videos" / ".all.done").exists()):
        return
    cfg = src.cfg
    if inputs is None:
        inputs = run_inputs(src, ckpt, progress_ckpt)
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": log, "devices": select_devices(devices),
              "phrases": inputs.phrases}
    paths = video.save_videos(src.scene(), inputs.agent(interface), cfg, load_records(eval_dir / RECORDS_FILE),
                              eval_dir / "videos", mode, **kwargs)
    art.atomic_write_json(marker, {"videos": [p.name for p in paths]})
    log(f"[video] {len(paths)} video(s) in {eval_dir / 'videos'}")
