"""The stagejax command line: `python -m stagejax.run COMMAND [options]`.

Commands: scenes, demos, pretrain, progress, one per arrangement (direct, continuation,
matched: `experiment.arrangements`), unit (one seed's direct and continuation cells and their
bundle: `experiment.units`), eval, report (`--units DIR`: from unit bundles), export.
Every command caches its results under `--out` (default `runs/<preset>`), so a rerun reuses
finished steps and a killed run picks up where it stopped, and appends what it prints (stdout
and stderr) to `OUT/logs/<command>.log`. User errors (unknown preset, task,
interface, a bad annotation file, a folder made by another config) print `error: ...` and
exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import difflib
import errno
import json
import os
import sys
import time
import traceback
from pathlib import Path

from stagejax import config as config_mod
from stagejax import interface_registry, recipes
from stagejax._host import NUM_INIT_STATES, folder_lock, select_devices
from stagejax.data import annotations
from stagejax.data.stages import ANNOTATION_SETS, DEFAULT_ANNOTATION_SET, annotation_set
from stagejax.errors import ConfigError, StagejaxError, UnknownTaskError
from stagejax.experiment import arrangements, units, units_merge
from stagejax.experiment import report as report_mod
from stagejax.task_registry import NUM_TASKS


def commands() -> tuple[str, ...]:
    """The CLI's commands: one per registered arrangement among the fixed ones."""
    return ("scenes", "demos", "pretrain", "progress", *arrangements.names(), "unit", "eval",
            "report", "export")


EXIT_USER_ERROR = 2
_SETS_HELP = ("study (default: one stage per subgoal + Retract arms, task 2 as the paper's "
              "Table 1, task 9 in six stages for K_max = 6), subgoal (one stage per subgoal + "
              "Retract arms in every task) or fine (every pick apart from its place)")
ANNOTATIONS_HELP = (f"stage annotations: a set name, {_SETS_HELP}, or an annotation file to "
                    "use instead of the generated one. A non-default set's default --out is "
                    "runs/<preset>-<set>")


# ---------------------------------------------------------------------------------------
# parsing helpers (host-side validation with messages that say what to fix)


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


SEED_STEP = 101  # the study's seeds are 101, 202, 303: seed i of a count is 101 * i
SEEDS_HELP = ("training seeds: a comma-separated list (101,202,303), or a count N < 101 "
              "meaning the seeds 101*i for i = 1..N (--seeds 30 is 101, 202, ..., 3030). A "
              "single number >= 101 is one seed; for one seed below 101 add a comma "
              "(--seeds 7,)")


def parse_seeds(text: str) -> tuple[int, ...]:
    """`--seeds`: a list when the text has a comma, else one integer: a count N (1 <= N <
    SEED_STEP) of the seeds SEED_STEP * i, i = 1..N, or (N >= SEED_STEP) that one seed."""
    if "," not in text and text.strip().lstrip("+-").isdigit():
        n = int(text)
        if n >= SEED_STEP:
            return (n,)
        if n < 1:
            raise ConfigError(f"--seeds {text!r}: a single number below {SEED_STEP} is a "
                              f"count of seeds (1..{SEED_STEP - 1}); for the one seed {n} "
                              f"write --seeds {n},")
        return tuple(SEED_STEP * i for i in range(1, n + 1))
    try:
        seeds = tuple(int(s) for s in _split(text))
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected comma-separated integers (101,202) "
                          f"or a count below {SEED_STEP} (30)")
    if not seeds:
        raise ConfigError("--seeds is empty")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds {text!r} repeats a seed")
    return seeds


def parse_interfaces(text: str) -> tuple[str, ...]:
    names = _split(text)
    if not names:
        raise ConfigError("--interfaces is empty")
    known = interface_registry.names()  # names and aliases come from the registry's records
    out = [interface_registry.resolve(name) for name in names]  # unknown: the closest name
    if len(set(out)) != len(out):
        raise ConfigError(f"--interfaces {text!r} repeats an interface")
    # The study's order, whatever order the user typed: tables and CSVs stay comparable.
    return tuple(i for i in known if i in out)


