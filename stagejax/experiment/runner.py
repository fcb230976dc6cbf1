"""The study's two arrangements as resumable steps over cached artifacts.

`Runner(cfg, opts).direct()` makes, where missing: the demos, the pretraining corpus and the
source checkpoint, then for every training seed and interface a fine-tune of
`cfg.train.direct_steps` from the source checkpoint and its evaluation; then the shared
progress model is used by every evaluation. `continuation()` continues each seed's Original
direct checkpoint for `cfg.train.continuation_steps` with every interface. `matched()` trains
Original alone from the source checkpoint for direct + continuation steps (the continuation
cells' budget; `ARRANGEMENT_SPECS` holds each arrangement's start, budget and interfaces).
`train.group_size` / `train.eval_group_size` cap the vmapped groups (`split_group`). Each (seed,
interface) evaluation writes its own CSV; `OUT/<arrangement>/episodes.csv` is assembled from
them in a fixed order (seeds in config order, interfaces in the study's order), so a run killed
at any point and started again ends with the same file as an uninterrupted run.

Every step folder is built in a temp folder and published whole with its `config.json` and a
`DONE.json` marker (experiment.artifacts), so a killed step is simply redone.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from stagejax import config as config_mod
from stagejax._host import NUM_TASKS, device_info, fmt_seconds, provenance, select_devices
from stagejax.config import INTERFACES, StudyConfig
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import source_quality
from stagejax.experiment.progress import Progress, Timer



@dataclass(frozen=True)
class Arrangement:
    """What makes one arrangement's checkpoints: where each seed's fine-tune starts, how many
    steps it trains (the sum of the named TrainConfig budgets) and which interfaces it has
    (None: every interface the config selects)."""

    name: str
    init: str  # "source": the pretrained checkpoint; "direct_original": the seed's Original direct
    budget: tuple[str, ...]  # TrainConfig fields summed into the step count
    interfaces: tuple[str, ...] | None = None
    about: str = ""

    def steps(self, train_cfg) -> int:
        return sum(int(getattr(train_cfg, f)) for f in self.budget)

    def cell_interfaces(self, cfg: StudyConfig) -> list[str]:
        wanted = cfg.interfaces if self.interfaces is None else self.interfaces
        return [i for i in INTERFACES if i in cfg.interfaces and i in wanted]


ARRANGEMENT_SPECS = {a.name: a for a in (
    Arrangement("direct", "source", ("direct_steps",),
                about="every interface fine-tuned from the source checkpoint"),
    Arrangement("continuation", "direct_original", ("continuation_steps",),
                about="each seed's Original direct checkpoint continued with every interface"),
    # The matched budget: Original alone for direct + continuation steps from the source, so
    # that "more steps" and "stage information" separate. train.train draws step t's batch
    # with fold_in(seed, t), so its first direct_steps batches are direct Original's; its
    # cosine schedule spans the whole budget (a direct run of that length, not a restart).
    Arrangement("matched", "source", ("direct_steps", "continuation_steps"), ("original",),
                about="Original fine-tuned directly for direct + continuation steps"),
)}
ARRANGEMENTS = tuple(ARRANGEMENT_SPECS)
_PARTIAL = object()  # a builder's answer: this piece is done, the artifact is not complete

# Fields of the config that change each artifact. Anything not listed (rollout.n_envs, the
# seed list itself, ...) can change without invalidating the cache; results must not depend on
# it. Upstream artifacts enter through their own hashes.
_OPT = ["weight_decay", "warmup_ratio", "grad_clip", "batch_size", "log_every"]
SPECS = {
    "demos": {"sim": None, "camera": None, "data": None},
    "corpus": {"sim": None, "camera": None, "data": None},
    "pretrain": {"model": None, "train": _OPT + ["pretrain_lr", "pretrain_steps", "pretrain_seed"]},
    "progress": {"model": None, "train": _OPT + ["lr", "progress_steps", "progress_seed"]},
    "direct": {"model": None, "train": _OPT + ["lr", "direct_steps"]},
    "continuation": {"model": None, "train": _OPT + ["lr", "continuation_steps"]},
    "matched": {"model": None, "train": _OPT + ["lr", "direct_steps", "continuation_steps"]},
    "eval": {"sim": None, "camera": None, "model": None,
             # eval_group enters as the group's members (Runner.key), as train.group does
             "rollout": [f.name for f in dataclasses.fields(config_mod.RolloutConfig)
                         if f.name not in ("n_envs", "eval_group", "source_check_episodes",
                                           "source_check_steps")]},
    "source_quality": {"sim": None, "camera": None, "model": None,
                       "data": ["tasks", "horizon"],
                       "rollout": ["action_stride", "progress_stride", "min_stage_frames",
                                   "rollout_seed", "lanes", "source_check_episodes",
                                   "source_check_steps"]},
}


@dataclass(frozen=True)
class RunOptions:
    out: Path
    force: bool = False  # rebuild artifacts that another config made
    devices: int | None = None  # None: all visible
    video: str = "none"  # none | failures | all
    only: str | None = None  # None | "train" | "eval"
    annotations: Path | None = None  # a user's annotation file instead of the generated one
    report: bool = True  # assemble episodes.csv and table.md at the end
    train_group: str | None = None  # cell | seed | all (vmapped); None: cfg.train.group
    tensorboard: bool = False  # also TensorBoard event files under OUT/tensorboard/


class Runner:
    """Orchestrates the study for one resolved config over one output folder."""

    def __init__(self, cfg: StudyConfig, opts: RunOptions, stream=None):
        self.cfg, self.opts, self.stream = cfg, opts, stream
        self.out = Path(opts.out)
        self._cache: dict = {}
        self._reported: set = set()
        self._eval_shares: dict = {}  # (arrangement, seed, interface) -> seconds (eval groups)

    # ------------------------------------------------------------------ small helpers

    def log(self, msg: str) -> None:
        import sys

        print(msg, file=self.stream or sys.stdout, flush=True)

    def _devices(self):
        return select_devices(self.opts.devices)

    def _record_timing(self, name: str, record: dict) -> None:
        path = self.out / "timings.json"
        try:
            data = json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            data = {}
        data.setdefault("steps", {})[name] = record
        data["preset"] = self.cfg.name
        data["device"] = device_info()
        art.atomic_write_json(path, data)

    def snapshot(self, folder: Path, key):
        """Where a training step keeps its state while it runs (`model.train.Snapshot`), so
        that a killed run resumes mid-way; tagged with the artifact's hash."""
        from stagejax.model.train import Snapshot

        folder = Path(folder)
        return Snapshot(str(folder.parent / f".{folder.name}.snapshot"), art.hash_key(key))

    def _step(self, name: str, folder: Path, key: dict, build, in_place: bool = False,
              snapshot=None):
        """Reuse `folder` if complete for `key`, else build it. `build(dir) -> dict | None`
        (extra timing info). Returns (folder, seconds, or None when reused).

        By default `build` fills a temp folder that is published whole. `in_place` steps
        (demos) write into `folder` itself because the builder resumes per task on its own;
        their DONE marker is still written last. `snapshot` (a training step's, see
        `Runner.snapshot`) is deleted once the folder is complete.
        """
        folder, seconds = self._build_step(name, folder, key, build, in_place)
        if snapshot is not None:
            _drop(snapshot)
        return folder, seconds

    def _build_step(self, name: str, folder: Path, key: dict, build, in_place: bool):
        folder = Path(folder)
        art.clean_stale_temps(folder.parent)
        if art.check_complete(folder, key, force=self.opts.force):
            if folder not in self._reported:  # say it once per process, not per use
                self._reported.add(folder)
                self.log(f"[{name}] reusing {folder}")
            return folder, None
        self.log(f"[{name}] building {folder}")
        with Timer() as t:
            if in_place:
                if self.opts.force and art.read_marker(folder) is not None:
                    shutil.rmtree(folder)  # made by another config: start it over
                folder.mkdir(parents=True, exist_ok=True)
                (folder / art.DONE).unlink(missing_ok=True)
                info = build(folder)
                if info is _PARTIAL:
                    return folder, None
                art.write_config(folder, self.cfg)
                art.mark_done(folder, key, step=name,
                              hash_of_config=config_mod.config_hash(self.cfg))
            else:
                with art.building(folder) as tmp:
                    info = build(tmp)
                    _write_step_config(tmp, self.cfg)
                    art.mark_done(tmp, key, step=name,
                                  hash_of_config=config_mod.config_hash(self.cfg))
        info = info if isinstance(info, dict) else {}
        record = {**t.record(), **info}
        self._record_timing(name, record)
        self.log(f"[{name}] done in {fmt_seconds(t.wall_s)} (compile {fmt_seconds(t.compile_s)})")
        return folder, t.wall_s

    # ------------------------------------------------------------------ keys (config only)

    def _annotation_hash(self) -> str | None:
        if self.opts.annotations is None:
            return None
        return art.hash_key({"bytes": Path(self.opts.annotations).read_bytes().hex()})

    def key(self, step: str, **extra) -> dict:
        """The artifact key of a step: selected config fields + upstream hashes + extras."""
        cfg = self.cfg
        if step in ("demos", "corpus"):
            # The format names the code's version of the artifact, so a folder made by older
            # code (another keep rule, other prompts) is rebuilt, not silently reused.
            return art.artifact_key(cfg, SPECS[step], format=_formats()[step])
        if step == "source_quality":
            return art.artifact_key(cfg, SPECS[step], {"pretrain": art.hash_key(
                self.key("pretrain"))}, format=source_quality.FORMAT)
        up = {"demos": art.hash_key(self.key("demos"))}
        imported = (art.read_marker(self.folder("demos")) or {}).get("source")
        if imported:  # demos imported from a dataset (demos --from-lerobot), not generated
            up["demos_source"] = art.hash_key({"source": imported})
        ann = self._annotation_hash()
        if ann:
            up["annotations"] = ann
        if step == "pretrain":
            up = {"corpus": art.hash_key(self.key("corpus"))}
            return art.artifact_key(cfg, SPECS[step], up, format=_formats()["checkpoint"])
        up["pretrain"] = art.hash_key(self.key("pretrain"))
        if step == "progress":
            return art.artifact_key(cfg, SPECS[step], up, format=_formats()["checkpoint"])
        if step in ARRANGEMENTS:
            seed, interface = extra["seed"], extra["interface"]
            if ARRANGEMENT_SPECS[step].init == "direct_original":
                up["source"] = art.hash_key(self.key("direct", seed=seed, interface="original"))
            more = {}
            members = self.train_group(step, seed, interface)
            if len(members) > 1:  # a vmapped program: its members are part of what made it
                more["group"] = [list(m) for m in members]
            # the checkpoint format: folders written by older code are rebuilt, not reused
            return art.artifact_key(cfg, SPECS[step], up, seed=seed, interface=interface,
                                    format=_formats()["checkpoint"], **more)
        if step == "eval":
            arrangement = extra["arrangement"]
            ck = self.key(arrangement, seed=extra["seed"], interface=extra["interface"])
            up = {"ckpt": art.hash_key(ck), "progress": art.hash_key(self.key("progress"))}
            more = {}
            members = self.eval_group(arrangement, extra["seed"], extra["interface"])
            if len(members) > 1:  # one vmapped program: records differ in float rounding
                more["group"] = [list(m) for m in members]
            return art.artifact_key(cfg, SPECS["eval"], up, arrangement=arrangement,
                                    seed=extra["seed"], interface=extra["interface"],
                                    format=_formats()["eval"], **more)
        raise ValueError(step)

    # ------------------------------------------------------------------ folders

    def folder(self, step: str, seed=None, interface=None, part=None) -> Path:
        if step == "demos":
            return art.step_dir(self.out, "demos")
        if step == "corpus":
            return art.step_dir(self.out, "pretrain", "corpus")
        if step == "pretrain":
            return art.step_dir(self.out, "pretrain", "ckpt")
        if step == "source_quality":
            return art.step_dir(self.out, "pretrain", "quality")
        if step == "progress":
            return art.step_dir(self.out, "progress", "ckpt")
        if step in ARRANGEMENTS:
            if part == "eval" and self.cfg.rollout.pointer != "learned":
                part = f"eval-{self.cfg.rollout.pointer}"  # beside the learned pointer's
            return art.step_dir(self.out, step, seed, interface, part)
        raise ValueError(step)

    # ------------------------------------------------------------------ steps

    def scenes(self) -> Path:
        def build(tmp):
            from stagejax import sim

            sim.write_scene_images(tmp, self.cfg)  # writes tmp/scenes/taskN.png
            inner = Path(tmp) / "scenes"
            if inner.is_dir():  # the step folder is OUT/scenes itself
                for p in inner.iterdir():
                    p.replace(Path(tmp) / p.name)
                inner.rmdir()

        key = art.artifact_key(self.cfg, {"sim": None, "camera": None})
        folder, _ = self._step("scenes", art.step_dir(self.out, "scenes"), key, build)
        return folder

    def demo_tasks(self) -> tuple[int, ...]:
        """Tasks with demonstrations (and corpus episodes): all ten unless the config's data
        section names fewer (`data.tasks`, for tiny presets)."""
        return tuple(getattr(self.cfg.data, "tasks", None) or range(NUM_TASKS))

    def demos(self, tasks=None) -> Path:
        """The demos of all ten tasks; `tasks` makes only those now (a resumable piece: the
        folder is marked complete once every task is there)."""
        def build(folder):
            from stagejax.data import demos

            if tasks is not None:
                demos.generate_demos(self.cfg, folder, tasks=list(tasks), log=self.log)
                missing = [t for t in self.demo_tasks()
                           if not (folder / f"task{t}.npz").is_file()]
                if missing:
                    self.log(f"[demos] tasks {list(tasks)} done; still missing {missing}")
                    return _PARTIAL
            demos.generate_demos(self.cfg, folder, tasks=list(self.demo_tasks()), log=self.log)

        folder, _ = self._step("demos", self.folder("demos"), self.key("demos"), build,
                               in_place=True)
        return folder

    def corpus(self) -> Path:
        def build(tmp):
            from stagejax.data import pretrain_corpus

            return pretrain_corpus.build_corpus(self.cfg, tmp, tasks=list(self.demo_tasks()),
                                                log=self.log)

        folder, _ = self._step("corpus", self.folder("corpus"), self.key("corpus"), build)
        return folder

    def pretrain(self) -> Path:
        corpus_dir = self.corpus()

        snap = self.snapshot(self.folder("pretrain"), self.key("pretrain"))

        def build(tmp):
            return _train_pretrain(self, corpus_dir, tmp, snap)

        folder, _ = self._step("pretrain", self.folder("pretrain"), self.key("pretrain"), build,
                               snapshot=snap)
        return folder

    def source_quality(self) -> Path:
        """OUT/pretrain/quality: the source checkpoint on its own first sub-tasks."""
        corpus_dir, source = self.corpus(), self.pretrain()

        def build(tmp):
            return _check_source(self, source, corpus_dir, tmp)

        folder, _ = self._step("source check", self.folder("source_quality"),
                               self.key("source_quality"), build)
        return folder

    def progress_model(self) -> Path:
        demos_dir, source = self.demos(), self.pretrain()

        snap = self.snapshot(self.folder("progress"), self.key("progress"))

        def build(tmp):
            return _train_progress(self, demos_dir, source, tmp, snap)

        folder, _ = self._step("progress", self.folder("progress"), self.key("progress"), build,
                               snapshot=snap)
        return folder

    def finetune(self, arrangement: str, seed: int, interface: str):
        """The checkpoint of one (arrangement, seed, interface), trained if missing."""
        folder = self.folder(arrangement, seed, interface, "ckpt")
        key = self.key(arrangement, seed=seed, interface=interface)
        if self.opts.only == "eval":
            if not art.check_complete(folder, key, force=False):
                raise ConfigError(f"--only eval: checkpoint {folder} is missing or incomplete; "
                                  f"run `{arrangement} --seeds {seed}, --interfaces {interface} "
                                  "--only train` first")
            return folder, None
        if art.check_complete(folder, key, force=self.opts.force):
            if folder not in self._reported:
                self._reported.add(folder)
                self.log(f"[{arrangement}/{seed}/{interface}/train] reusing {folder}")
            return folder, None
        demos_dir = self.demos()
        steps = ARRANGEMENT_SPECS[arrangement].steps(self.cfg.train)
        members = self.train_group(arrangement, seed, interface)
        if len(members) > 1:  # the group's wall time is reported by the cell that started it
            return folder, self._finetune_group(arrangement, members, demos_dir, steps)
        init_ckpt = self._init_ckpt(arrangement, seed)
        name = f"{arrangement}/{seed}/{interface}/train"
        snap = self.snapshot(folder, key)

        def build(tmp):
            return _train_finetune(self, demos_dir, init_ckpt, tmp, interface, steps, seed, snap)

        return self._step(name, folder, key, build, snapshot=snap)

    def _init_ckpt(self, arrangement: str, seed: int) -> Path:
        if ARRANGEMENT_SPECS[arrangement].init == "source":
            return self.pretrain()
        return self.finetune("direct", seed, "original")[0]

    def train_group(self, arrangement: str, seed: int, interface: str) -> list[tuple[int, str]]:
        """The cells trained together with (seed, interface) as one vmapped program.

        Fixed by the config and `--train-group` alone (never by which cells happen to be
        missing), so a resumed run retrains exactly the same program."""
        group = self.opts.train_group or self.cfg.train.group
        return self._group_members(arrangement, group, seed, interface, "train group",
                                   self.cfg.train.group_size)

    def eval_group(self, arrangement: str, seed: int, interface: str) -> list[tuple[int, str]]:
        """The cells evaluated together with (seed, interface) as one vmapped program
        (`rollout.eval_group`); like `train_group`, fixed by the config alone, so a resumed
        run re-evaluates exactly the same program."""
        return self._group_members(arrangement, self.cfg.rollout.eval_group, seed, interface,
                                   "eval group", self.cfg.train.eval_group_size)

    def _group_members(self, arrangement: str, group: str, seed: int, interface: str,
                       what: str, cap: int):
        """The members of (seed, interface)'s group: its cell, its seed's cells or all the
        arrangement's cells, then, with a cap (`train.group_size` / `train.eval_group_size`,
        0: none), the part of that list `split_group` puts (seed, interface) in."""
        cells = self._cells(arrangement)
        if group == "cell":
            members = [(seed, interface)]
        elif group == "seed":
            members = [(seed, i) for i in ARRANGEMENT_SPECS[arrangement].cell_interfaces(self.cfg)]
        elif group == "all":
            members = cells
        else:
            raise ConfigError(f"unknown {what} {group!r}; choose cell, seed or all")
        if cap < 0:
            raise ConfigError(f"{what} size {cap}: must be 0 (no cap) or a positive count")
        if (seed, interface) not in members:  # a cell outside the selection (a continuation's
            return members  # source when --interfaces leaves Original out): as before caps
        return next(part for part in split_group(members, cap) if (seed, interface) in part)

    def _finetune_group(self, arrangement, members, demos_dir, steps) -> float:
        """Train `members` together (model.train.train_many), publish each missing checkpoint,
        return the wall seconds."""
        inits = [self._init_ckpt(arrangement, s) for s, _ in members]
        todo = [m for m in members
                if not art.check_complete(self.folder(arrangement, *m, "ckpt"),
                                          self.key(arrangement, seed=m[0], interface=m[1]),
                                          force=self.opts.force)]
        name = _group_name(arrangement, members, "train")
        self.log(f"[{name}] training {len(members)} members as one program")
        keys = [self.key(arrangement, seed=s, interface=i) for s, i in members]
        group_key = {"members": keys}
        snap = self.snapshot(art.step_dir(self.out, arrangement) / f"group-{art.hash_key(group_key)}",
                             group_key)
        with Timer() as t:
            results, tok = _train_group(self, demos_dir, inits, members, steps, snap)
            for j, (s, i) in enumerate(members):
                if (s, i) not in todo:
                    continue
                with art.building(self.folder(arrangement, s, i, "ckpt")) as tmp:
                    _save_checkpoint(tmp, results[j], self.cfg, tok,
                                     {"phase": "finetune", "interface": i, "seed": s,
                                      "init": str(inits[j]), "group": [list(m) for m in members]},
                                     run=self, demos_dir=demos_dir)
                    _write_step_config(tmp, self.cfg)
                    art.mark_done(tmp, self.key(arrangement, seed=s, interface=i), step=name,
                                  hash_of_config=config_mod.config_hash(self.cfg))
        _drop(snap)
        self._record_timing(name, {**t.record(), "members": len(members)})
        self.log(f"[{name}] done in {fmt_seconds(t.wall_s)} (compile {fmt_seconds(t.compile_s)})")
        return t.wall_s

    def evaluate(self, arrangement: str, seed: int, interface: str):
        ckpt, _ = self.finetune(arrangement, seed, interface)
        progress_ckpt = self.progress_model()
        folder = self.folder(arrangement, seed, interface, "eval")
        key = self.key("eval", arrangement=arrangement, seed=seed, interface=interface)
        name = f"{arrangement}/{seed}/{interface}/eval"
        members = self.eval_group(arrangement, seed, interface)
        if len(members) > 1:
            self._evaluate_group(arrangement, members, progress_ckpt)
            share = self._eval_shares.pop((arrangement, seed, interface), None)
            if share is not None:  # published by its group in this process
                return folder, share

        def build(tmp):
            if len(members) > 1:  # _evaluate_group published every member or raised
                raise RuntimeError(f"{folder} missing after its group's evaluation")
            return _run_eval(self, ckpt, progress_ckpt, tmp, interface=interface,
                             arrangement=arrangement, seed=seed)

        folder, sec = self._step(name, folder, key, build)
        if sec is None and self.opts.video != "none":  # reused: add the videos asked for now
            _write_videos(self, ckpt, progress_ckpt, folder, interface)
        return folder, sec

    def _evaluate_group(self, arrangement, members, progress_ckpt) -> dict:
        """Evaluate `members` together (rollout.evaluate_many) if any of their eval folders is
        missing, and publish each missing one exactly as a cell's evaluation would. Returns
        {cell: its share of the wall seconds} for the cells published now ({} if none).

        Every member runs, even those already complete, so a cell's records never depend on
        which cells happened to be missing."""
        keys = {m: self.key("eval", arrangement=arrangement, seed=m[0], interface=m[1])
                for m in members}
        todo = [m for m in members
                if not art.check_complete(self.folder(arrangement, *m, "eval"), keys[m],
                                          force=self.opts.force)]
        if not todo:
            return {}
        for m in todo:  # temp folders of killed runs, as _step does
            art.clean_stale_temps(self.folder(arrangement, *m, "eval").parent)
        ckpts = [self.finetune(arrangement, s, i)[0] for s, i in members]
        name = _group_name(arrangement, members, "eval")
        self.log(f"[{name}] evaluating {len(members)} checkpoints as one program")
        with Timer() as t:
            records, eval_s = _eval_many(self, ckpts, progress_ckpt, members, arrangement)
            for j, (s, i) in enumerate(members):
                if (s, i) not in todo:
                    continue
                with art.building(self.folder(arrangement, s, i, "eval")) as tmp:
                    _write_eval(self, records[j], ckpts[j], progress_ckpt, tmp, interface=i,
                                arrangement=arrangement, seed=s, eval_s=eval_s,
                                group=members, group_records=records)
                    art.write_config(tmp, self.cfg)
                    art.mark_done(tmp, keys[(s, i)], step=name,
                                  hash_of_config=config_mod.config_hash(self.cfg))
        self._record_timing(name, {**t.record(), **_eval_summary(self.cfg, records, eval_s),
                                   "members": len(members)})
        self.log(f"[{name}] done in {fmt_seconds(t.wall_s)} (compile {fmt_seconds(t.compile_s)})")
        if self.opts.video != "none":  # videos stay per cell (their own pass)
            for j, (s, i) in enumerate(members):
                if (s, i) in todo:
                    _write_videos(self, ckpts[j], progress_ckpt,
                                  self.folder(arrangement, s, i, "eval"), i)
        # Each published cell reports its share of the group's wall (progress lines, ETA).
        shares = {(arrangement, *m): t.wall_s / len(todo) for m in todo}
        self._eval_shares.update(shares)
        return shares

    # ------------------------------------------------------------------ arrangements

    def _cells(self, arrangement: str) -> list[tuple[int, str]]:
        """(seed, interface) of every cell of the arrangement: seeds in config order, each
        with the arrangement's interfaces in the study's order."""
        if arrangement not in ARRANGEMENT_SPECS:
            raise ConfigError(f"unknown arrangement {arrangement!r}; choose from "
                              f"{list(ARRANGEMENTS)}")
        interfaces = ARRANGEMENT_SPECS[arrangement].cell_interfaces(self.cfg)
        if not interfaces:
            raise ConfigError(f"{arrangement} trains only {list(ARRANGEMENT_SPECS[arrangement].interfaces)}"
                              f", which the selected interfaces {list(self.cfg.interfaces)} leave out")
        return [(s, i) for s in self.cfg.train.seeds for i in interfaces]

    def run_arrangement(self, arrangement: str) -> Path:
        cells = self._cells(arrangement)
        per_cell = 1 if self.opts.only else 2
        prog = Progress(arrangement, total=len(cells) * per_cell, stream=self.stream)
        prog.line(f"{len(cells)} (seed, interface) cells, preset {self.cfg.name}, out {self.out}")
        # Shared prerequisites first, so the ETA counts only per-cell work.
        if self.opts.only != "eval":
            self.demos()
            self.pretrain()
            if self.cfg.rollout.source_check_episodes > 0:
                self.source_quality()
        if self.opts.only != "train":
            self.progress_model()
        for seed, interface in cells:
            label = config_mod.INTERFACE_LABELS[interface]
            if self.opts.only != "eval":
                _, sec = self.finetune(arrangement, seed, interface)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: checkpoint "
                          f"{'reused' if sec is None else 'trained in ' + fmt_seconds(sec)}")
            if self.opts.only != "train":
                folder, sec = self.evaluate(arrangement, seed, interface)
                k, n = _success_counts(folder / "episodes.csv")
                prog.add_success(label, k, n)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: {k}/{n} successes "
                          f"({'reused' if sec is None else 'evaluated in ' + fmt_seconds(sec)})")
        out_dir = art.step_dir(self.out, arrangement)
        if self.opts.only != "train" and self.opts.report:
            csv_path = self.assemble(arrangement)
            build_report(out_dir)
            self.log(f"[{arrangement}] wrote {csv_path} and {out_dir / 'table.md'}")
        return out_dir

    def direct(self) -> Path:
        return self.run_arrangement("direct")

    def continuation(self) -> Path:
        return self.run_arrangement("continuation")

    def matched(self) -> Path:
        return self.run_arrangement("matched")

    def assemble(self, arrangement: str) -> Path:
        """OUT/<arrangement>/episodes.csv from the per-cell CSVs, in a fixed order; `run` is
        the seed's position (1-based) in the config's seed list."""
        header, rows = None, []
        # Cells of this run's pointer, then those of the other pointer source where they are
        # complete for the same config otherwise: the report puts learned beside oracle.
        others = [Runner(dataclasses.replace(self.cfg, rollout=dataclasses.replace(
            self.cfg.rollout, pointer=p)), self.opts, self.stream)
            for p in config_mod.POINTERS if p != self.cfg.rollout.pointer]
        todo = [(self, s, i) for s, i in self._cells(arrangement)]
        for other in others:
            todo += [(other, s, i) for s, i in self._cells(arrangement)
                     if art.check_complete(other.folder(arrangement, s, i, "eval"),
                                           other.key("eval", arrangement=arrangement, seed=s,
                                                     interface=i), force=False)]
        for src, seed, interface in todo:
            path = src.folder(arrangement, seed, interface, "eval") / "episodes.csv"
            key = src.key("eval", arrangement=arrangement, seed=seed, interface=interface)
            if not art.check_complete(path.parent, key, force=False):
                raise ConfigError(f"cannot assemble {arrangement}: {path.parent} is incomplete")
            with open(path, newline="") as f:
                reader = csv.DictReader(f)
                if header is None:
                    header = reader.fieldnames
                elif reader.fieldnames != header:
                    raise ConfigError(f"{path} has columns {reader.fieldnames}, expected {header}")
                run = self.cfg.train.seeds.index(seed) + 1
                for row in reader:
                    row["arrangement"], row["run"], row["train_seed"] = arrangement, str(run), str(seed)
                    rows.append(row)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        dest = art.step_dir(self.out, arrangement, "episodes.csv")
        art.atomic_write_text(dest, buf.getvalue())
        art.write_config(dest.parent, self.cfg)
        art.atomic_write_json(dest.parent / ANNOTATION_INFO,
                              _annotation_info(self, self.folder("demos")))
        return dest

    # ------------------------------------------------------------------ one checkpoint

    def eval_checkpoint(self, ckpt: Path, interface: str | None = None, dest: Path | None = None,
                        arrangement: str = "eval", progress_ckpt: Path | None = None,
                        pointer: str | None = None) -> Path:
        """Evaluate one checkpoint folder from its files alone (`checkpoint.load_pretrained`):
        its weights, model, camera and data settings, prompts, tokenizer and norm stats, with
        this config's sim and rollout settings (tasks, episodes, seeds, lanes).

        interface: default the checkpoint's own. The stage pointer: the learned one with
        `progress_ckpt`, or else with OUT/progress/ckpt when --out holds a finished progress
        model that fits the checkpoint; otherwise the oracle's (the simulator's stage
        predicates; said in the log, provenance.json and the CSV's pointer column).
        pointer: "learned" (then a progress model must be found) or "oracle" forces one.
        Results go to `dest` (default OUT/eval/<interface>, OUT/eval-oracle/<interface>)."""
        from stagejax.model import checkpoint

        ckpt = Path(ckpt)
        bundle = checkpoint.load_pretrained(ckpt)
        interface = interface or bundle.interface.name
        if interface is None:
            raise ConfigError(f"--ckpt {ckpt} is a {bundle.phase or 'progress'} model without a "
                              "policy interface; name one with --interface")
        cfg = _eval_config(self, bundle)
        progress, pointer = self._eval_progress(bundle, progress_ckpt, pointer)
        cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, pointer=pointer))
        er = Runner(cfg, self.opts, self.stream)  # the evaluation's own config
        er._cache, er._reported = self._cache, self._reported
        if dest is None:
            dest = art.step_dir(self.out, "eval" if pointer == "learned" else "eval-oracle",
                                interface)
        dest = Path(dest)
        up = {"ckpt": checkpoint.content_hash(ckpt),
              "progress": checkpoint.content_hash(progress.path) if progress else "oracle"}
        if self.opts.annotations:
            up["annotations"] = self._annotation_hash()
        key = art.artifact_key(cfg, SPECS["eval"], up, arrangement=arrangement,
                               interface=interface, format=_formats()["eval"])
        seed = int((bundle.meta.get("extra") or {}).get("seed", -1))
        inputs = _standalone_inputs(er, bundle, progress)

        def build(tmp):
            return _run_eval(er, ckpt, progress.path if progress else None, tmp,
                             interface=interface, arrangement=arrangement, seed=seed,
                             inputs=inputs)

        folder, sec = er._step(f"eval/{interface}", dest, key, build)
        if sec is None and self.opts.video != "none":
            _write_videos(er, ckpt, progress.path if progress else None, folder, interface,
                          inputs=inputs)
        k, n = _success_counts(folder / "episodes.csv")
        self.log(f"[eval] {interface} ({pointer} pointer): {k}/{n} successes -> "
                 f"{folder / 'episodes.csv'}")
        return folder

    def _eval_progress(self, bundle, progress_ckpt, pointer):
        """(progress model bundle or None, pointer) of a standalone evaluation."""
        from stagejax.model import checkpoint

        if pointer is None and self.cfg.rollout.pointer != "learned":
            pointer = self.cfg.rollout.pointer  # --set rollout.pointer=oracle
        if progress_ckpt is not None:
            if pointer == "oracle":
                raise ConfigError("--pointer oracle does not use a progress model; leave out "
                                  "--progress-ckpt or --pointer oracle")
            progress = checkpoint.load_pretrained(progress_ckpt)
            problem = _progress_mismatch(bundle, progress)
            if problem:
                raise ConfigError(f"--progress-ckpt {progress_ckpt} does not fit --ckpt "
                                  f"{bundle.path}: {problem}")
            return progress, "learned"
        if pointer == "oracle":
            return None, "oracle"
        own = self.folder("progress")
        marker = art.read_marker(own)
        if marker is not None and marker.get("hash") == art.hash_key(self.key("progress")):
            progress = checkpoint.load_pretrained(own)
            problem = _progress_mismatch(bundle, progress)
            if not problem:
                self.log(f"[eval] progress model: {own}")
                return progress, "learned"
            self.log(f"[eval] not using {own}: {problem}")
        if pointer == "learned":
            raise ConfigError(f"--pointer learned needs a progress model: pass --progress-ckpt "
                              f"DIR (the progress/ckpt folder of the run that made --ckpt); "
                              f"{own} has none that fits")
        return None, self._oracle_fallback(bundle, own)

    def _oracle_fallback(self, bundle, own: Path) -> str:
        from stagejax.data.stages import ANNOTATION_SETS

        if bundle.interface.annotations not in ANNOTATION_SETS:  # a user's file: no predicates
            raise ConfigError(f"--ckpt {bundle.path} was trained on the annotation file "
                              f"{bundle.interface.annotations!r}, which has no oracle stage "
                              "predicates: pass --progress-ckpt DIR for the learned pointer")
        self.log("[eval] no progress model (no --progress-ckpt, none that fits in "
                 f"{own}): the stage pointer is the oracle's (the simulator's stage "
                 "predicates); pass --progress-ckpt DIR for the learned pointer")
        return "oracle"


