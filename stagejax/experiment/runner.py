"""The study's arrangements as resumable steps over cached artifacts.

`Runner(cfg, opts).run_arrangement(name)` makes, where missing: the demos, the pretraining
corpus and the source checkpoint, the shared progress model, the source check (step 0 of the
direct fine-tune with every interface, whose pointer the progress model drives), then for
every cell (seed,
interface) of the arrangement (`experiment.arrangements`: where each fine-tune starts, its
step budget, its interfaces) a checkpoint and its evaluation. `train.group_size` /
`train.eval_group_size` cap the vmapped groups (`groups.split_group`). Each (seed, interface)
evaluation writes its own CSV; `OUT/<arrangement>/episodes.csv` is assembled from them in a
fixed order (seeds in config order, interfaces in the study's order), so a run killed at any
point and started again ends with the same file as an uninterrupted run.

Every step folder is built in a temp folder and published whole with its `config.json` and a
`DONE.json` marker (experiment.artifacts), so a killed step is simply redone.

The runner only schedules: which step runs, in which order, the reuse of finished artifacts,
progress lines and timings. The keys and folders are `artifacts.step_key` / `step_folder`, the
cells and their groups `experiment.groups`, the work itself `experiment.jobs`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from stagejax import config as config_mod
from stagejax._host import device_info, fmt_seconds
from stagejax.config import StudyConfig
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import groups, jobs
from stagejax.experiment import report as report_mod
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.experiment.progress import Progress, Timer
from stagejax.model import checkpoint
from stagejax.model.train import Snapshot

_PARTIAL = object()  # a builder's answer: this piece is done, the artifact is not complete


@dataclass(frozen=True)
class RunOptions:
    out: Path
    force: bool = False  # rebuild artifacts that another config made
    devices: int | None = None  # None: all visible
    video: str = "none"  # none | failures | all
    only: str | None = None  # None | "train" | "eval"
    annotations: Path | None = None  # a user's annotation file instead of the generated one
    report: bool = True  # assemble episodes.csv and table.md at the end
    tensorboard: bool = False  # also TensorBoard event files under OUT/tensorboard/


class Runner:
    """Orchestrates the study for one resolved config over one output folder."""

    def __init__(self, cfg: StudyConfig, opts: RunOptions, stream=None, *,
                 cache: jobs.SourceCache | None = None):
        self.cfg, self.opts, self.stream = cfg, opts, stream
        self.out = Path(opts.out)
        self.cache = jobs.SourceCache() if cache is None else cache  # what the jobs build once
        self._reported: set = set()
        self._eval_shares: dict = {}  # (arrangement, seed, interface) -> seconds (eval groups)
        self._annotations_hash: str | None = None

    def sibling(self, cfg: StudyConfig) -> "Runner":
        """A Runner of another config over the same folder, sharing this one's cache and its
        "reusing" lines (an evaluation's own config, the other pointer's cells)."""
        other = Runner(cfg, self.opts, self.stream, cache=self.cache)
        other._reported = self._reported
        return other

    # ------------------------------------------------------------------ small helpers

    def log(self, msg: str) -> None:
        print(msg, file=self.stream or sys.stdout, flush=True)

    def _sources(self) -> jobs.Sources:
        return jobs.Sources(self.cfg, self.folder("demos"), self.opts.annotations, self.cache)

    def _logs(self, snapshot, jsonl_dir=None) -> dict:
        return jobs.train_logs(snapshot, jsonl_dir, out=self.out,
                               tensorboard=self.opts.tensorboard)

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

    def _done(self, name: str, t: Timer, record: dict) -> None:
        self._record_timing(name, record)
        self.log(f"[{name}] done in {fmt_seconds(t.wall_s)} (compile {fmt_seconds(t.compile_s)})")

    def _reuse(self, name: str, folder: Path) -> None:
        if folder not in self._reported:  # say it once per process, not per use
            self._reported.add(folder)
            self.log(f"[{name}] reusing {folder}")

    def snapshot(self, folder: Path, key):
        """Where a training step keeps its state while it runs (`model.train.Snapshot`), so
        that a killed run resumes mid-way; tagged with the artifact's hash."""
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
            self._reuse(name, folder)
            return folder, None
        self.log(f"[{name}] building {folder}")
        with Timer() as t:
            if in_place:
                if self.opts.force and art.read_marker(folder) is not None:
                    shutil.rmtree(folder)  # made by another config: start it over
                folder.mkdir(parents=True, exist_ok=True)
                # The builder resumes from the files it finds: drop those damaged since
                # publication so that they are made again, not reused.
                for path, _ in art.damaged_files(folder):
                    path.unlink(missing_ok=True)
                (folder / art.DONE).unlink(missing_ok=True)
                info = build(folder)
                if info is _PARTIAL:
                    return folder, None
                art.finish_step(folder, self.cfg, key, name)
            else:
                with art.publish_step(folder, self.cfg, key, name) as tmp:
                    info = build(tmp)
        info = info if isinstance(info, dict) else {}
        self._done(name, t, {**t.record(), **info})
        return folder, t.wall_s

    # ------------------------------------------------------------------ keys and folders

    def _annotation_hash(self) -> str | None:
        if self.opts.annotations is None:
            return None
        if self._annotations_hash is None:  # the user's file, read once
            self._annotations_hash = art.hash_key(
                {"bytes": Path(self.opts.annotations).read_bytes().hex()})
        return self._annotations_hash

    def _demos_source(self) -> str | None:
        """The dataset the demos were imported from (their DONE marker's `source`); read each
        time, since an import may replace the demos while this Runner lives (a small file)."""
        return (art.read_marker(self.folder("demos")) or {}).get("source")

    def key(self, step: str, **cell) -> dict:
        """The artifact key of a step (`artifacts.step_key`) for this config and run folder."""
        return art.step_key(self.cfg, step, demos_source=self._demos_source(),
                            annotations=self._annotation_hash(), **cell)

    def folder(self, step: str, seed=None, interface=None, part=None) -> Path:
        return art.step_folder(self.out, step, seed, interface, part,
                               pointer=self.cfg.rollout.pointer,
                               horizon=art.eval_horizon(self.cfg))

    # ------------------------------------------------------------------ steps

    def scenes(self) -> Path:
        def build(tmp):
            jobs.write_scenes(self.cfg, tmp)

        key = art.artifact_key(self.cfg, {"sim": None, "camera": None})
        folder, _ = self._step("scenes", art.step_dir(self.out, "scenes"), key, build)
        return folder

    def demos(self, tasks=None) -> Path:
        """The demos of all ten tasks; `tasks` makes only those now (a resumable piece: the
        folder is marked complete once every task is there)."""
        def build(folder):
            missing = jobs.make_demos(self._sources(), folder, tasks=tasks, log=self.log)
            return _PARTIAL if missing else None

        folder, _ = self._step("demos", self.folder("demos"), self.key("demos"), build,
                               in_place=True)
        return folder

    def corpus(self) -> Path:
        def build(tmp):
            return jobs.make_corpus(self._sources(), tmp, log=self.log)

        folder, _ = self._step("corpus", self.folder("corpus"), self.key("corpus"), build)
        return folder

    def pretrain(self) -> Path:
        corpus_dir = self.corpus()
        folder, key = self.folder("pretrain"), self.key("pretrain")
        snap = self.snapshot(folder, key)

        def build(tmp):
            return jobs.train_pretrain(self.cfg, corpus_dir, tmp, snapshot=snap,
                                       logs=self._logs(snap, tmp), log=self.log)

        folder, _ = self._step("pretrain", folder, key, build, snapshot=snap)
        return folder

    def source_quality(self) -> Path:
        """OUT/pretrain/quality: the source checkpoint as the direct fine-tune's step 0, with
        every interface (`experiment.source_quality`); after the progress model, which drives
        the pointer."""
        source, progress_ckpt = self.pretrain(), self.progress_model()

        def build(tmp):
            return jobs.check_source(self._sources(), source, progress_ckpt, tmp, log=self.log,
                                     devices=self.opts.devices)

        folder, _ = self._step("source check", self.folder("source_quality"),
                               self.key("source_quality"), build)
        return folder

    def progress_model(self) -> Path:
        self.demos()
        source = self.pretrain()
        folder, key = self.folder("progress"), self.key("progress")
        snap = self.snapshot(folder, key)

        def build(tmp):
            return jobs.train_progress(self._sources(), source, tmp, snapshot=snap,
                                       logs=self._logs(snap, tmp))

        folder, _ = self._step("progress", folder, key, build, snapshot=snap)
        return folder

    def finetune(self, arrangement: str, seed: int, interface: str):
        """The checkpoint of one (arrangement, seed, interface), trained if missing."""
        folder = self.folder(arrangement, seed, interface, "ckpt")
        key = self.key(arrangement, seed=seed, interface=interface)
        name = f"{arrangement}/{seed}/{interface}/train"
        if self.opts.only == "eval":
            if not art.check_complete(folder, key, force=False):
                raise ConfigError(f"--only eval: checkpoint {folder} is missing or incomplete; "
                                  f"run `{arrangement} --seeds {seed}, --interfaces {interface} "
                                  "--only train` first")
            return folder, None
        if art.check_complete(folder, key, force=self.opts.force):
            self._reuse(name, folder)
            return folder, None
        self.demos()
        steps = ARRANGEMENTS[arrangement].steps(self.cfg.train)
        members = groups.train_group(self.cfg, arrangement, seed, interface)
        if len(members) > 1:  # the group's wall time is reported by the cell that started it
            return folder, self._finetune_group(arrangement, members, steps)
        init_ckpt = self._init_ckpt(arrangement, seed)
        snap = self.snapshot(folder, key)

        def build(tmp):
            return jobs.train_finetune(self._sources(), init_ckpt, tmp, interface=interface,
                                       steps=steps, seed=seed, snapshot=snap,
                                       logs=self._logs(snap, tmp))

        return self._step(name, folder, key, build, snapshot=snap)

    def _init_ckpt(self, arrangement: str, seed: int) -> Path:
        """Where the arrangement's fine-tune of `seed` starts (its record's `init`)."""
        init = ARRANGEMENTS[arrangement].init
        if init is None:
            return self.pretrain()
        return self.finetune(init[0], seed, init[1])[0]

    def _finetune_group(self, arrangement, members, steps) -> float:
        """Train `members` together (model.train.train_many), publish each missing checkpoint,
        return the wall seconds."""
        inits = [self._init_ckpt(arrangement, s) for s, _ in members]
        keys = {m: self.key(arrangement, seed=m[0], interface=m[1]) for m in members}
        todo = [m for m in members
                if not art.check_complete(self.folder(arrangement, *m, "ckpt"), keys[m],
                                          force=self.opts.force)]
        name = groups.group_name(arrangement, members, "train")
        self.log(f"[{name}] training {len(members)} members as one program")
        group_key = {"members": [keys[m] for m in members]}
        snap = self.snapshot(art.step_dir(self.out, arrangement) / f"group-{art.hash_key(group_key)}",
                             group_key)
        src = self._sources()
        with Timer() as t:
            results, tok = jobs.train_group(src, inits, members, steps,
                                            devices=self.opts.devices, snapshot=snap,
                                            logs=self._logs(snap))
            for j, (s, i) in enumerate(members):
                if (s, i) not in todo:
                    continue
                with art.publish_step(self.folder(arrangement, s, i, "ckpt"), self.cfg,
                                      keys[(s, i)], name) as tmp:
                    jobs.save_member(tmp, results[j], tok, src, cell=(s, i), init_ckpt=inits[j],
                                     members=members)
        _drop(snap)
        self._done(name, t, {**t.record(), "members": len(members)})
        return t.wall_s

    def evaluate(self, arrangement: str, seed: int, interface: str):
        ckpt, _ = self.finetune(arrangement, seed, interface)
        progress_ckpt = self.progress_model()
        folder = self.folder(arrangement, seed, interface, "eval")
        key = self.key("eval", arrangement=arrangement, seed=seed, interface=interface)
        name = f"{arrangement}/{seed}/{interface}/eval"
        members = groups.eval_group(self.cfg, arrangement, seed, interface)
        if len(members) > 1:
            self._evaluate_group(arrangement, members, progress_ckpt)
            share = self._eval_shares.pop((arrangement, seed, interface), None)
            if share is not None:  # published by its group in this process
                return folder, share

        def build(tmp):
            if len(members) > 1:  # _evaluate_group published every member or raised
                raise RuntimeError(f"{folder} missing after its group's evaluation")
            return jobs.run_eval(self._sources(), ckpt, progress_ckpt, tmp, interface=interface,
                                 arrangement=arrangement, seed=seed, key_hash=art.hash_key(key),
                                 log=self.log, devices=self.opts.devices, video=self.opts.video)

        folder, sec = self._step(name, folder, key, build)
        if sec is None:  # reused: add the videos asked for now
            self._videos(ckpt, progress_ckpt, folder, interface)
        return folder, sec

    def _videos(self, ckpt, progress_ckpt, eval_dir, interface, inputs=None) -> None:
        if self.opts.video != "none":
            jobs.write_videos(self._sources(), ckpt, progress_ckpt, eval_dir, interface,
                              mode=self.opts.video, log=self.log, devices=self.opts.devices,
                              inputs=inputs)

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
        name = groups.group_name(arrangement, members, "eval")
        self.log(f"[{name}] evaluating {len(members)} checkpoints as one program")
        with Timer() as t:
            records, eval_s = jobs.eval_many(self._sources(), ckpts, progress_ckpt, members,
                                             arrangement, log=self.log, devices=self.opts.devices)
            for j, (s, i) in enumerate(members):
                if (s, i) not in todo:
                    continue
                with art.publish_step(self.folder(arrangement, s, i, "eval"), self.cfg,
                                      keys[(s, i)], name) as tmp:
                    jobs.write_eval(self.cfg, records[j], ckpts[j], progress_ckpt, tmp,
                                    interface=i, arrangement=arrangement, seed=s, eval_s=eval_s,
                                    key_hash=art.hash_key(keys[(s, i)]), group=members,
                                    group_records=records)
        self._done(name, t, {**t.record(), **jobs.eval_summary(self.cfg, records, eval_s),
                             "members": len(members)})
        for j, (s, i) in enumerate(members):  # videos stay per cell (their own pass)
            if (s, i) in todo:
                self._videos(ckpts[j], progress_ckpt, self.folder(arrangement, s, i, "eval"), i)
        # Each published cell reports its share of the group's wall (progress lines, ETA).
        shares = {(arrangement, *m): t.wall_s / len(todo) for m in todo}
        self._eval_shares.update(shares)
        return shares

    # ------------------------------------------------------------------ arrangements

    def run_arrangement(self, arrangement: str) -> Path:
        cells = groups.cells(self.cfg, arrangement)
        per_cell = 1 if self.opts.only else 2
        prog = Progress(arrangement, total=len(cells) * per_cell, stream=self.stream)
        prog.line(f"{len(cells)} (seed, interface) cells, preset {self.cfg.name}, out {self.out}")
        # Shared prerequisites first, so the ETA counts only per-cell work. The source check
        # is an evaluation (the progress model drives its pointer), so it comes with them.
        if self.opts.only != "eval":
            self.demos()
            self.pretrain()
        if self.opts.only != "train":
            self.progress_model()
            if self.cfg.rollout.source_check_episodes > 0:
                self.source_quality()
        for seed, interface in cells:
            label = config_mod.INTERFACE_LABELS[interface]
            if self.opts.only != "eval":
                _, sec = self.finetune(arrangement, seed, interface)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: checkpoint "
                          f"{'reused' if sec is None else 'trained in ' + fmt_seconds(sec)}")
            if self.opts.only != "train":
                folder, sec = self.evaluate(arrangement, seed, interface)
                k, n = _success_counts(folder)
                prog.add_success(label, k, n)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: {k}/{n} successes "
                          f"({'reused' if sec is None else 'evaluated in ' + fmt_seconds(sec)})")
        out_dir = art.arrangement_folder(self.out, arrangement, art.eval_horizon(self.cfg))
        if self.opts.only != "train" and self.opts.report:
            csv_path = self.assemble(arrangement)
            report_mod.build(out_dir)
            self.log(f"[{arrangement}] wrote {csv_path} and {out_dir / 'table.md'}")
        return out_dir

    def assemble(self, arrangement: str) -> Path:
        """OUT/<arrangement>/episodes.csv (`jobs.assemble`) from the cells of this run's
        pointer, then those of the other pointer source where they are complete for the same
        config otherwise (the report puts learned beside oracle)."""
        cells = groups.cells(self.cfg, arrangement)
        others = [self.sibling(dataclasses.replace(self.cfg, rollout=dataclasses.replace(
            self.cfg.rollout, pointer=p))) for p in config_mod.POINTERS
            if p != self.cfg.rollout.pointer]
        todo = [(self, s, i) for s, i in cells]
        for other in others:
            todo += [(other, s, i) for s, i in cells if other._eval_complete(arrangement, s, i)]
        for r, seed, interface in todo:
            if not r._eval_complete(arrangement, seed, interface):
                raise ConfigError(f"cannot assemble {arrangement}: "
                                  f"{r.folder(arrangement, seed, interface, 'eval')} is incomplete")
        dest = art.arrangement_folder(self.out, arrangement, art.eval_horizon(self.cfg))
        return jobs.assemble(dest / "episodes.csv",
                             [(r.folder(arrangement, s, i, "eval"), s) for r, s, i in todo],
                             self.cfg, self._sources(), arrangement=arrangement)

    def _eval_complete(self, arrangement: str, seed: int, interface: str) -> bool:
        return art.check_complete(self.folder(arrangement, seed, interface, "eval"),
                                  self.key("eval", arrangement=arrangement, seed=seed,
                                           interface=interface), force=False)

    # ------------------------------------------------------------------ the demos as a dataset

    def import_demos(self, dataset: Path) -> Path:
        """`demos --from-lerobot DIR`: OUT/demos from a LeRobot dataset (`jobs.import_demos`)."""
        folder = self.folder("demos")
        jobs.import_demos(dataset, self.out, folder, self.cfg, self.key("demos"),
                          force=self.opts.force, log=self.log)
        return folder

    def export_demos(self, fmt: str, dest: Path | None = None, pix_fmt: str = "yuv444p") -> Path:
        """`export`: OUT/demos (complete) as a LeRobot dataset (default OUT/export/<format>)."""
        dest = Path(dest) if dest else self.out / "export" / fmt
        jobs.export_demos(self.folder("demos"), dest, fmt, out=self.out,
                          k_max=self.cfg.data.k_max, pix_fmt=pix_fmt, log=self.log)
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
        ckpt = Path(ckpt)
        bundle = checkpoint.load_pretrained(ckpt)
        interface = interface or bundle.interface.name
        if interface is None:
            raise ConfigError(f"--ckpt {ckpt} is a {bundle.phase or 'progress'} model without a "
                              "policy interface; name one with --interface")
        cfg = jobs.eval_config(self.cfg, bundle, log=self.log)
        progress, pointer = jobs.choose_progress(
            self.cfg, bundle, progress_ckpt, pointer, own=self.folder("progress"),
            own_hash=art.hash_key(self.key("progress")), log=self.log)
        cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, pointer=pointer))
        er = self.sibling(cfg)  # the evaluation's own config
        if dest is None:  # OUT/eval, eval-oracle, eval-720, eval-oracle-720
            dest = art.step_dir(self.out, "eval" + art.eval_suffix(pointer, art.eval_horizon(cfg)),
                                interface)
        dest = Path(dest)
        key = jobs.standalone.step_key(cfg, ckpt, progress, annotations=self._annotation_hash(),
                                       arrangement=arrangement, interface=interface)
        seed = int((bundle.meta.get("extra") or {}).get("seed", -1))
        src = er._sources()
        inputs = jobs.standalone_inputs(src, bundle, progress)
        progress_path = progress.path if progress else None

        def build(tmp):
            key_hash = (art.hash_key(er.key("eval", arrangement=arrangement, seed=seed,
                                            interface=interface))
                        if arrangement in ARRANGEMENTS else None)
            return jobs.run_eval(src, ckpt, progress_path, tmp, interface=interface,
                                 arrangement=arrangement, seed=seed, key_hash=key_hash,
                                 log=er.log, devices=self.opts.devices, video=self.opts.video,
                                 inputs=inputs)

        folder, sec = er._step(f"eval/{interface}", dest, key, build)
        if sec is None:
            er._videos(ckpt, progress_path, folder, interface, inputs=inputs)
        k, n = _success_counts(folder)
        self.log(f"[eval] {interface} ({pointer} pointer): {k}/{n} successes -> "
                 f"{folder / 'episodes.csv'}")
        return folder


def _drop(snapshot) -> None:
    """Remove a finished step's training snapshot (and a group's live train log)."""
    Path(snapshot.path).unlink(missing_ok=True)
    Path(snapshot.path + ".train_log.jsonl").unlink(missing_ok=True)


def _success_counts(eval_dir: Path) -> tuple[int, int]:
    """(successes, episodes) of an eval folder, from the summary.json written beside its CSV
    from the same records (`jobs.write_eval`)."""
    summary = json.loads((Path(eval_dir) / "summary.json").read_text())
    return int(summary["successes"]), int(summary["episodes"])