def parse_tasks(text: str) -> tuple[int, ...]:
    items = _split(text)
    if not items:
        raise UnknownTaskError(f"--tasks is empty; LIBERO-10 task ids are 0..{NUM_TASKS - 1}")
    tasks = []
    for item in items:
        try:
            t = int(item)
        except ValueError:
            raise UnknownTaskError(f"unknown task {item!r}: LIBERO-10 task ids are integers "
                                   f"0..{NUM_TASKS - 1}")
        if not 0 <= t < NUM_TASKS:
            raise UnknownTaskError(f"unknown task {t}: LIBERO-10 has tasks 0..{NUM_TASKS - 1}")
        tasks.append(t)
    if len(set(tasks)) != len(tasks):
        raise UnknownTaskError(f"--tasks {text!r} repeats a task")
    return tuple(sorted(tasks))


def parse_annotations(text: str) -> tuple[str | None, Path | None]:
    """`--annotations`: a set name (`data.stages.ANNOTATION_SETS`) -> (name, None), or an
    existing annotation file -> (None, path). A set name wins over a file of the same name
    (write `./fine` for such a file)."""
    if text in ANNOTATION_SETS:
        return text, None
    if Path(text).is_file():
        return None, Path(text)
    close = difflib.get_close_matches(text, list(ANNOTATION_SETS), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"--annotations {text!r}: neither an annotation set (choose one of "
                      f"{', '.join(ANNOTATION_SETS)}) nor an existing annotation file.{hint}")


def default_out(cfg: config_mod.StudyConfig, recipe: str | None = None) -> Path:
    """runs/<preset>, or runs/<preset>-<set> for a non-default annotation set (its demos
    folder is made by another config, so the two sets never share an output folder), and
    -<recipe> for a named recipe that changes the preset (`config.recipe_tag`)."""
    name = cfg.name if cfg.data.annotations == DEFAULT_ANNOTATION_SET else \
        f"{cfg.name}-{cfg.data.annotations}"
    return Path("runs") / "-".join(x for x in (name, recipe) if x)

def _positive(name: str, value: int | None) -> int | None:
    if value is not None and value < 1:
        raise ConfigError(f"{name} must be at least 1, got {value}")
    return value


def resolve_config(args) -> config_mod.StudyConfig:
    """The preset with the command-line overrides applied (validated on the host)."""
    cfg = config_mod.override(config_mod.apply_recipe(config_mod.get_preset(args.preset), getattr(
        args, "recipe", None)), getattr(args, "overrides", ()))  # the named recipe, then --set
    train, rollout, data = {}, {}, {}
    if getattr(args, "annotations", None) is not None:
        set_name, _ = parse_annotations(args.annotations)
        if set_name is not None:
            data["annotations"] = set_name
    if getattr(args, "seeds", None):
        train["seeds"] = parse_seeds(args.seeds)
    if getattr(args, "train_group", None):
        train["group"] = args.train_group
    for flag, name in (("--group-size", "group_size"), ("--eval-group-size", "eval_group_size")):
        value = getattr(args, name, None)
        if value is not None:
            if value < 0:
                raise ConfigError(f"{flag} {value}: give a positive cap, or 0 for none")
            train[name] = value
    if getattr(args, "tasks", None):
        rollout["tasks"] = parse_tasks(args.tasks)
    if getattr(args, "eval_group", None):
        rollout["eval_group"] = args.eval_group
    if getattr(args, "pointer", None):
        rollout["pointer"] = args.pointer
    if _positive("--episodes", getattr(args, "episodes", None)) is not None:
        if args.episodes > NUM_INIT_STATES:
            raise ConfigError(f"--episodes {args.episodes}: LIBERO has {NUM_INIT_STATES} "
                              "evaluation init states per task")
        rollout["episodes_per_task"] = args.episodes
    if _positive("--n-envs", getattr(args, "n_envs", None)) is not None:
        rollout["n_envs"] = args.n_envs
    if getattr(args, "max_steps", None) is not None:
        rollout["max_steps"] = recipes.parse_max_steps(args.max_steps, cfg.sim.max_episode_steps)
    kw = {}
    if data:
        kw["data"] = dataclasses.replace(cfg.data, **data)
    if train:
        kw["train"] = dataclasses.replace(cfg.train, **train)
    if rollout:
        kw["rollout"] = dataclasses.replace(cfg.rollout, **rollout)
    if getattr(args, "interfaces", None):
        kw["interfaces"] = parse_interfaces(args.interfaces)
    cfg = dataclasses.replace(cfg, **kw) if kw else cfg
    annotation_set(cfg.data.annotations)  # --set data.annotations=... is checked here too
    return cfg