def _eval_config(r: Runner, bundle) -> StudyConfig:
    """The config a standalone checkpoint is evaluated under: the checkpoint's model (but the
    evaluator's numerics: compute dtype, sampler steps), camera and data settings (what its
    inputs were trained on), with this run's sim and rollout settings."""
    from stagejax.model import checkpoint

    cfg = r.cfg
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
        r.log(f"[eval] from the checkpoint, not the preset: {', '.join(diffs)}")
    return new


def _progress_mismatch(bundle, progress) -> str | None:
    """Why a progress model cannot run beside a policy (one prompt table, one set of norm
    stats and one model config are shared by the rollout), or None."""
    import numpy as np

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


def _standalone_inputs(r: Runner, bundle, progress):
    """EvalInputs of a standalone checkpoint: everything from its own folder (the prompts'
    stage phrases from --annotations FILE when one is given)."""
    from stagejax.model.interfaces import PromptTable

    phrases = [list(p) for p in bundle.interface.stage_phrases]
    if r.opts.annotations:
        phrases = _stage_phrases(r, r.folder("demos"))
    prompts = PromptTable.build(bundle.tokenizer, r.cfg.model,
                                list(bundle.interface.instructions), phrases)
    return EvalInputs(prompts, bundle.norm_stats, bundle.params,
                      bundle.params if progress is None else progress.params, phrases)


