"""The study's arrangements as resumable steps over cached artifacts.

`Runner(cfg, opts).run_arrangement(name)` makes, where missing: the demos, the pretraining
corpus and the source checkpoint, the shared progress model, the source check (step 0 of the
direct fine-tune with every interface, whose pointer the progress model drives), then for
every cell (seed, interface) of the arrangement (`experiment.arrangements`: where each
fine-tune starts, its step budget, its interfaces) a checkpoint and its evaluation, and last
`OUT/<arrangement>/episodes.csv` with its report. `train.group_size` /
`train.eval_group_size` cap the vmapped groups (`groups.split_group`). Each (seed, interface)
evaluation writes its own CSV; the arrangement's is assembled from them in a fixed order
(seeds in config order, interfaces in the study's order), so a run killed at any point and
started again ends with the same file as an uninterrupted run.

Every step is made the same way, `Runner.make(step, cell)`, from its record
(`experiment.steps`: folder, key, inputs, group, job): reused when its folder is complete for
its key; else its inputs are made, its job fills a temp folder per missing member of its
group (one program; one cell is the group of one) and each is published whole with its
`config.json` and a `DONE.json` marker (experiment.artifacts), so a killed step is simply
redone. The runner only schedules: which step runs, in which order, the reuse of finished
artifacts, snapshots, progress lines and timings; the work itself is `experiment.jobs`.
"""

from __future__ import annotations