# ---------------------------------------------------------------------------------------
# JAX's persistent compilation cache (never inside --out: results folders stay portable)


def compilation_cache_dir() -> Path | None:
    """$STAGEJAX_JAX_CACHE, or ~/.cache/stagejax/jax; None when set to off/none/0/''."""
    env = os.environ.get("STAGEJAX_JAX_CACHE")
    if env is not None:
        if env.strip().lower() in ("", "0", "off", "none", "false"):
            return None
        return Path(env).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "stagejax" / "jax"


def enable_compilation_cache(out: Path | None = None) -> Path | None:
    import jax  # here: only a command that computes loads JAX

    path = compilation_cache_dir()
    if path is None:
        return None
    path = path.resolve()
    if out is not None:
        out = Path(out).resolve()
        if path == out or out in path.parents:
            raise ConfigError(f"the JAX compilation cache {path} lies inside --out {out}; set "
                              "STAGEJAX_JAX_CACHE to a folder outside it")
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program that takes noticeable time; tiny ones are cheaper to recompile.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


# ---------------------------------------------------------------------------------------
# the parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m stagejax.run",
        description="Stage-information interfaces for VLA fine-tuning on LIBERO-10 (MJX).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name, help_text):
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.add_argument("--preset", default="auto",
                        help="smoke | cpu | paper | auto (paper on a GPU, cpu otherwise)")
        sp.add_argument("--out", type=Path, default=None, help="output folder (runs/<preset>)")
        sp.add_argument("--force", action="store_true",
                        help="rebuild artifacts in --out that another config made")
        sp.add_argument("--devices", type=int, default=None,
                        help="number of devices to use (default: all visible)")
        sp.add_argument("--wait", action="store_true",
                        help="if another run holds --out, wait for it instead of stopping")
        sp.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.FIELD=VALUE",
                        help="override one config field, e.g. --set train.direct_steps=2000 "
                             "(repeatable; written into the run's resolved config)")
        sp.add_argument("--recipe", default=None, choices=sorted(recipes.RECIPES),
                        help=recipes.help_text())
        return sp

    add("scenes", "Write a picture of every task from both cameras (OUT/scenes/taskN.png).")
    def add_tensorboard(sp):
        sp.add_argument("--tensorboard", action="store_true",
                        help="also write TensorBoard event files of the training steps under "
                             "OUT/tensorboard/ (needs the tensorboard extra)")

    for name, text in (("demos", "Generate the scripted demonstrations and annotations."),
                       ("pretrain", "Train the source checkpoint (demos first if missing)."),
                       ("progress", "Train the shared progress model (and what it needs).")):
        sp = add(name, text)
        if name != "demos":
            add_tensorboard(sp)
        if name == "progress":
            sp.add_argument("--annotations", default=None, metavar="SET|FILE",
                            help=ANNOTATIONS_HELP)
        if name == "demos":
            sp.add_argument("--annotations", default=None, metavar="SET",
                            help=f"annotation set written to annotations.json: {_SETS_HELP}")
            sp.add_argument("--tasks", dest="demo_tasks", default=None,
                            help="generate only these tasks now (a resumable piece)")
            sp.add_argument("--from-lerobot", type=Path, default=None, metavar="DIR",
                            help="import the demos from a LeRobot dataset (v2.1 or v3) instead "
                                 "of generating them: stages from its per-frame subtask / stage "
                                 "annotation, LIBERO-10 tasks matched by instruction "
                                 "(data/lerobot/; needs the lerobot extra)")

    for name, text in (
        *((a.name, a.help) for a in arrangements.ARRANGEMENTS.values()),
        ("eval", "Evaluate one checkpoint folder on its own: its weights, config, interface, "
                 "tokenizer and normalisation stats come from --ckpt alone (no run folder "
                 "needed); the preset gives the sim and rollout settings (tasks, episodes, "
                 "seeds). Stage pointer: the learned one with --progress-ckpt, or with "
                 "OUT/progress/ckpt when --out holds a finished progress model that fits; "
                 "otherwise the oracle's (the simulator's stage predicates), as the log, "
                 "provenance.json and the CSV's pointer column say. Results: "
                 "OUT/eval/<interface> (OUT/eval-oracle/<interface> for the oracle pointer)."),
    ):
        sp = add(name, text)
        sp.add_argument("--tasks", default=None,
                        help=f"comma-separated task ids (0..{NUM_TASKS - 1})")
        sp.add_argument("--episodes", type=int, default=None,
                        help=f"episodes per task (<= {NUM_INIT_STATES})")
        sp.add_argument("--n-envs", type=int, default=None,
                        help="episodes stepped together (results do not depend on it)")
        sp.add_argument("--max-steps", default=None, metavar="N|libero|nvidia",
                        help=recipes.MAX_STEPS_HELP)
        sp.add_argument("--video", choices=("none", "failures", "all"), default="none",
                        help="write episode videos")
        sp.add_argument("--annotations", default=None, metavar="SET|FILE",
                        help=ANNOTATIONS_HELP)
        sp.add_argument("--pointer", choices=config_mod.POINTERS, default=None,
                        help="stage pointer the interfaces see: learned (progress model, "
                             "default) or oracle (the simulator's stage predicates, "
                             "rollout/oracle.py); rollout.pointer. Oracle cells go to "
                             "eval-oracle/ beside eval/, and the report shows both")
        if name == "eval":
            sp.add_argument("--ckpt", type=Path, required=True,
                            help="checkpoint folder (model.safetensors, config.json, "
                                 "tokenizer.json, norm_stats.json)")
            sp.add_argument("--interface", default=None,
                            help=f"{' | '.join(interface_registry.names())} (default: the "
                                 "checkpoint's own, from its config.json)")
            sp.add_argument("--progress-ckpt", type=Path, default=None, metavar="DIR",
                            help="progress model for the learned stage pointer (e.g. "
                                 "OUT/progress/ckpt of the run that made --ckpt); without it "
                                 "OUT/progress/ckpt is used when it fits, else the oracle "
                                 "pointer. Original ignores the pointer")
            sp.add_argument("--dest", type=Path, default=None,
                            help="result folder (default OUT/eval/<interface>)")
            sp.add_argument("--arrangement", default="eval",
                            help="value of the CSV's arrangement column")
        else:
            sp.add_argument("--seeds", default=None, help=SEEDS_HELP)
            sp.add_argument("--interfaces", default=None,
                            help="comma-separated interfaces "
                                 f"({','.join(interface_registry.names())})")
            sp.add_argument("--only", choices=("train", "eval"), default=None,
                            help="run only the fine-tunes, or only the evaluations of "
                                 "existing checkpoints (to split a run into short pieces)")
            sp.add_argument("--train-group", choices=("cell", "seed", "all"), default=None,
                            help="fine-tunes trained together as one vmapped program: each "
                                 "(seed, interface) alone, the interfaces of a seed, or all "
                                 "(default: the preset's train.group)")
            sp.add_argument("--eval-group", choices=("cell", "seed", "all"), default=None,
                            help="evaluations stepped together as one vmapped program, "
                                 "grouped as --train-group (default: the preset's "
                                 "rollout.eval_group; a group's records equal each "
                                 "cell's alone up to float rounding)")
            sp.add_argument("--group-size", type=int, default=None, metavar="N",
                            help="at most N fine-tunes per vmapped program: a larger "
                                 "--train-group is cut into even consecutive parts (default: "
                                 "the preset's train.group_size; 0 = no cap)")
            sp.add_argument("--eval-group-size", type=int, default=None, metavar="N",
                            help="the same cap for --eval-group (train.eval_group_size)")
            sp.add_argument("--no-report", action="store_true",
                            help="skip assembling episodes.csv and table.md")
            add_tensorboard(sp)

    units.add_arguments(add("unit", units.UNIT_HELP))
    sp = add("export", "Write the run's demos (OUT/demos) as a LeRobot dataset.")
    sp.add_argument("--format", required=True, choices=("lerobot-v2.1", "lerobot-v3"),
                    help="lerobot-v2.1: the layout GR00T's loader reads (with meta/modality.json); "
                         "lerobot-v3: the layout current LeRobot reads and writes")
    sp.add_argument("--dest", type=Path, default=None,
                    help="dataset folder (default OUT/export/<format>); an earlier export "
                         "there is replaced")
    sp.add_argument("--pix-fmt", choices=("yuv444p", "yuv420p"), default="yuv444p",
                    help="video pixel format: yuv444p (default; lossless H.264 up to RGB/YUV "
                         "rounding) or yuv420p (what browsers play; blurs colour at 16-64 px)")

    sp = sub.add_parser("report", help="Rebuild tables and plots from the CSVs under --out.")
    sp.add_argument("--preset", default="auto", help="only used for the default --out")
    sp.add_argument("--out", type=Path, default=None, help="folder holding <arrangement>/")
    sp.add_argument("--readme", type=Path, default=None, metavar="README.md",
                    help="also write the tables between this file's results markers")
    sp.add_argument("--check", action="store_true",
                    help="with --readme: change nothing; exit 1 if the README's tables differ "
                         "from the ones rebuilt from the CSVs")
    sp.add_argument("--units", type=Path, default=None, metavar="DIR",
                    help="first merge the unit bundles in DIR's subfolders into --out "
                         "(experiment/units_merge.py): one config, one bundle per seed")
    return p