def _group_name(arrangement: str, members, what: str) -> str:
    """A group's name in logs and timings.json: its members, or with many (30 seeds) its
    first and last member and the count (the parts of a split are consecutive)."""
    if len(members) <= 9:
        return f"{arrangement}/" + "+".join(f"{s}:{i}" for s, i in members) + f"/{what}"
    (s0, i0), (s1, i1) = members[0], members[-1]
    return f"{arrangement}/{s0}:{i0}..{s1}:{i1}(x{len(members)})/{what}"


def split_group(members: list, cap: int) -> list[list]:
    """`members` cut into consecutive parts of at most `cap` (0: one part), as even as can be:
    ceil(n / cap) parts, the first n mod parts one longer. Even parts mostly share one
    compiled shape (90 members, cap 40: 30 + 30 + 30, one program compiled once, where
    40 + 40 + 10 would compile two)."""
    members = list(members)
    if cap <= 0 or len(members) <= cap:
        return [members]
    parts = -(-len(members) // cap)
    size, extra = divmod(len(members), parts)
    out, start = [], 0
    for j in range(parts):
        end = start + size + (1 if j < extra else 0)
        out.append(members[start:end])
        start = end
    return out


def _success_counts(csv_path: Path) -> tuple[int, int]:
    k = n = 0
    with open(csv_path, newline="") as f:
        for row in csv.DictReader(f):
            n += 1
            k += str(row["success"]).strip().lower() in ("1", "true", "yes")
    return k, n


def build_report(arrangement_dir: Path) -> None:
    from stagejax.experiment import report as report_mod

    report_mod.build(arrangement_dir)


def report(out: Path) -> list[Path]:
    """Rebuild tables and plots of every arrangement found under `out`, from CSVs alone."""
    from stagejax.experiment import report as report_mod

    return report_mod.build_report(Path(out))


# ---------------------------------------------------------------------------------------
# The real work: calls into sim / data / model / rollout through their public functions.

TOKENIZER_FILE = "tokenizer.json"
TRAIN_LOG = "train_log.json"


def _formats() -> dict:
    """Format versions of the artifacts whose content changes with the code, not the config."""
    from stagejax.data import demos, pretrain_corpus
    from stagejax.model import checkpoint
    from stagejax.rollout import csv as rollout_csv

    return {"demos": demos.FORMAT, "corpus": pretrain_corpus.FORMAT,
            "eval": rollout_csv.FORMAT, "checkpoint": checkpoint.FORMAT}


def _cached(r: Runner, name, make):
    if name not in r._cache:
        r._cache[name] = make()
    return r._cache[name]


def _scene(r: Runner):
    from stagejax import sim

    return _cached(r, "scene", lambda: sim.build_scene(r.cfg.sim))


def _save_tokenizer(folder: Path, tok) -> None:
    from stagejax.model import checkpoint

    checkpoint.save_tokenizer(folder, tok)


def _load_tokenizer(folder: Path):
    from stagejax.model import checkpoint

    return checkpoint.load_tokenizer(folder)


def _write_step_config(folder: Path, cfg: StudyConfig) -> None:
    """A step folder's config.json; a checkpoint's own config.json (the same resolved config
    plus its `interface` and `checkpoint` sections) is kept."""
    from stagejax.model import checkpoint

    path = Path(folder) / checkpoint.CONFIG_FILE
    try:
        if "checkpoint" in json.loads(path.read_text()):
            return
    except (FileNotFoundError, json.JSONDecodeError, TypeError):
        pass
    art.write_config(folder, cfg)


def _interface_spec(r: Runner, interface: str | None, demos_dir: Path | None):
    """The interface a checkpoint records: its name and the LIBERO-10 prompts it runs with
    (the annotation in use when there are demos, else the selected set's phrases)."""
    from stagejax.data.stages import annotation_set
    from stagejax.model.checkpoint import InterfaceSpec
    from stagejax.model.tokenizer import task_languages

    if demos_dir is None:
        phrases, source = annotation_set(r.cfg.data.annotations).phrases, r.cfg.data.annotations
    else:
        phrases = _stage_phrases(r, demos_dir)
        source = (Path(r.opts.annotations).name if r.opts.annotations
                  else r.cfg.data.annotations)
    return InterfaceSpec(interface, r.cfg.data.k_max, tuple(task_languages()),
                         tuple(tuple(p) for p in phrases), source)


def _annotations_path(r: Runner, demos_dir: Path) -> Path:
    return Path(r.opts.annotations) if r.opts.annotations else Path(demos_dir) / "annotations.json"


def _finetune_data(r: Runner, demos_dir: Path):
    """(Dataset, NormStats) of the fine-tuning demos (first cfg.data.demos_per_task per task)."""
    from stagejax.data import dataset

    def make():
        return dataset.load_dataset(
            demos_dir, annotations_path=_annotations_path(r, demos_dir),
            demos_per_task=r.cfg.data.demos_per_task, tasks=list(r.demo_tasks()),
            k_max=r.cfg.data.k_max, horizon=r.cfg.data.horizon)

    return _cached(r, ("finetune_data", str(demos_dir)), make)


def _stage_phrases(r: Runner, demos_dir: Path) -> list:
    """Every LIBERO-10 task's stage phrases: from the annotation file in use (which may be a
    user's), the selected annotation set's (`data.annotations`) for tasks it leaves out."""
    from stagejax.data import annotations
    from stagejax.data.stages import annotation_set

    fallback = annotation_set(r.cfg.data.annotations).phrases
    ann = annotations.load(_annotations_path(r, demos_dir), k_max=r.cfg.data.k_max)
    have = set(ann.task_ids)
    return [ann.task(t).phrases if t in have else fallback[t] for t in range(len(fallback))]


ANNOTATION_INFO = "annotation_set.json"  # beside episodes.csv: the stages the run used


def _annotation_info(r: Runner, demos_dir: Path) -> dict:
    """Which stage annotation a run used, for its report: the set's name, or the user's file
    (with its sha256, and the set named inside it, if any); stages per task."""
    import hashlib

    from stagejax.data import annotations
    from stagejax.data.stages import annotation_set

    path = _annotations_path(r, demos_dir)
    info = {"set": r.cfg.data.annotations, "file": None, "file_set": None, "sha256": None,
            "k_max": r.cfg.data.k_max,
            "stages_per_task": {str(t): k for t, k in
                                enumerate(annotation_set(r.cfg.data.annotations).stages_per_task)}}
    if r.opts.annotations:
        info.update(set=None, file=str(Path(r.opts.annotations).resolve()))
    if Path(path).is_file():  # the file in use (always there after a real run)
        ann = annotations.load(path, k_max=r.cfg.data.k_max)
        info.update(file_set=ann.set_name, sha256=hashlib.sha256(Path(path).read_bytes()).hexdigest(),
                    stages_per_task={str(t.task_id): len(t.phrases) for t in ann.tasks})
    return info


def _task_prompts(r: Runner, tok, demos_dir: Path):
    """One prompt row per LIBERO-10 task: its instruction and its stage phrases."""
    from stagejax.model.interfaces import PromptTable
    from stagejax.model.tokenizer import task_languages

    def make():
        return PromptTable.build(tok, r.cfg.model, list(task_languages()),
                                 _stage_phrases(r, demos_dir))

    return _cached(r, ("task_prompts", tok.fingerprint, str(demos_dir)), make)


def _load_params(ckpt: Path, cfg: StudyConfig):
    from stagejax.model import checkpoint

    return checkpoint.load(ckpt, cfg).params


def _save_checkpoint(folder: Path, result, cfg: StudyConfig, tok, extra: dict, *,
                     run: Runner, demos_dir: Path | None, norm_stats=None) -> dict:
    """A standalone checkpoint (weights, config + interface, tokenizer, norm stats; the
    optimizer state under training_state/) and its training log. norm_stats: default the
    fine-tuning demos' (those of `demos_dir`); the interface: `extra`'s phase and interface,
    with the prompts of `_interface_spec`."""
    from stagejax.model import checkpoint, train

    if norm_stats is None:
        norm_stats = _finetune_data(run, demos_dir)[1]
    name = {"pretrain": "original", "progress": None}.get(extra.get("phase"),
                                                          extra.get("interface"))
    interface = _interface_spec(run, name, demos_dir)
    # checkpoint.save publishes the folder as a whole (replacing it), so the log goes in
    # afterwards.
    checkpoint.save(folder, result.params, result.opt_state, int(result.step), cfg, extra,
                    tokenizer=tok, norm_stats=norm_stats, interface=interface)
    log = result.log
    train.write_log(Path(folder) / TRAIN_LOG, log)
    return {"train_steps": int(result.step),
            "train_compile_s": round(sum(log.get("compile_s", {}).values()), 3),
            "train_s": round(float(log.get("train_s", 0.0)), 3),
            "train_steps_per_s": round(float(log.get("steps_per_s", 0.0)), 3)}


def _drop(snapshot) -> None:
    """Remove a finished step's training snapshot (and a group's live train log)."""
    Path(snapshot.path).unlink(missing_ok=True)
    Path(snapshot.path + ".train_log.jsonl").unlink(missing_ok=True)


def _watch(r: Runner, snapshot, jsonl_dir: Path | None = None) -> dict:
    """`train.train` keywords for the live logs: `train_log.jsonl` in the folder being built
    (jsonl_dir, so it is published with the checkpoint; a group, trained before its members'
    folders exist, keeps it beside its snapshot) and, with --tensorboard, event files under
    OUT/tensorboard/<the step's path> (e.g. direct/101/original/ckpt)."""
    if snapshot is None:  # (callers outside the runner's steps)
        return {"jsonl_path": None if jsonl_dir is None else Path(jsonl_dir) / "train_log.jsonl"}
    snap = Path(snapshot.path)
    jsonl = (Path(jsonl_dir) / "train_log.jsonl" if jsonl_dir is not None
             else Path(snapshot.path + ".train_log.jsonl"))
    tb = None
    if r.opts.tensorboard:
        step = snap.name.removeprefix(".").removesuffix(".snapshot")
        tb = r.out / "tensorboard" / snap.parent.relative_to(r.out) / step
    return {"jsonl_path": jsonl, "tensorboard": tb}


def _train_pretrain(r: Runner, corpus_dir: Path, tmp: Path, snapshot=None) -> dict:
    import jax

    from stagejax.data import pretrain_corpus
    from stagejax.model import policy, train
    from stagejax.model.interfaces import PromptTable
    from stagejax.model.tokenizer import Tokenizer

    cfg = r.cfg
    corpus = pretrain_corpus.load_corpus(corpus_dir, horizon=cfg.data.horizon)
    tok = Tokenizer.build(tuple(corpus.instructions))
    prompts = PromptTable.build(tok, cfg.model, list(corpus.instructions), list(corpus.phrases))
    params = policy.init(jax.random.PRNGKey(cfg.train.pretrain_seed), cfg.model)
    mask = policy.trainable_mask(params, "pretrain")
    result = train.train(params, mask, loss_name="flow", dataset=corpus.dataset, prompts=prompts,
                         interface="original", cfg=cfg, steps=cfg.train.pretrain_steps,
                         seed=cfg.train.pretrain_seed, lr=cfg.train.pretrain_lr, name="pretrain", snapshot=snapshot,
                         **_watch(r, snapshot, tmp))
    # Its interface: the LIBERO-10 prompts it is evaluated with (the selected set's phrases;
    # the pretraining corpus prompts are never LIBERO's).
    return _save_checkpoint(tmp, result, cfg, tok, {"phase": "pretrain"}, run=r,
                            demos_dir=None, norm_stats=corpus.norm_stats)


def _check_source(r: Runner, source: Path, corpus_dir: Path, tmp: Path) -> dict:
    from stagejax.model import checkpoint

    res = source_quality.measure(_scene(r), checkpoint.load_pretrained(source), corpus_dir,
                                 r.cfg, log=r.log)
    art.atomic_write_json(Path(tmp) / source_quality.FILE, res)
    art.atomic_write_text(Path(tmp) / "source_quality.md", source_quality.markdown(res))
    r.log(f"[source check] first sub-task done in {res['mean_success']:.0%} of "
          f"{sum(v['episodes'] for v in res['per_task'].values())} episodes")
    return {"mean_success": res["mean_success"]}


def _train_progress(r: Runner, demos_dir: Path, source: Path, tmp: Path, snapshot=None) -> dict:
    from stagejax.model import policy, train

    cfg = r.cfg
    tok = _load_tokenizer(source)
    dataset, _ = _finetune_data(r, demos_dir)
    prompts = _task_prompts(r, tok, demos_dir)
    params = _load_params(source, cfg)
    mask = policy.trainable_mask(params, "progress")
    result = train.train(params, mask, loss_name="progress", dataset=dataset, prompts=prompts,
                         interface="original", cfg=cfg, steps=cfg.train.progress_steps,
                         seed=cfg.train.progress_seed, name="progress", snapshot=snapshot, **_watch(r, snapshot, tmp))
    return _save_checkpoint(tmp, result, cfg, tok, {"phase": "progress"}, run=r,
                            demos_dir=demos_dir)


def _train_finetune(r: Runner, demos_dir: Path, init_ckpt: Path, tmp: Path, interface: str,
                    steps: int, seed: int, snapshot=None) -> dict:
    from stagejax.model import policy, train

    cfg = r.cfg
    tok = _load_tokenizer(init_ckpt)
    dataset, _ = _finetune_data(r, demos_dir)
    prompts = _task_prompts(r, tok, demos_dir)
    params = _load_params(init_ckpt, cfg)
    mask = policy.trainable_mask(params, "finetune")
    result = train.train(params, mask, loss_name="flow", dataset=dataset, prompts=prompts,
                         interface=interface, cfg=cfg, steps=steps, seed=seed,
                         name=f"finetune {seed} {interface}", snapshot=snapshot,
                         **_watch(r, snapshot, tmp))
    return _save_checkpoint(tmp, result, cfg, tok,
                            {"phase": "finetune", "interface": interface, "seed": seed,
                             "init": str(init_ckpt)}, run=r, demos_dir=demos_dir)


def _train_group(r: Runner, demos_dir: Path, inits: list[Path], members, steps: int,
                 snapshot=None):
    """train_many over members (seed, interface); member j starts from inits[j]."""
    import jax
    import jax.numpy as jnp

    from stagejax.model import policy, train

    cfg = r.cfg
    toks = {_load_tokenizer(p).fingerprint: _load_tokenizer(p) for p in inits}
    if len(toks) != 1:
        raise ConfigError(f"checkpoints {inits} use different tokenizers")
    tok = next(iter(toks.values()))
    dataset, _ = _finetune_data(r, demos_dir)
    prompts = _task_prompts(r, tok, demos_dir)
    unique = {str(p): _load_params(p, cfg) for p in inits}
    if len(unique) == 1:
        params = next(iter(unique.values()))
    else:
        params = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs),
                                        *[unique[str(p)] for p in inits])
    mask = policy.trainable_mask(next(iter(unique.values())), "finetune")
    # The members are split over the selected devices (`--devices`); results do not depend
    # on how many.
    result = train.train_many(params, mask, loss_name="flow", dataset=dataset, prompts=prompts,
                              interfaces_=[i for _, i in members], cfg=cfg, steps=steps,
                              seeds=[s for s, _ in members], name=f"finetune x{len(members)}", devices=r._devices(),
                              snapshot=snapshot, **_watch(r, snapshot))
    per_member = [train.TrainResult(train.member(result.params, j),
                                    train.member(result.opt_state, j), result.step, result.log)
                  for j in range(len(members))]
    return per_member, tok


