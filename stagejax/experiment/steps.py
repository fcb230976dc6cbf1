"""The study's pipeline steps, one record each, like the arrangements
(`experiment.arrangements`); the runner, the cache keys and the folders derive from them.

A step (`Step`) is: its folder (`folder(out, cfg, cell)`), what its cache key depends on (`spec`:
the config fields, `select`ed; `inputs`: named key inputs, each another step's artifact
(`Ref`: its key's hash, and that step is made first, its folder handed to the job) or a value
of the run (a function of its `Facts`: an imported demos' source, a user's annotation file;
None leaves it out); `extra`: the cell, the format version, a group's members), the cells
made with it by one program (`group`) and its job (`job(run, Call)`: fills the folders it is
given; the runner publishes them). A cell names one artifact of a step: () for the shared
steps, `At(arrangement, seed, interface)` for a fine-tune or its evaluation, (arrangement,)
for an assembly, `Standalone` for a checkpoint evaluated on its own, (seed, bundle) for a
unit's bundle. The key of (step, cell) is `key(cfg, step, cell, facts)`:

    {"config": select(cfg, spec), "upstream": {input: hash or value}, "extra": extra}

(`artifacts.artifact_key`; the same bytes as the code before these records made, pinned by
tests/test_step_keys.py, so a rerun reuses folders made by older code). A step without a
spec has no key and is made whenever it is asked for (an assembly, a unit's bundle).

Adding a step is one `register(Step(...))` below; a new kind of key input is one more entry
in its record's `inputs` (a `Ref`, or a function of the run's `Facts`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

from stagejax import config as config_mod
from stagejax._host import provenance
from stagejax._registry import Registry
from stagejax.config import StudyConfig, to_dict
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import groups, jobs, source_quality, units
from stagejax.experiment import report as report_mod
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.model import checkpoint


class At(NamedTuple):
    """An arrangement cell: the artifact of a fine-tune or of its evaluation."""

    arrangement: str
    seed: int
    interface: str


class Standalone(NamedTuple):
    """A checkpoint folder evaluated on its own (`eval --ckpt`): the checkpoint, the progress
    model's folder (None: the oracle pointer), the CSV's arrangement, interface and seed, and
    the eval folder."""

    ckpt: Path
    progress: Path | None
    arrangement: str
    interface: str
    seed: int
    dest: Path


class Ref(NamedTuple):
    """A key input that is another step's artifact (`step` at `cell`)."""

    step: str
    cell: tuple = ()


class Facts(NamedTuple):
    """What a run folder adds to the keys beside the config: the fingerprint of a dataset the
    demos were imported from (their DONE marker's `source`) and the hash of a user's
    annotation file (`--annotations FILE`)."""

    demos_source: str | None = None
    annotations: str | None = None


class Call(NamedTuple):
    """What a job is given: the cells made by its one program (`members`; one: the group of
    one), each member's input folders (`inputs[j]`: input name -> folder), the folders to fill
    (`dest`: cell -> folder, the members missing now), their keys' hashes (`keys`), a training
    step's `snapshot` and live `logs` (`jobs.train_logs`), and the caller's `options`."""

    members: list
    inputs: list
    dest: dict
    keys: dict
    snapshot: Any = None
    logs: dict | None = None
    options: dict | None = None


PARTIAL = object()  # a job's answer: this piece is done, the artifact is not complete


def _none(cfg, cell):
    return {}


def _alone(cfg, cell):
    return [cell]


