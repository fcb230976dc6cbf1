"""The stagejax command line: `python -m stagejax.run COMMAND [options]`.

Commands: scenes, demos, pretrain, progress, direct, continuation, eval, report.
Every command caches its results under `--out` (default `runs/<preset>`), so a rerun reuses
finished steps and a killed run picks up where it stopped. User errors (unknown preset, task,
interface, a bad annotation file, a folder made by another config) print `error: ...` and
exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import os
import sys
from pathlib import Path

from stagejax import config as config_mod
from stagejax.errors import ConfigError, StagejaxError, UnknownTaskError

COMMANDS = ("scenes", "demos", "pretrain", "progress", "direct", "continuation", "eval", "report")
NUM_TASKS = 10
EXIT_USER_ERROR = 2


# ---------------------------------------------------------------------------------------
# parsing helpers (host-side validation with messages that say what to fix)


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def parse_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in _split(text))
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected comma-separated integers, e.g. 101,202")
    if not seeds:
        raise ConfigError("--seeds is empty")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds {text!r} repeats a seed")
    return seeds


def parse_interfaces(text: str) -> tuple[str, ...]:
    names = _split(text)
    if not names:
        raise ConfigError("--interfaces is empty")
    aliases = {"stage-state": "stage_state", "stagestate": "stage_state", "ordinal": "stage_state",
               "task_ctx": "taskctx", "task-ctx": "taskctx"}
    out = []
    for name in names:
        n = aliases.get(name.lower(), name.lower())
        if n not in config_mod.INTERFACES:
            close = difflib.get_close_matches(n, config_mod.INTERFACES, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown interface {name!r}; choose from "
                              f"{list(config_mod.INTERFACES)}.{hint}")
        out.append(n)
    if len(set(out)) != len(out):
        raise ConfigError(f"--interfaces {text!r} repeats an interface")
    # The study's order, whatever order the user typed: tables and CSVs stay comparable.
    return tuple(i for i in config_mod.INTERFACES if i in out)


def parse_tasks(text: str) -> tuple[int, ...]:
    items = _split(text)
    if not items:
        raise UnknownTaskError("--tasks is empty; LIBERO-10 task ids are 0..9")
    tasks = []
    for item in items:
        try:
            t = int(item)
        except ValueError:
            raise UnknownTaskError(f"unknown task {item!r}: LIBERO-10 task ids are integers 0..9")
        if not 0 <= t < NUM_TASKS:
            raise UnknownTaskError(f"unknown task {t}: LIBERO-10 has tasks 0..{NUM_TASKS - 1}")
        tasks.append(t)
    if len(set(tasks)) != len(tasks):
        raise UnknownTaskError(f"--tasks {text!r} repeats a task")
    return tuple(sorted(tasks))


def _positive(name: str, value: int | None) -> int | None:
    if value is not None and value < 1:
        raise ConfigError(f"{name} must be at least 1, got {value}")
    return value


def resolve_config(args) -> config_mod.StudyConfig:
    """The preset with the command-line overrides applied (validated on the host)."""
    cfg = config_mod.override(config_mod.get_preset(args.preset), getattr(args, "overrides", ()))
    train, rollout = {}, {}
    if getattr(args, "seeds", None):
        train["seeds"] = parse_seeds(args.seeds)
    if getattr(args, "train_group", None):
        train["group"] = args.train_group
    if getattr(args, "tasks", None):
        rollout["tasks"] = parse_tasks(args.tasks)
    if getattr(args, "eval_group", None):
        rollout["eval_group"] = args.eval_group
    if _positive("--episodes", getattr(args, "episodes", None)) is not None:
        if args.episodes > 50:
            raise ConfigError(f"--episodes {args.episodes}: LIBERO has 50 evaluation init states "
                              "per task")
        rollout["episodes_per_task"] = args.episodes
    if _positive("--n-envs", getattr(args, "n_envs", None)) is not None:
        rollout["n_envs"] = args.n_envs
    kw = {}
    if train:
        kw["train"] = dataclasses.replace(cfg.train, **train)
    if rollout:
        kw["rollout"] = dataclasses.replace(cfg.rollout, **rollout)
    if getattr(args, "interfaces", None):
        kw["interfaces"] = parse_interfaces(args.interfaces)
    return dataclasses.replace(cfg, **kw) if kw else cfg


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
    import jax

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
        sp.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.FIELD=VALUE",
                        help="override one config field, e.g. --set train.direct_steps=2000 "
                             "(repeatable; written into the run's resolved config)")
        return sp

    add("scenes", "Write a picture of every task from both cameras (OUT/scenes/taskN.png).")
    for name, text in (("demos", "Generate the scripted demonstrations and annotations."),
                       ("pretrain", "Train the source checkpoint (demos first if missing)."),
                       ("progress", "Train the shared progress model (and what it needs).")):
        sp = add(name, text)
        if name == "progress":
            sp.add_argument("--annotations", type=Path, default=None,
                            help="a stage-annotation file to use instead of the generated one")
        if name == "demos":
            sp.add_argument("--tasks", dest="demo_tasks", default=None,
                            help="generate only these tasks now (a resumable piece)")

    for name, text in (
        ("direct", "Direct arrangement: fine-tune every (seed, interface) from the source "
                   "checkpoint, then evaluate."),
        ("continuation", "Continuation arrangement: continue each seed's Original direct "
                         "checkpoint with every interface, then evaluate."),
        ("eval", "Evaluate one checkpoint with one interface."),
    ):
        sp = add(name, text)
        sp.add_argument("--tasks", default=None, help="comma-separated task ids (0..9)")
        sp.add_argument("--episodes", type=int, default=None, help="episodes per task (<= 50)")
        sp.add_argument("--n-envs", type=int, default=None,
                        help="episodes stepped together (results do not depend on it)")
        sp.add_argument("--video", choices=("none", "failures", "all"), default="none",
                        help="write episode videos")
        sp.add_argument("--annotations", type=Path, default=None,
                        help="a stage-annotation file to use instead of the generated one")
        if name == "eval":
            sp.add_argument("--ckpt", type=Path, required=True, help="checkpoint folder")
            sp.add_argument("--interface", required=True,
                            help="original | taskctx | stage_state")
            sp.add_argument("--dest", type=Path, default=None,
                            help="result folder (default OUT/eval/<interface>)")
            sp.add_argument("--arrangement", default="eval",
                            help="value of the CSV's arrangement column")
        else:
            sp.add_argument("--seeds", default=None, help="comma-separated training seeds")
            sp.add_argument("--interfaces", default=None,
                            help="comma-separated interfaces (original,taskctx,stage_state)")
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
            sp.add_argument("--no-report", action="store_true",
                            help="skip assembling episodes.csv and table.md")

    sp = sub.add_parser("report", help="Rebuild tables and plots from the CSVs under --out.")
    sp.add_argument("--preset", default="auto", help="only used for the default --out")
    sp.add_argument("--out", type=Path, default=None, help="folder holding <arrangement>/")
    sp.add_argument("--readme", type=Path, default=None, metavar="README.md",
                    help="also write the tables between this file's results markers")
    sp.add_argument("--check", action="store_true",
                    help="with --readme: change nothing; exit 1 if the README's tables differ "
                         "from the ones rebuilt from the CSVs")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except StagejaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


def _dispatch(args) -> int:
    if args.command == "report":
        from stagejax.experiment import report as report_mod
        from stagejax.experiment import runner

        out = args.out or Path("runs") / _preset_name(args.preset)
        if args.check:
            if args.readme is None:
                raise ConfigError("--check compares against a README: add --readme README.md")
            same = report_mod.readme_matches(args.readme, out)
            print(f"{args.readme}: results section {'matches' if same else 'differs from'} "
                  f"the tables rebuilt from {out}")
            return 0 if same else 1
        runner.report(out)
        if args.readme is not None:
            block = (out / "README_tables.md").read_text()  # just written by runner.report
            changed = report_mod.update_readme(args.readme, out, block=block)
            print(f"{args.readme}: results section {'updated' if changed else 'unchanged'}")
        return 0

    if getattr(args, "interface", None):
        args.interface = parse_interfaces(args.interface)
        if len(args.interface) != 1:
            raise ConfigError("--interface takes exactly one interface")
        args.interface = args.interface[0]
    cfg = resolve_config(args)
    if getattr(args, "annotations", None) is not None:
        _validate_annotations(args.annotations, cfg.data.k_max)
    out = args.out or Path("runs") / cfg.name
    enable_compilation_cache(out)
    if args.devices is not None:
        _check_devices(args.devices)

    from stagejax.experiment import runner

    opts = runner.RunOptions(
        out=Path(out), force=args.force, devices=args.devices,
        video=getattr(args, "video", "none"), only=getattr(args, "only", None),
        annotations=getattr(args, "annotations", None),
        report=not getattr(args, "no_report", False))
    r = runner.Runner(cfg, opts)
    if args.command == "scenes":
        r.scenes()
    elif args.command == "demos":
        r.demos(parse_tasks(args.demo_tasks) if args.demo_tasks else None)
    elif args.command == "pretrain":
        r.pretrain()
    elif args.command == "progress":
        r.progress_model()
    elif args.command == "direct":
        r.direct()
    elif args.command == "continuation":
        r.continuation()
    elif args.command == "eval":
        r.eval_checkpoint(args.ckpt, args.interface, dest=args.dest,
                          arrangement=args.arrangement)
    return 0


def _check_devices(n: int) -> None:
    import jax

    devices = jax.devices()
    if not 1 <= n <= len(devices):
        raise ConfigError(f"--devices {n}: this machine has {len(devices)} visible "
                          f"{devices[0].platform} device(s); choose 1..{len(devices)}")


def _preset_name(name: str) -> str:
    if name == "auto":
        return "paper" if config_mod.has_gpu() else "cpu"
    config_mod.get_preset(name)  # validates, with "did you mean"
    return name


def _validate_annotations(path: Path, k_max: int) -> None:
    """Check a user's annotation file before any heavy work starts."""
    if not Path(path).is_file():
        raise ConfigError(f"--annotations {path}: no such file")
    from stagejax.data import annotations

    annotations.load(path, k_max=k_max)


if __name__ == "__main__":
    sys.exit(main())