def _eval_inputs(r: Runner, ckpt: Path):
    """(scene, prompts, norm stats) of an evaluation with the checkpoint's tokenizer."""
    from stagejax.data.dataset import NormStats

    demos_dir = r.folder("demos")
    prompts = _task_prompts(r, _load_tokenizer(ckpt), demos_dir)
    return _scene(r), prompts, NormStats.load(demos_dir / "norm_stats.json")


class EvalInputs(NamedTuple):
    """What an evaluation of one checkpoint runs with, when it does not come from the run
    folder (a standalone checkpoint; progress_params are the policy's for the oracle
    pointer, which never runs them)."""

    prompts: Any
    norm_stats: Any
    params: dict
    progress_params: dict
    phrases: list


def _run_eval(r: Runner, ckpt: Path, progress_ckpt: Path | None, tmp: Path, *, interface: str,
              arrangement: str, seed: int, inputs: EvalInputs | None = None) -> dict:
    import time as _time

    from stagejax import rollout

    cfg = r.cfg
    if inputs is None:
        scene, prompts, norm = _eval_inputs(r, ckpt)
        params, progress_params = _load_params(ckpt, cfg), _load_params(progress_ckpt, cfg)
    else:
        scene, prompts, norm = _scene(r), inputs.prompts, inputs.norm_stats
        params, progress_params = inputs.params, inputs.progress_params
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": r.log, "devices": r._devices(),
              "label": f"{arrangement} {seed} {interface}"}
    t0 = _time.perf_counter()
    records = rollout.evaluate(scene, params, progress_params, interface, prompts, norm, cfg,
                               cfg.rollout.tasks, cfg.rollout.episodes_per_task, **kwargs)
    eval_s = _time.perf_counter() - t0
    summary = _write_eval(r, records, ckpt, progress_ckpt, tmp, interface=interface,
                          arrangement=arrangement, seed=seed, eval_s=eval_s)
    if r.opts.video != "none":
        _write_videos(r, ckpt, progress_ckpt, tmp, interface, inputs=inputs)
    return summary