def main(argv=None) -> int:
    words = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = build_parser().parse_args(argv)
    with contextlib.ExitStack() as logs:
        started = {}

        def start_log(out: Path, lock: bool = True) -> None:
            started["out"] = out
            if lock:  # one run per folder: taken before anything is written there
                logs.enter_context(folder_lock(Path(out), " ".join(words),
                                               wait=getattr(args, "wait", False)))
            logs.enter_context(command_log(Path(out), args.command, words))

        try:
            return _dispatch(args, start_log)
        except StagejaxError as e:
            print(f"error: {e}", file=sys.stderr)
            return EXIT_USER_ERROR
        except KeyboardInterrupt:
            print("interrupted; rerun the same command to resume", file=sys.stderr)
            return 130
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            # Every artifact is written under a temp name and renamed when whole, so what
            # was published is complete; the temps of the step in flight are cleaned on rerun.
            where = e.filename or started.get("out") or "the output folder"
            print(f"error: {where}: no space left on the device "
                  f"({e.strerror}); free some space and rerun the same command to resume",
                  file=sys.stderr)
            return EXIT_USER_ERROR


# ---------------------------------------------------------------------------------------
# OUT/logs/<command>.log: a copy of what the command prints


class _Tee:
    """A text stream that writes to the terminal stream and to the log file."""

    def __init__(self, stream, log):
        self._stream, self._log = stream, log

    def write(self, text):
        n = self._stream.write(text)
        if self._log is not None:
            try:
                self._log.write(text)
            except OSError:  # a full disk must not hide the terminal's error line
                self._log = None
        return n

    def flush(self):
        self._stream.flush()
        if self._log is not None:
            try:
                self._log.flush()
            except OSError:
                self._log = None

    def __getattr__(self, name):  # isatty, fileno, encoding, ...: the terminal's
        return getattr(self._stream, name)