@dataclasses.dataclass(frozen=True)
class Step:
    name: str
    folder: Callable[[Path, StudyConfig, tuple], Path]
    job: Callable[[Any, Call], dict | None]  # (the Runner, Call) -> timing figures
    spec: Callable[[tuple], Mapping] | None = None  # None: no key, made whenever asked for
    inputs: Callable[[StudyConfig, tuple], Mapping] = _none  # name -> Ref | f(Facts)
    extra: Callable[[StudyConfig, tuple], Mapping] = _none
    group: Callable[[StudyConfig, tuple], list] = _alone  # cells made by one program
    label: Callable[[list], str] | None = None  # logs, timings, markers; default the name
    in_place: bool = False  # fills its folder itself, resuming from what it finds (demos)
    trains: bool = False  # keeps a snapshot while it runs (resumable mid-way)
    group_dir: Callable[[Path, tuple], Path] | None = None  # a group's snapshot goes here
    after: Callable | None = None  # (run, cell, folder, options) after a cell is made/reused
    only_eval: Callable[[tuple, Path], str] | None = None  # --only eval: the missing error

    def name_of(self, members: list) -> str:
        return self.label(members) if self.label else self.name


_REGISTRY: Registry[Step] = Registry("step")
STEPS = _REGISTRY.mapping  # live read-only {name: record}, in order
_RECORDS = _REGISTRY._records  # (tests swap a record's job for the block: tests/step_fakes.py)
register = _REGISTRY.register  # add a step at the end of the order
unregister = _REGISTRY.unregister
get = _REGISTRY.get


def key(cfg: StudyConfig, name: str, cell: tuple = (), facts: Facts = Facts()) -> dict:
    """The cache key of `name`'s artifact at `cell` (module doc)."""
    step = get(name)
    if step.spec is None:
        raise ConfigError(f"step {name!r} has no cache key (it is made whenever asked for)")
    up = {}
    for input_name, source in step.inputs(cfg, cell).items():
        value = (art.hash_key(key(cfg, source.step, source.cell, facts))
                 if isinstance(source, Ref) else source(facts))
        if value is not None:
            up[input_name] = value
    return art.artifact_key(cfg, step.spec(cell), up, **step.extra(cfg, cell))


def folder(out, cfg: StudyConfig, name: str, cell: tuple = ()) -> Path:
    return get(name).folder(Path(out), cfg, cell)


def downstream_of_demos() -> tuple[str, ...]:
    """OUT's folders made from the demos: an import into an OUT holding any of them would
    leave checkpoints and evaluations of other demos under the same cache keys."""
    return ("pretrain", "progress", *ARRANGEMENTS, "eval")


# ---------------------------------------------------------------------------------------
# what the keys read

def _eval_rollout(*leave_out):
    return [f.name for f in dataclasses.fields(config_mod.RolloutConfig)
            if f.name not in ("n_envs", "eval_group", *leave_out)]


def _demos_source(facts: Facts):
    # demos imported from a dataset (demos --from-lerobot), not generated
    return art.hash_key({"source": facts.demos_source}) if facts.demos_source else None


def _annotations(facts: Facts):
    return facts.annotations


# what every step trained or evaluated on the demos reads of them: the demos, their source,
# a user's annotation file, and the source checkpoint
_ON_DEMOS = {"demos": Ref("demos"), "demos_source": _demos_source,
             "annotations": _annotations, "pretrain": Ref("pretrain")}


def _fmt(name):
    # the code's version of an artifact, so a folder made by older code is rebuilt, not reused
    return lambda cfg, cell: {"format": art.formats()[name]}


def _group_extra(members) -> dict:
    # a vmapped program: its members are part of what made it (float rounding)
    return {"group": [list(m) for m in members]} if len(members) > 1 else {}


def _cells(members) -> list:
    return [(m.seed, m.interface) for m in members]


def _cell_label(what):
    def label(members):
        a, s, i = members[0]
        if len(members) == 1:
            return f"{a}/{s}/{i}/{what}"
        return groups.group_name(a, _cells(members), what)
    return label


def _step_dir(*parts):
    return lambda out, cfg, cell: art.step_dir(out, *parts)


def _train_logs(call: Call) -> dict:
    return call.logs or {}


# ---------------------------------------------------------------------------------------
# the jobs, as the records call them

def _scenes(run, call):
    jobs.write_scenes(run.sources(), call.dest[()])


def _demos(run, call):
    missing = jobs.make_demos(run.sources(), call.dest[()],
                              tasks=(call.options or {}).get("tasks"), log=run.log)
    return PARTIAL if missing else None