def _eval_many(r: Runner, ckpts: list[Path], progress_ckpt: Path, members, arrangement: str):
    """rollout.evaluate_many over the members' checkpoints -> ([records] per member, seconds)."""
    import time as _time

    from stagejax import rollout
    from stagejax.rollout.evaluation import stack_params

    cfg = r.cfg
    fps = {_load_tokenizer(p).fingerprint for p in ckpts}
    if len(fps) != 1:  # one prompt table is shared by every member
        raise ConfigError(f"checkpoints {[str(p) for p in ckpts]} use different tokenizers")
    scene, prompts, norm = _eval_inputs(r, ckpts[0])
    params = stack_params([_load_params(p, cfg) for p in ckpts])
    progress_params = _load_params(progress_ckpt, cfg)
    label = f"{arrangement} x{len(members)}"
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": r.log, "devices": r._devices(),
              "label": label}
    t0 = _time.perf_counter()
    records = rollout.evaluate_many(scene, params, progress_params, [i for _, i in members],
                                    prompts, norm, cfg, cfg.rollout.tasks,
                                    cfg.rollout.episodes_per_task, **kwargs)
    return records, _time.perf_counter() - t0


def _eval_summary(cfg, records_list, eval_s: float) -> dict:
    """Counts and throughput of the records evaluated in `eval_s` seconds (one cell, or
    every member of a group: then the rates are the group program's)."""
    import numpy as np

    n = sum(len(rec) for rec in records_list)
    k = sum(int(np.sum(rec.success)) for rec in records_list)
    executed = sum(int(np.sum(rec.steps)) for rec in records_list)
    simulated = n * (cfg.rollout.max_steps + cfg.sim.wait_steps)
    return {"episodes": n, "successes": k, "success_rate": k / n if n else None,
            "eval_s": round(eval_s, 3), "executed_env_steps": executed,
            "executed_env_steps_per_s": round(executed / eval_s, 1),
            "simulated_env_steps_per_s": round(simulated / eval_s, 1)}