def command_log_path(out: Path, command: str) -> Path:
    # Beside the step folders, never inside one: a step folder is published whole.
    return Path(out) / "logs" / f"{command}.log"


@contextlib.contextmanager
def command_log(out: Path, command: str, words):
    """Copy stdout and stderr to OUT/logs/<command>.log (appended, one header line per run;
    line-buffered, so `tail -f` follows it) while the terminal output stays as it is."""
    path = command_log_path(out, command)
    path.parent.mkdir(parents=True, exist_ok=True)
    log = open(path, "a", buffering=1, encoding="utf-8")
    saved = sys.stdout, sys.stderr
    try:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S %z")
        log.write(f"# {stamp} python -m stagejax.run {' '.join(words)}\n")
        sys.stdout, sys.stderr = _Tee(saved[0], log), _Tee(saved[1], log)
        try:
            yield path
        except BaseException as e:
            if not isinstance(e, (SystemExit, KeyboardInterrupt)):
                with contextlib.suppress(OSError):  # (a full disk: the terminal still has it)
                    log.write(traceback.format_exc())  # the terminal gets it from Python
            raise
    finally:
        sys.stdout, sys.stderr = saved
        with contextlib.suppress(OSError):  # flushing onto a full disk
            log.close()


def _dispatch(args, start_log=lambda out: None) -> int:
    started = time.perf_counter()
    if args.command == "report":
        out = args.out or Path("runs") / _preset_name(args.preset)
        if args.units is not None:  # bundles that cannot merge are refused before OUT exists
            units_merge.check_command(args.units, compare_only=args.check)
            Path(out).mkdir(parents=True, exist_ok=True)
        if Path(out).is_dir():  # (a mistyped --out is an error, not a new folder)
            start_log(out, lock=not args.check)  # --check only reads
        if args.units is not None:
            units_merge.merge(args.units, out)
        if args.check:
            if args.readme is None:
                raise ConfigError("--check compares against a README: add --readme README.md")
            same = report_mod.readme_matches(args.readme, out)
            print(f"{args.readme}: results section {'matches' if same else 'differs from'} "
                  f"the tables rebuilt from {out}")
            return 0 if same else 1
        report_mod.build_report(Path(out))
        if args.readme is not None:
            block = (out / "README_tables.md").read_text()  # just written by build_report
            changed = report_mod.update_readme(args.readme, out, block=block)
            print(f"{args.readme}: results section {'updated' if changed else 'unchanged'}")
        return 0

    if getattr(args, "interface", None):
        args.interface = parse_interfaces(args.interface)
        if len(args.interface) != 1:
            raise ConfigError("--interface takes exactly one interface")
        args.interface = args.interface[0]
    if args.command == "unit" and args.pack_only:  # reads --out, writes only the bundle
        return units.pack_command(args, parse_seeds, lambda: resolve_config(args))
    cfg = resolve_config(args)
    if args.command == "unit":  # the study's config -> the unit's: one seed, its own --out
        study_seeds, cfg, args.out = units.unit_of(cfg, args.seed, args.out, default_out(cfg),
                                                   plan=args.plan)
        if args.plan:  # for drivers (benchmarks/lease.py): what a unit of this config is
            print(json.dumps(units.plan(cfg, study_seeds, args.out)))
            return 0
    annotation_file = None
    if getattr(args, "annotations", None) is not None:
        _, annotation_file = parse_annotations(args.annotations)
    if annotation_file is not None:
        if args.command == "demos":
            raise ConfigError(f"demos --annotations {args.annotations}: the demos step writes "
                              f"a set's annotations.json; name a set ({', '.join(ANNOTATION_SETS)}"
                              "), or pass the file to progress / direct / continuation / eval")
        _validate_annotations(annotation_file, cfg.data.k_max)
    out = args.out or default_out(cfg, config_mod.recipe_tag(args.preset,
                                                             getattr(args, "recipe", None)))
    enable_compilation_cache(out)
    if args.devices is not None:
        select_devices(args.devices)
    start_log(out)  # after the checks above: a refused command leaves no folder behind

    from stagejax.experiment import runner  # here: --help and argument errors never load JAX

    opts = runner.RunOptions(
        out=Path(out), force=args.force, devices=args.devices,
        video=getattr(args, "video", "none"), only=getattr(args, "only", None),
        annotations=annotation_file,
        report=not getattr(args, "no_report", False),
        tensorboard=getattr(args, "tensorboard", False))
    r = runner.Runner(cfg, opts)
    if args.command == "scenes":
        r.make("scenes")
    elif args.command == "export":
        r.export_demos(args.format, args.dest, pix_fmt=args.pix_fmt)
    elif args.command == "demos" and args.from_lerobot is not None:
        if args.annotations is not None or args.demo_tasks is not None:
            raise ConfigError("demos --from-lerobot takes the stages and tasks from the dataset; "
                              "leave out --annotations and --tasks (use --set data.tasks=... to "
                              "choose tasks)")
        r.import_demos(args.from_lerobot)
    elif args.command == "demos":
        r.make("demos", tasks=parse_tasks(args.demo_tasks) if args.demo_tasks else None)
    elif args.command == "pretrain":
        r.make("pretrain")
    elif args.command == "progress":
        r.make("progress")
    elif args.command in arrangements.ARRANGEMENTS:
        r.run_arrangement(args.command)
    elif args.command == "unit":
        units.run_unit(r, study_seeds, args.bundle, started=started, shared_from=args.shared_from,
                       log_path=command_log_path(out, "unit"))
    elif args.command == "eval":
        r.eval_checkpoint(args.ckpt, args.interface, dest=args.dest,
                          arrangement=args.arrangement, progress_ckpt=args.progress_ckpt,
                          pointer=args.pointer)
    return 0


def _preset_name(name: str) -> str:
    if name == "auto":
        return "paper" if config_mod.has_gpu() else "cpu"
    config_mod.get_preset(name)  # validates, with "did you mean"
    return name


def _validate_annotations(path: Path, k_max: int) -> None:
    """Check a user's annotation file before any heavy work starts."""
    if not Path(path).is_file():
        raise ConfigError(f"--annotations {path}: no such file")
    annotations.load(path, k_max=k_max)


if __name__ == "__main__":
    sys.exit(main())