def _corpus(run, call):
    return jobs.make_corpus(run.sources(), call.dest[()], log=run.log)


def _pretrain(run, call):
    return jobs.train_pretrain(run.sources(), call.inputs[0]["corpus"], call.dest[()],
                               snapshot=call.snapshot, logs=_train_logs(call), log=run.log)


def _progress(run, call):
    return jobs.train_progress(run.sources(), call.inputs[0]["pretrain"], call.dest[()],
                               snapshot=call.snapshot, logs=_train_logs(call))


def _source_check(run, call):
    (inputs,) = call.inputs
    return jobs.check_source(run.sources(), inputs["pretrain"], inputs["progress"],
                             call.dest[()], log=run.log, devices=run.opts.devices)


def _finetune(run, call):
    """The members trained as one program (`jobs.finetune`), each missing one saved."""
    src, members = run.sources(), call.members
    arrangement = members[0].arrangement
    recipe = src.cfg.train.recipe("finetune", steps=ARRANGEMENTS[arrangement].steps(src.cfg.train))
    # where each fine-tune starts: another arrangement's cell, else the source checkpoint
    inits = [inputs.get("source", inputs["pretrain"]) for inputs in call.inputs]
    cells = _cells(members)
    results, tok = jobs.finetune(src, inits, recipe, cells, name=jobs.cells_name(cells),
                                 devices=run.opts.devices, snapshot=call.snapshot,
                                 logs=_train_logs(call))
    info = {}
    for j, m in enumerate(members):
        if m in call.dest:
            info = jobs.save_cell(src, call.dest[m], results[j], tok, cell=cells[j],
                                  init_ckpt=inits[j], members=cells)
    return info


def _evaluate(run, call):
    """The members' checkpoints evaluated as one program, each missing eval folder written."""
    src, members = run.sources(), call.members
    ckpts = [inputs["ckpt"] for inputs in call.inputs]
    progress = call.inputs[0]["progress"]
    a, s, i = members[0]
    label = f"{a} {s} {i}" if len(members) == 1 else f"{a} x{len(members)}"
    records, eval_s = jobs.run_eval(src, jobs.cell_inputs(src, ckpts, progress),
                                    [m.interface for m in members], label=label, log=run.log,
                                    devices=run.opts.devices)
    several = len(members) > 1  # then the summaries' rates are the group program's
    for j, m in enumerate(members):
        if m in call.dest:
            jobs.write_eval(src, records[j], ckpts[j], progress, call.dest[m],
                            interface=m.interface, arrangement=m.arrangement, seed=m.seed,
                            eval_s=eval_s, key_hash=call.keys[m],
                            group=_cells(members) if several else None,
                            group_records=records if several else None)
    return jobs.eval_summary(src, records, eval_s)


def _eval_videos(run, cell, folder, options):
    run.videos(run.folder("finetune", cell), run.folder("progress"), folder, cell.interface)


def _checkpoint_eval(run, call):
    (cell,) = call.members
    src = run.sources()
    records, eval_s = jobs.run_eval(src, call.options["inputs"], [cell.interface],
                                    label=f"{cell.arrangement} {cell.seed} {cell.interface}",
                                    log=run.log, devices=run.opts.devices)
    # inside an arrangement, provenance.json names the cell's own eval key
    key_hash = (art.hash_key(run.key("eval", At(cell.arrangement, cell.seed, cell.interface)))
                if cell.arrangement in ARRANGEMENTS else None)
    return jobs.write_eval(src, records[0], cell.ckpt, cell.progress, call.dest[cell],
                           interface=cell.interface, arrangement=cell.arrangement,
                           seed=cell.seed, eval_s=eval_s, key_hash=key_hash)


def _checkpoint_videos(run, cell, folder, options):
    run.videos(cell.ckpt, cell.progress, folder, cell.interface, inputs=options["inputs"])