def _write_eval(r: Runner, records, ckpt: Path, progress_ckpt: Path, tmp: Path, *,
                interface: str, arrangement: str, seed: int, eval_s: float,
                group=None, group_records=None) -> dict:
    """One cell's eval folder contents: episodes.csv, provenance.json, summary.json and the
    records. With `group` (the members evaluated together) and `group_records` (all their
    records) eval_s and the rates in the summary are the group's; the counts are this cell's."""
    from stagejax.rollout import csv as rollout_csv

    cfg = r.cfg
    run = cfg.train.seeds.index(seed) + 1 if seed in cfg.train.seeds else 0
    rows = rollout_csv.records_to_rows(records, arrangement=arrangement, interface=interface,
                                       run=run, train_seed=seed)
    rollout_csv.write_rows(tmp / "episodes.csv", rows)
    extra = {} if group is None else {"eval_group": [list(m) for m in group]}
    art.atomic_write_json(tmp / "provenance.json", provenance(
        config_hash=art.hash_key(r.key("eval", arrangement=arrangement, seed=seed,
                                       interface=interface))
        if arrangement in ARRANGEMENTS else None,
        study_config_hash=config_mod.config_hash(cfg), checkpoint=str(ckpt),
        progress_checkpoint=None if progress_ckpt is None else str(progress_ckpt),
        pointer=cfg.rollout.pointer, interface=interface, arrangement=arrangement,
        train_seed=seed, **extra))
    summary = _eval_summary(cfg, [records], eval_s)
    if group is not None:  # the seconds were spent on every member: rates of the program
        whole = _eval_summary(cfg, group_records, eval_s)
        summary.update(executed_env_steps_per_s=whole["executed_env_steps_per_s"],
                       simulated_env_steps_per_s=whole["simulated_env_steps_per_s"],
                       eval_group_members=len(group))
    art.atomic_write_json(tmp / "summary.json", summary)
    _save_records(tmp / RECORDS_FILE, records)
    return summary