import contextlib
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
from stagejax.experiment import groups, jobs, steps
from stagejax.experiment.progress import Progress, Timer
from stagejax.experiment.steps import At, Standalone
from stagejax.model import checkpoint
from stagejax.model.train import Snapshot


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
        self._shares: dict = {}  # (step, cell) -> seconds: members published by their group
        self._made: set = set()  # (step, cell) of the keyless steps made by this process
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

    def sources(self) -> jobs.Sources:
        """What every job reads of the run: its config, demos, annotation and cache."""
        return jobs.Sources(self.cfg, self.folder("demos"), self.opts.annotations, self.cache)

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

    def _reuse(self, name: str, folder: Path) -> None:
        if folder not in self._reported:  # say it once per process, not per use
            self._reported.add(folder)
            self.log(f"[{name}] reusing {folder}")

    # ------------------------------------------------------------------ keys and folders

    def facts(self) -> steps.Facts:
        """What this run folder adds to the keys (`steps.Facts`): the imported demos' source
        (their DONE marker's; read each time, since an import may replace the demos while
        this Runner lives) and the user's annotation file's hash (read once)."""
        if self.opts.annotations is not None and self._annotations_hash is None:
            self._annotations_hash = art.hash_key(
                {"bytes": Path(self.opts.annotations).read_bytes().hex()})
        source = (art.read_marker(steps.folder(self.out, self.cfg, "demos")) or {}).get("source")
        return steps.Facts(source, self._annotations_hash)

    def key(self, step: str, cell: tuple = ()) -> dict:
        """The cache key of a step's artifact (`steps.key`) for this config and run folder."""
        return steps.key(self.cfg, step, cell, self.facts())

    def folder(self, step: str, cell: tuple = ()) -> Path:
        return steps.folder(self.out, self.cfg, step, cell)

    def complete(self, step: str, cell: tuple = ()) -> bool:
        return art.check_complete(self.folder(step, cell), self.key(step, cell), force=False)

    # ------------------------------------------------------------------ making a step

    def make(self, name: str, cell: tuple = (), **options):
        """The artifact of step `name` at `cell`, reused or made (module doc); `options` go to
        its job (the demos' `tasks`, a standalone evaluation's `inputs`). Returns (folder,
        seconds: its share of its group's wall time, or None when reused)."""
        step = steps.get(name)
        folder = self.folder(name, cell)
        if step.spec is None:  # no key: made once a process, whenever asked for
            if (name, cell) not in self._made:
                inputs = self._inputs(step, cell)
                step.job(self, steps.Call([cell], [inputs], {cell: folder}, {}, options=options))
                self._made.add((name, cell))
            return folder, None
        share = self._shares.pop((name, cell), None)
        if share is not None:  # published by its group in this process
            return folder, share
        key = self.key(name, cell)
        if step.only_eval is not None and self.opts.only == "eval":
            if not art.check_complete(folder, key, force=False):
                raise ConfigError(step.only_eval(cell, folder))
            return folder, None
        art.clean_stale_temps(folder.parent)
        if art.check_complete(folder, key, force=self.opts.force):
            self._reuse(step.name_of([cell]), folder)
            if step.after is not None:
                step.after(self, cell, folder, options)
            return folder, None
        members = step.group(self.cfg, cell)
        if cell not in members:  # a cell outside the selection (a continuation's source)
            members = [cell]
        keys = {m: key if m == cell else self.key(name, m) for m in members}
        # Every member runs, even those already complete, so a cell's artifact never depends
        # on which cells happened to be missing.
        todo = [m for m in members if m == cell or not art.check_complete(
            self.folder(name, m), keys[m], force=self.opts.force)]
        for m in todo:  # temp folders of killed runs
            art.clean_stale_temps(self.folder(name, m).parent)
        inputs = [self._inputs(step, m) for m in members]
        label = step.name_of(members)
        many = f" {len(members)} members as one program" if len(members) > 1 else ""
        self.log(f"[{label}] building{many or ' ' + str(folder)}")
        snapshot = self._snapshot(step, members, keys) if step.trains else None
        with Timer() as t:
            info = self._build(step, members, todo, keys, inputs, label, snapshot, options)
        if snapshot is not None:
            _drop(snapshot)
        if info is steps.PARTIAL:
            return folder, None
        self._record_timing(label, {**t.record(), **(info if isinstance(info, dict) else {}),
                                    **({"members": len(members)} if many else {})})
        self.log(f"[{label}] done in {fmt_seconds(t.wall_s)} (compile {fmt_seconds(t.compile_s)})")
        if step.after is not None:
            for m in todo:
                step.after(self, m, self.folder(name, m), options)
        # each published member reports its share of the group's wall (progress lines, ETA)
        share = t.wall_s / len(todo)
        self._shares.update({(name, m): share for m in todo if m != cell})
        return folder, share

    def _inputs(self, step, cell) -> dict:
        """A member's input folders, each input step made first."""
        return {n: self.make(ref.step, ref.cell)[0]
                for n, ref in step.inputs(self.cfg, cell).items() if isinstance(ref, steps.Ref)}

    def _snapshot(self, step, members, keys):
        """Where a training step keeps its state while it runs (`model.train.Snapshot`), so
        that a killed run resumes mid-way; tagged with the artifact's hash (a group's: its
        members' keys)."""
        if len(members) == 1:
            folder, tag = self.folder(step.name, members[0]), art.hash_key(keys[members[0]])
        else:
            group_key = {"members": [keys[m] for m in members]}
            tag = art.hash_key(group_key)
            folder = step.group_dir(self.out, members[0]) / f"group-{tag}"
        return Snapshot(str(folder.parent / f".{folder.name}.snapshot"), tag)

    def _build(self, step, members, todo, keys, inputs, label, snapshot, options):
        """The job's run: into each missing member's temp folder, published whole (nothing
        if the job raises), or, for an `in_place` step, into its folder itself."""
        def call(dest):
            logs = None
            if snapshot is not None:  # a lone member's live log goes into its folder
                logs = jobs.train_logs(snapshot, dest[members[0]] if len(members) == 1 else None,
                                       out=self.out, tensorboard=self.opts.tensorboard)
            return steps.Call(members, inputs, dest, {m: art.hash_key(keys[m]) for m in todo},
                              snapshot, logs, options)

        if step.in_place:
            (cell,) = members
            folder = self.folder(step.name, cell)
            if self.opts.force and art.read_marker(folder) is not None:
                shutil.rmtree(folder)  # made by another config: start it over
            folder.mkdir(parents=True, exist_ok=True)
            # The job resumes from the files it finds: drop those damaged since publication
            # so that they are made again, not reused.
            for path, _ in art.damaged_files(folder):
                path.unlink(missing_ok=True)
            (folder / art.DONE).unlink(missing_ok=True)
            info = step.job(self, call({cell: folder}))
            if info is not steps.PARTIAL:
                art.finish_step(folder, self.cfg, keys[cell], label)
            return info
        with contextlib.ExitStack() as stack:
            dest = {m: stack.enter_context(art.publish_step(
                self.folder(step.name, m), self.cfg, keys[m], label)) for m in todo}
            return step.job(self, call(dest))

    def videos(self, ckpt, progress_ckpt, eval_dir, interface, inputs=None) -> None:
        """An eval folder's videos, as `--video` asks (`jobs.write_videos`)."""
        if self.opts.video != "none":
            jobs.write_videos(self.sources(), ckpt, progress_ckpt, eval_dir, interface,
                              mode=self.opts.video, log=self.log, devices=self.opts.devices,
                              inputs=inputs)

    # ------------------------------------------------------------------ arrangements

    def run_arrangement(self, arrangement: str) -> Path:
        cells = groups.cells(self.cfg, arrangement)
        per_cell = 1 if self.opts.only else 2
        prog = Progress(arrangement, total=len(cells) * per_cell, stream=self.stream)
        prog.line(f"{len(cells)} (seed, interface) cells, preset {self.cfg.name}, out {self.out}")
        # Shared prerequisites first, so the ETA counts only per-cell work. The source check
        # is an evaluation (the progress model drives its pointer), so it comes with them.
        if self.opts.only != "eval":
            self.make("demos")
            self.make("pretrain")
        if self.opts.only != "train":
            self.make("progress")
            if self.cfg.rollout.source_check_episodes > 0:
                self.make("source_quality")
        for seed, interface in cells:
            label, cell = config_mod.INTERFACE_LABELS[interface], At(arrangement, seed, interface)
            if self.opts.only != "eval":
                _, sec = self.make("finetune", cell)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: checkpoint "
                          f"{'reused' if sec is None else 'trained in ' + fmt_seconds(sec)}")
            if self.opts.only != "train":
                folder, sec = self.make("eval", cell)
                k, n = _success_counts(folder)
                prog.add_success(label, k, n)
                prog.finish_unit(sec)
                prog.line(f"seed {seed} {label}: {k}/{n} successes "
                          f"({'reused' if sec is None else 'evaluated in ' + fmt_seconds(sec)})")
        if self.opts.only != "train" and self.opts.report:
            self.make("assemble", (arrangement,))
        return art.arrangement_folder(self.out, arrangement, art.eval_horizon(self.cfg))

    # ------------------------------------------------------------------ the demos as a dataset

    def import_demos(self, dataset: Path) -> Path:
        """`demos --from-lerobot DIR`: OUT/demos from a LeRobot dataset (`jobs.import_demos`)."""
        jobs.import_demos(self.sources(), dataset, self.key("demos"), out=self.out,
                          downstream=steps.downstream_of_demos(), force=self.opts.force,
                          log=self.log)
        return self.folder("demos")

    def export_demos(self, fmt: str, dest: Path | None = None, pix_fmt: str = "yuv444p") -> Path:
        """`export`: OUT/demos (complete) as a LeRobot dataset (default OUT/export/<format>)."""
        dest = Path(dest) if dest else self.out / "export" / fmt
        jobs.export_demos(self.sources(), dest, fmt, out=self.out, pix_fmt=pix_fmt, log=self.log)
        return dest

    # ------------------------------------------------------------------ one checkpoint

    def eval_checkpoint(self, ckpt: Path, interface: str | None = None, dest: Path | None = None,
                        arrangement: str = "eval", progress_ckpt: Path | None = None,
                        pointer: str | None = None) -> Path:
        """Evaluate one checkpoint folder from its files alone (`checkpoint.load_pretrained`):
        its weights, model, camera and data settings, prompts, tokenizer and norm stats, with
        this config's sim and rollout settings (tasks, episodes, seeds, lanes); the step
        `checkpoint_eval` (`experiment.steps`).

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
        src = self.sources()
        cfg = jobs.eval_config(src, bundle, log=self.log)
        progress, pointer = jobs.choose_progress(
            src, bundle, progress_ckpt, pointer, own=self.folder("progress"),
            own_hash=art.hash_key(self.key("progress")), log=self.log)
        cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, pointer=pointer))
        er = self.sibling(cfg)  # the evaluation's own config
        if dest is None:  # OUT/eval, eval-oracle, eval-720, eval-oracle-720
            dest = art.step_dir(self.out, "eval" + art.eval_suffix(pointer, art.eval_horizon(cfg)),
                                interface)
        seed = int((bundle.meta.get("extra") or {}).get("seed", -1))
        cell = Standalone(ckpt, progress.path if progress else None, arrangement, interface,
                          seed, Path(dest))
        inputs = jobs.standalone_inputs(er.sources(), bundle, progress)
        folder, _ = er.make("checkpoint_eval", cell, inputs=inputs)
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