def _assemble(run, call):
    """OUT/<arrangement>/episodes.csv from the cells of this run's pointer, then those of the
    other pointer where they are complete for the same config otherwise (the report puts
    learned beside oracle), and its report; eval folders are read, never made."""
    ((arrangement,),) = call.members
    cells = groups.cells(run.cfg, arrangement)
    others = [run.sibling(dataclasses.replace(run.cfg, rollout=dataclasses.replace(
        run.cfg.rollout, pointer=p))) for p in config_mod.POINTERS
        if p != run.cfg.rollout.pointer]
    todo = [(run, At(arrangement, s, i)) for s, i in cells]
    for other in others:
        todo += [(other, At(arrangement, s, i)) for s, i in cells
                 if other.complete("eval", At(arrangement, s, i))]
    for r, cell in todo:
        if not r.complete("eval", cell):
            raise ConfigError(f"cannot assemble {arrangement}: {r.folder('eval', cell)} is "
                              "incomplete")
    dest = call.dest[(arrangement,)]
    csv_path = jobs.assemble(run.sources(), dest / "episodes.csv",
                             [(r.folder("eval", c), c.seed) for r, c in todo],
                             arrangement=arrangement)
    report_mod.build(dest)
    run.log(f"[{arrangement}] wrote {csv_path} and {dest / 'table.md'}")


def _unit(run, call):
    """A unit's bundle (`units.pack`) from its finished run folder; options: `study_seeds`,
    `built`, `started` (the command's perf_counter start), `log_path`, `shared_from`."""
    (cell,) = call.members
    o, config = call.options or {}, to_dict(run.cfg)
    units.pack(run.out, cell[0], call.dest[cell], config=config,
               study_seeds=o["study_seeds"],
               provenance=provenance(units.unit_config_hash(config)), built=o.get("built"),
               wall_s=time.perf_counter() - o["started"], log_path=o.get("log_path"),
               shared_from=o.get("shared_from"))


# ---------------------------------------------------------------------------------------
# the records, in the order a run makes them

# the shared steps' config fields; anything not listed (rollout.n_envs, the seed list, ...)
# may change without invalidating the cache, so results must not depend on it; a training
# step's recipe record enters whole (`artifacts.select`'s "recipe")
register(Step("scenes", _step_dir("scenes"), _scenes,
              spec=lambda cell: {"sim": None, "camera": None}))
register(Step("demos", _step_dir("demos"), _demos, in_place=True, extra=_fmt("demos"),
              spec=lambda cell: {"sim": None, "camera": None, "data": None}))
register(Step("corpus", _step_dir("pretrain", "corpus"), _corpus, extra=_fmt("corpus"),
              spec=lambda cell: {"sim": None, "camera": None, "data": None}))
register(Step("pretrain", _step_dir("pretrain", "ckpt"), _pretrain, trains=True,
              spec=lambda cell: {"model": None, "recipe": "pretrain",
                                 "train": ["log_every", "pretrain_seed"]},
              inputs=lambda cfg, cell: {"corpus": Ref("corpus")}, extra=_fmt("checkpoint")))
register(Step("progress", _step_dir("progress", "ckpt"), _progress, trains=True,
              spec=lambda cell: {"model": None, "recipe": "progress",
                                 "train": ["log_every", "progress_seed"]},
              inputs=lambda cfg, cell: _ON_DEMOS, extra=_fmt("checkpoint")))
# The source check: the cells' evaluation settings at the check's own episodes, always the
# learned pointer (source_quality.check_config); what it reads: the source, the demos' norm
# stats and prompts, the progress model that drives the pointer; its programs enter as a
# group's members do (float rounding differs with the vmapped width).
register(Step(
    "source_quality",
    lambda out, cfg, cell: art.step_dir(out, "pretrain", "quality" + (
        f"-{art.eval_horizon(cfg)}" if art.eval_horizon(cfg) else "")),
    _source_check, label=lambda members: "source check",
    spec=lambda cell: {"sim": None, "camera": None, "model": None, "interfaces": None,
                       "rollout": _eval_rollout("pointer", "episodes_per_task")},
    inputs=lambda cfg, cell: {**_ON_DEMOS, "progress": Ref("progress")},
    extra=lambda cfg, cell: {"format": art.formats()["source_quality"], **(
        {"programs": [list(m) for m in source_quality.check_programs(cfg)]}
        if any(len(m) > 1 for m in source_quality.check_programs(cfg)) else {})}))