RECORDS_FILE = "records.npz"


def _save_records(path: Path, records) -> None:
    import numpy as np

    arrays = {f.name: getattr(records, f.name) for f in dataclasses.fields(records)}
    with art.atomic_writer(path, "wb") as f:
        np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})


def _load_records(path: Path):
    import numpy as np

    from stagejax.rollout.evaluation import EpisodeRecords

    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    for name in ("interface", "rollout_seed"):
        fields[name] = int(fields[name])
    return EpisodeRecords(**fields)


def _write_videos(r: Runner, ckpt: Path, progress_ckpt: Path | None, eval_dir: Path,
                  interface: str, inputs: EvalInputs | None = None):
    """Videos of the chosen episodes (`--video failures|all`) into eval_dir/videos; a marker
    per mode lets a later run with videos fill in a reused evaluation."""
    from stagejax.data.dataset import NormStats
    from stagejax.rollout import video

    marker = eval_dir / "videos" / f".{r.opts.video}.done"
    if marker.exists() or (r.opts.video == "failures"
                           and (eval_dir / "videos" / ".all.done").exists()):
        return
    cfg, demos_dir = r.cfg, r.folder("demos")
    if inputs is None:
        tok = _load_tokenizer(ckpt)
        inputs = EvalInputs(_task_prompts(r, tok, demos_dir),
                            NormStats.load(demos_dir / "norm_stats.json"),
                            _load_params(ckpt, cfg), _load_params(progress_ckpt, cfg),
                            _stage_phrases(r, demos_dir))
    kwargs = {"n_envs": cfg.rollout.n_envs, "log": r.log, "devices": r._devices(),
              "phrases": inputs.phrases}
    paths = video.save_videos(
        _scene(r), inputs.params, inputs.progress_params, interface, inputs.prompts,
        inputs.norm_stats, cfg, _load_records(eval_dir / RECORDS_FILE), eval_dir / "videos",
        r.opts.video, **kwargs)
    art.atomic_write_json(marker, {"videos": [p.name for p in paths]})
    r.log(f"[video] {len(paths)} video(s) in {eval_dir / 'videos'}")