def _finetune_inputs(cfg, cell: At) -> dict:
    init = ARRANGEMENTS[cell.arrangement].init  # another arrangement's cell of the seed
    return {**_ON_DEMOS, **({"source": Ref("finetune", At(init[0], cell.seed, init[1]))}
                            if init is not None else {})}


# An arrangement's fine-tune: the model, the fine-tune recipe and its record's budget fields
# (`arrangements.Arrangement.budget`).
register(Step(
    "finetune", lambda out, cfg, c: art.step_dir(out, c.arrangement, c.seed, c.interface, "ckpt"),
    _finetune, trains=True, label=_cell_label("train"),
    spec=lambda cell: {"model": None, "recipe": "finetune",
                       "train": ["log_every", *ARRANGEMENTS[cell.arrangement].budget]},
    inputs=_finetune_inputs,
    extra=lambda cfg, c: {"seed": c.seed, "interface": c.interface,
                          "format": art.formats()["checkpoint"],
                          **_group_extra(groups.train_group(cfg, *c))},
    group=lambda cfg, c: [At(c.arrangement, s, i) for s, i in groups.train_group(cfg, *c)],
    group_dir=lambda out, c: art.step_dir(out, c.arrangement),
    only_eval=lambda c, folder: (
        f"--only eval: checkpoint {folder} is missing or incomplete; run `{c.arrangement} "
        f"--seeds {c.seed}, --interfaces {c.interface} --only train` first")))
# A cell's evaluation (eval_group enters as the group's members, as train.group does).
register(Step(
    "eval", lambda out, cfg, c: art.step_dir(out, c.arrangement, c.seed, c.interface, "eval" + (
        art.eval_suffix(cfg.rollout.pointer, art.eval_horizon(cfg)))),
    _evaluate, label=_cell_label("eval"), after=_eval_videos,
    spec=lambda cell: {"sim": None, "camera": None, "model": None,
                       "rollout": _eval_rollout("source_check_episodes")},
    inputs=lambda cfg, c: {"ckpt": Ref("finetune", c), "progress": Ref("progress")},
    extra=lambda cfg, c: {"arrangement": c.arrangement, "seed": c.seed,
                          "interface": c.interface, "format": art.formats()["eval"],
                          **_group_extra(groups.eval_group(cfg, *c))},
    group=lambda cfg, c: [At(c.arrangement, s, i) for s, i in groups.eval_group(cfg, *c)]))
# A checkpoint folder evaluated on its own: the eval step's fields (under `jobs.eval_config`'s
# config), the content hashes of the checkpoint and of the progress model in place of the
# run's upstream steps.
register(Step(
    "checkpoint_eval", lambda out, cfg, c: Path(c.dest), _checkpoint_eval,
    label=lambda members: f"eval/{members[0].interface}", after=_checkpoint_videos,
    spec=lambda cell: get("eval").spec(cell),
    inputs=lambda cfg, c: {
        "ckpt": lambda facts: checkpoint.content_hash(c.ckpt),
        "progress": lambda facts: checkpoint.content_hash(c.progress) if c.progress else "oracle",
        "annotations": _annotations},
    extra=lambda cfg, c: {"arrangement": c.arrangement, "interface": c.interface,
                          "format": art.formats()["eval"]}))
register(Step("assemble", lambda out, cfg, c: art.arrangement_folder(out, c[0],
                                                                      art.eval_horizon(cfg)),
              _assemble))
register(Step(
    "unit", lambda out, cfg, c: Path(c[1]) if c[1] else art.step_dir(
        out, "unit", units.bundle_name(cfg.name, c[0])),
    _unit, inputs=lambda cfg, c: {a: Ref("assemble", (a,)) for a in units.ARRANGEMENTS}))
