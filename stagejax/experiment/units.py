"""Seed units: one training seed of the study, run on its own and kept as a small bundle.

A unit is the shared steps (demos, corpus, source checkpoint, source check, progress model)
and one seed's `direct` and `continuation` cells, run by the ordinary runner with the seed
list cut to that one seed (`run_unit`; CLI `python -m stagejax.run unit --seed S`). Its
**bundle** is one flat folder of at most `MAX_FILES` files of at most `MAX_FILE_BYTES` each,
so that it comes back from any remote job cheaply:

    direct_episodes.csv, continuation_episodes.csv   the seed's rows of the run's CSVs
                          (`run` = 1, every other column as the run wrote it)
    source_quality.json   OUT/pretrain/quality/source_quality.json, copied as a file
    timings.json          OUT/timings.json, copied as a file
    unit.log              this command's part of OUT/logs/unit.log (its last
                          `LOG_TAIL_BYTES`)
    unit.json             what the bundle is (fields below)

unit.json: `format`, `preset`, `seed`, `study_seeds` (the seed list the unit belongs to),
`config_hash` and `config` (see `unit_config`), `commit`, `card`, `platform`, `libraries`,
`provenance` (`_host.provenance` of the machine that ran it; with `--pack-only`, read from
the run folder's files, `provenance_from` names which), `steps` ({step name: its
timings.json record, with `reused` true when this unit found it made}), `wall_s` (the unit
command from start to bundle; null when packed afterwards), `compile_s` (the sum over the steps
it built), `digests` ({demos, corpus, source, progress: sha256 hex or null}, `digest_rule`),
`episodes` (rows per arrangement), `annotation_set` (the run's annotation_set.json),
`files` ({bundle file: sha256}, checked when the bundle is read), `packed` (time), `pack_only`,
`shared_from` (the run folder `--shared-from` copied shared steps from, or null).

**Config hash.** `unit_config(cfg)` is `config.to_dict(cfg)` (the resolved config: preset,
`--set`, flags) with `train.seeds` deleted; `unit_config_hash` is the first 12 hex of the
sha256 of `json.dumps(that, sort_keys=True)` (the recipe of `config.config_hash`). Units of
one study differ only in their seed, so their hashes are equal.

**Digests** (`DIGEST_RULES`, `digests`): for each shared step, the sha256 of the text made of
one line `"<sha256 of the file>  <path relative to the run folder>\\n"` per selected file,
lines sorted by path: exactly what `sha256sum` prints for those files, so the same digest
comes from a plain listing (`listing_entries`, `--listing FILE`) or from the shell:

    cd RUN && find demos -maxdepth 1 -type f ! -name DONE.json ! -name config.json \\
        ! -name manifest.json | LC_ALL=C sort | xargs sha256sum | sha256sum

Selected: the step folder's top-level files (no subfolder: videos/, training_state/), minus
the files that differ between two identical runs or between a unit and a full run (DONE.json:
its time; config.json: the whole config, seed list included; the demos' manifest.json: seconds
per task); for the source and progress models only `model.safetensors` (the weights).

JAX-free: the report and the cluster launcher read bundles with it (benchmarks/lease.py reads
unit.json's `seed` and `config_hash` on its own, with the standard library).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from stagejax._host import atomic_write_bytes, building, read_json
from stagejax.config import get_preset, to_dict
from stagejax.errors import ConfigError, InputError
from stagejax.experiment import source_quality
from stagejax.experiment.files import ANNOTATION_INFO
from stagejax.rollout import csv as rollout_csv

UNIT_FORMAT = "stagejax-unit/1"
UNIT_FILE = "unit.json"
ARRANGEMENTS = ("direct", "continuation")  # a unit's arrangements, in the order they run
CSV_FILES = {a: f"{a}_episodes.csv" for a in ARRANGEMENTS}
SOURCE_QUALITY_FILE = source_quality.FILE
TIMINGS_FILE = "timings.json"
LOG_FILE = "unit.log"
MAX_FILES = 8
MAX_FILE_BYTES = 16 * 2**20
LOG_TAIL_BYTES = 2**20
SHARED_STEPS = ("demos", "corpus", "pretrain", "source check", "progress")  # timings names
SHARED_FOLDERS = ("demos", "pretrain/corpus", "pretrain/ckpt", "pretrain/quality",
                  "progress/ckpt")  # what `--shared-from` copies

# step: (folder under the run, files kept: None = every top-level file but `skip`, skip)
DIGEST_RULES = {
    "demos": ("demos", None, ("DONE.json", "config.json", "manifest.json")),
    "corpus": ("pretrain/corpus", None, ("DONE.json", "config.json")),
    "source": ("pretrain/ckpt", ("model.safetensors",), ()),
    "progress": ("progress/ckpt", ("model.safetensors",), ()),
}
DIGEST_RULE = ("sha256 of the sorted `sha256sum` lines ('<sha256>  <path under the run "
               "folder>') of: " + "; ".join(
                   f"{k}: {folder}/" + (", ".join(keep) if keep else
                                        f"* (top level) but {', '.join(skip)}")
                   for k, (folder, keep, skip) in DIGEST_RULES.items()))
UNIT_HELP = ("One seed unit of the study: the shared steps (demos, corpus, source checkpoint, "
             "source check, progress model), then this seed's direct and continuation cells, "
             "trained and evaluated by the ordinary runner, then its bundle (--bundle DIR: "
             "at most 8 flat files; `report --units` merges bundles into the tables). "
             "--pack-only makes the bundle of a finished run folder with one seed. Default "
             "--out: runs/<preset>-units, which the units of a preset share.")


def add_arguments(sp) -> None:
    """The `unit` command's own options (the common ones come from run.py)."""
    sp.add_argument("--seed", type=int, default=None,
                    help="the unit's training seed (one of --seeds; with --pack-only, default: "
                         "the one seed in the run folder)")
    sp.add_argument("--seeds", default=None,
                    help="the study's seed list the unit belongs to (default: the preset's; "
                         "a count N < 101 means 101, 202, ..., 101*N)")
    sp.add_argument("--bundle", type=Path, default=None,
                    help="the bundle folder (default OUT/unit/<preset>-<seed>; needed with "
                         "--pack-only)")
    sp.add_argument("--pack-only", action="store_true",
                    help="run nothing: bundle the finished run folder --out (read only; "
                         "its config from OUT/direct/config.json, else --preset/--set)")
    sp.add_argument("--listing", type=Path, default=None, metavar="FILE",
                    help="with --pack-only: the shared-step digests from a `sha256sum` listing "
                         "of the run folder's files, for files not in --out")
    sp.add_argument("--shared-from", type=Path, default=None, metavar="RUN",
                    help="copy the finished shared steps (demos, corpus, source checkpoint and "
                         "check, progress model) of another run folder of the same config into "
                         "--out where missing, instead of building them")
    sp.add_argument("--video", choices=("none", "failures", "all"), default="none",
                    help="write episode videos (not part of the bundle)")
    sp.add_argument("--plan", action="store_true",
                    help="run nothing: print the unit's plan as JSON (preset, config_hash, "
                         "study_seeds, out; what drivers such as benchmarks/lease.py read)")


def plan(cfg, study_seeds, out) -> dict:
    """`unit --plan`: what a unit of `cfg` is (its hash ignores the seeds)."""
    return {"format": UNIT_FORMAT, "preset": cfg.name, "config_hash": unit_config_hash(cfg),
            "study_seeds": list(study_seeds), "out": str(out)}


# ---------------------------------------------------------------------------------------
# the config a unit belongs to


def unit_config(cfg) -> dict:
    """The resolved config as a JSON-ready dict without `train.seeds` (equal across the
    units of one study); `cfg` may be a StudyConfig or its `to_dict`."""
    d = json.loads(json.dumps(cfg if isinstance(cfg, dict) else to_dict(cfg)))
    d.get("train", {}).pop("seeds", None)
    return d


def unit_config_hash(cfg) -> str:
    return hashlib.sha256(json.dumps(unit_config(cfg), sort_keys=True).encode()).hexdigest()[:12]


def bundle_name(preset: str, seed: int) -> str:
    return f"{preset}-{seed}"


# ---------------------------------------------------------------------------------------
# digests of the shared steps


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _kept(rel: str) -> str | None:
    """The digest step a file (path relative to the run folder) counts in, or None."""
    folder, _, name = rel.rpartition("/")
    for step, (where, keep, skip) in DIGEST_RULES.items():
        if folder == where and (name in keep if keep else name not in skip):
            return step
    return None


def folder_entries(run_dir) -> dict[str, str]:
    """{relative path: sha256} of the files the digests read, from the run folder itself."""
    run_dir = Path(run_dir)
    out = {}
    for where, _, _ in DIGEST_RULES.values():
        d = run_dir / where
        if d.is_dir():
            for p in sorted(d.iterdir()):
                rel = f"{where}/{p.name}"
                if p.is_file() and _kept(rel):
                    out[rel] = _sha256(p)
    return out


_LINE = re.compile(r"^([0-9a-fA-F]{64}) [ *](.+)$")


def listing_entries(text: str, root: str | None = None) -> dict[str, str]:
    """{relative path: sha256} from `sha256sum` output ('<hex>  <path>' or '<hex> *<path>').
    Paths are made relative to the run folder by removing `root`, or else the prefix before
    `demos/`, `pretrain/` or `progress/` that most lines share (`./` too)."""
    pairs = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        m = _LINE.match(line)
        if not m:
            raise InputError(f"listing line {n}: expected '<sha256>  <path>', got {line[:80]!r}")
        pairs.append((m.group(2).replace("\\", "/"), m.group(1).lower()))
    if root is None:
        votes: dict[str, int] = {}
        for path, _ in pairs:
            for m in re.finditer(r"(?:^|/)(?=(?:demos|pretrain|progress)/)", path):
                votes[path[:m.end()]] = votes.get(path[:m.end()], 0) + 1
        root = max(votes, key=lambda r: (votes[r], -len(r))) if votes else ""
    root = root if not root or root.endswith("/") else root + "/"
    out = {}
    for path, digest in pairs:
        if root and path.startswith(root):
            path = path[len(root):]
        path = path.removeprefix("./")
        if _kept(path):
            out[path] = digest
    return out


def digests(entries: dict[str, str]) -> dict[str, str | None]:
    """{step: digest} of `DIGEST_RULES` from {relative path: sha256}; None for a step with no
    file in `entries`."""
    out = {}
    for step in DIGEST_RULES:
        lines = [f"{entries[rel]}  {rel}\n" for rel in sorted(entries) if _kept(rel) == step]
        out[step] = hashlib.sha256("".join(lines).encode()).hexdigest() if lines else None
    return out


# ---------------------------------------------------------------------------------------
# packing a bundle


def _read_csv(path: Path) -> list[dict]:
    """An episodes CSV's rows as text; one written before the goal-term or pointer columns
    existed gets them as its reader reads them (no terms, the learned pointer)."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = tuple(reader.fieldnames or ())
            if header not in (rollout_csv.COLUMNS, rollout_csv.GOAL_COLUMNS,
                              rollout_csv.LEGACY_COLUMNS):
                raise InputError(f"{path}: columns {reader.fieldnames}, expected "
                                 f"{list(rollout_csv.COLUMNS)}")
            fill = {"goal_terms": "", "failed_terms": "", "pointer": "learned"}
            return [{**fill, **row} for row in reader]
    except FileNotFoundError:
        raise InputError(f"{path}: missing (the arrangement's episodes.csv)") from None


def _json(path: Path):
    """The JSON in `path`, None when there is no such file (InputError naming a bad one)."""
    return read_json(path, InputError, default=None)


def seed_steps(timings: dict | None, seed: int) -> dict:
    """The timings.json records of the shared steps and of `seed`'s cells and groups."""
    own = re.compile(rf"(?:^|[/+]){seed}[:/]")
    steps = (timings or {}).get("steps") or {}
    return {name: rec for name, rec in steps.items()
            if name in SHARED_STEPS or own.search(name)}


def pack(run_dir, seed: int, bundle_dir, *, config: dict, study_seeds, provenance: dict,
         provenance_from: str | None = None, listing: dict | None = None,
         built: set | None = None, wall_s: float | None = None, log_path=None,
         pack_only: bool = False, shared_from=None) -> Path:
    """Write the bundle of `seed` from the run folder (module doc) into `bundle_dir`
    (published whole). `config`: the run's resolved config (to_dict); `study_seeds`: the
    seed list the unit belongs to; `listing`: digest
    entries for files missing from the run folder; `built`: timings names made by this
    unit (the others are marked reused)."""
    run_dir, bundle_dir = Path(run_dir), Path(bundle_dir)
    seeds = list(config["train"]["seeds"])
    grouped = config["train"]["group"] != "cell" or config["rollout"]["eval_group"] != "cell"
    if len(seeds) > 1 and grouped:
        raise ConfigError(f"{run_dir}: its cells of seeds {seeds} were trained or evaluated "
                          "together (train.group / rollout.eval_group not 'cell'), so one "
                          "seed's results depend on the others; run the unit on its own")
    if int(seed) not in [int(s) for s in study_seeds]:
        raise ConfigError(f"seed {seed} is not one of the study's seeds {list(study_seeds)}")
    files: dict[str, bytes] = {}
    counts = {}
    for arrangement in ARRANGEMENTS:
        path = run_dir / arrangement / "episodes.csv"
        rows = [r for r in _read_csv(path) if r["train_seed"] == str(seed)]
        if not rows:
            raise InputError(f"{path}: no rows of train seed {seed}")
        for r in rows:
            r["run"] = "1"
        files[CSV_FILES[arrangement]] = rollout_csv.format_rows(rows).encode()
        counts[arrangement] = len(rows)
    for name, src in ((SOURCE_QUALITY_FILE, run_dir / "pretrain" / "quality" / SOURCE_QUALITY_FILE),
                      (TIMINGS_FILE, run_dir / TIMINGS_FILE)):
        if src.is_file():
            files[name] = src.read_bytes()
    if log_path is not None and Path(log_path).is_file():
        data = Path(log_path).read_bytes()
        start = data.rfind(b" python -m stagejax.run unit ")  # this command's header line
        files[LOG_FILE] = data[data.rfind(b"\n", 0, max(start, 0)) + 1:][-LOG_TAIL_BYTES:]
    entries = {**(listing or {}), **folder_entries(run_dir)}
    steps = seed_steps(_json(run_dir / TIMINGS_FILE), seed)
    if built is not None:
        steps = {n: {**rec, "reused": n not in built} for n, rec in steps.items()}
    prov = dict(provenance or {})
    info = {
        "format": UNIT_FORMAT, "preset": config.get("name"), "seed": int(seed),
        "study_seeds": [int(s) for s in study_seeds],
        "config_hash": unit_config_hash(config), "config": unit_config(config),
        "commit": prov.get("git_commit"), "card": prov.get("device_kind") or prov.get("card"),
        "platform": prov.get("platform"),
        "libraries": {k: prov.get(k) for k in ("python", "jax", "jaxlib", "mujoco",
                                               "mujoco_mjx", "numpy", "stagejax")},
        "provenance": prov, "provenance_from": provenance_from,
        "steps": steps, "wall_s": None if wall_s is None else round(wall_s, 1),
        "compile_s": round(sum(float(r.get("compile_s") or 0) for r in steps.values()
                               if not r.get("reused")), 1),
        "digests": digests(entries), "digest_rule": DIGEST_RULE, "episodes": counts,
        "annotation_set": _json(run_dir / ARRANGEMENTS[0] / ANNOTATION_INFO),
        "files": {n: hashlib.sha256(b).hexdigest() for n, b in sorted(files.items())},
        "packed": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pack_only": bool(pack_only),
        "shared_from": None if shared_from is None else str(shared_from),
    }
    files[UNIT_FILE] = (json.dumps(info, indent=2, sort_keys=True) + "\n").encode()
    big = [n for n, b in files.items() if len(b) > MAX_FILE_BYTES]
    if big or len(files) > MAX_FILES:
        raise InputError(f"bundle of seed {seed}: {len(files)} files, over "
                         f"{MAX_FILE_BYTES >> 20} MiB: {big} (at most {MAX_FILES} files)")
    with building(bundle_dir) as tmp:
        for name, data in files.items():
            atomic_write_bytes(tmp / name, data)
    return bundle_dir


# ---------------------------------------------------------------------------------------
# reading bundles


@dataclass(frozen=True)
class Unit:
    """A bundle read and checked: its folder and its unit.json."""

    path: Path
    info: dict

    @property
    def seed(self) -> int:
        return int(self.info["seed"])

    def rows(self, arrangement: str) -> list[dict]:
        return _read_csv(self.path / CSV_FILES[arrangement])


_REQUIRED = ("format", "preset", "seed", "study_seeds", "config_hash", "config", "digests",
             "files", "commit", "card")


def load_bundle(folder) -> Unit:
    """The bundle in `folder`; a missing field or a file whose sha256 differs from unit.json's
    is an InputError naming the file."""
    folder = Path(folder)
    path = folder / UNIT_FILE
    info = _json(path)
    if not isinstance(info, dict):
        raise InputError(f"{path}: missing or not a JSON object (a unit bundle's unit.json)")
    missing = [k for k in _REQUIRED if k not in info]
    if missing:
        raise InputError(f"{path}: missing field(s) {', '.join(missing)}")
    if info["format"] != UNIT_FORMAT:
        raise InputError(f"{path}: field 'format' is {info['format']!r}, expected {UNIT_FORMAT!r}")
    if unit_config_hash(info["config"]) != info["config_hash"]:
        raise InputError(f"{path}: field 'config_hash' {info['config_hash']} is not the hash "
                         f"of its 'config' ({unit_config_hash(info['config'])})")
    for name, digest in info["files"].items():
        p = folder / name
        if not p.is_file():
            raise InputError(f"{p}: missing (listed in {path})")
        if _sha256(p) != digest:
            raise InputError(f"{p}: content differs from its sha256 in {path}")
    if int(info["seed"]) not in [int(s) for s in info["study_seeds"]]:
        raise InputError(f"{path}: seed {info['seed']} is not in study_seeds {info['study_seeds']}")
    return Unit(folder, info)


def find_bundles(root) -> list[Unit]:
    """The bundles in `root`: `root` itself if it is one, else each subfolder holding a
    unit.json (not deeper: bundles of other code can sit in a folder of their own below)."""
    root = Path(root)
    if (root / UNIT_FILE).is_file():
        return [load_bundle(root)]
    if not root.is_dir():
        raise InputError(f"--units {root}: no such folder")
    found = [load_bundle(p) for p in sorted(root.iterdir()) if (p / UNIT_FILE).is_file()]
    if not found:
        raise InputError(f"--units {root}: no unit bundle (a subfolder with {UNIT_FILE})")
    return found


def published_seeds(roots, config_hash: str) -> dict[int, Path]:
    """{seed: bundle folder} of the bundles under `roots` (each as `find_bundles` reads it,
    missing folders skipped) made with `config_hash`."""
    out: dict[int, Path] = {}
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        if not (root / UNIT_FILE).is_file() and not any((p / UNIT_FILE).is_file()
                                                        for p in root.iterdir()):
            continue
        for unit in find_bundles(root):
            if unit.info["config_hash"] == config_hash:
                out.setdefault(unit.seed, unit.path)
    return out


def copy_shared_steps(source_run, out) -> list[str]:
    """`--shared-from`: copy the shared step folders that `source_run` has finished (a DONE
    marker) and `out` lacks into `out` (each whole, under a temp name first). The runner then
    checks their keys as for any folder it finds. Returns the folders copied."""
    source_run, out = Path(source_run), Path(out)
    if not source_run.is_dir():
        raise ConfigError(f"--shared-from {source_run}: no such run folder")
    copied = []
    for rel in SHARED_FOLDERS:
        src, dest = source_run / rel, out / rel
        if (src / "DONE.json").is_file() and not dest.exists():
            with building(dest) as tmp:
                shutil.copytree(src, tmp, dirs_exist_ok=True)
            copied.append(rel)
    return copied


# ---------------------------------------------------------------------------------------
# the unit command


def unit_of(cfg, seed: int | None, out, default_out: Path, *, plan: bool = False):
    """The `unit` command's (study seeds, the unit's config: `cfg` with the one seed, --out:
    default `default_out` + "-units", beside a whole run's folder and shared by the units of a
    preset). `seed` must be one of the study's seeds (not checked for `plan`)."""
    study = tuple(cfg.train.seeds)
    out = Path(out) if out is not None else default_out.with_name(default_out.name + "-units")
    if plan:
        return study, cfg, out
    if seed is None:
        raise ConfigError("unit: name the unit's seed with --seed S (one of --seeds "
                          f"{','.join(str(s) for s in study)})")
    if seed not in study:
        raise ConfigError(f"--seed {seed} is not one of the study's seeds "
                          f"{','.join(str(s) for s in study)} (--seeds)")
    return study, dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seeds=(seed,))), out


def run_unit(runner, study_seeds, bundle=None, *, started: float, log_path=None,
             shared_from=None) -> Path:
    """Run one unit with `runner` (a `Runner` of the unit's config: one seed) and pack its
    bundle (default OUT/unit/<preset>-<seed>). `started`: the command's perf_counter start."""
    cfg, out = runner.cfg, Path(runner.out)
    (seed,) = cfg.train.seeds
    if shared_from is not None:
        copied = copy_shared_steps(shared_from, out)
        runner.log(f"[unit] shared steps from {shared_from}: {', '.join(copied) or 'none needed'}")
    before = seed_steps(_json(out / TIMINGS_FILE), seed)
    for arrangement in ARRANGEMENTS:
        runner.run_arrangement(arrangement)
    after = seed_steps(_json(out / TIMINGS_FILE), seed)
    built = {n for n, rec in after.items() if before.get(n) != rec}
    # the step `unit` (experiment.steps): `pack` of the finished folder
    bundle, _ = runner.make("unit", (seed, str(bundle) if bundle else None),
                            study_seeds=study_seeds, built=built, started=started,
                            log_path=log_path, shared_from=shared_from)
    runner.log(f"[unit] seed {seed}: bundle {bundle}")
    return bundle


def _found_provenance(out: Path, seed: int) -> tuple[dict, str | None]:
    """The machine that made a finished run folder, from its own files: a cell's
    eval/provenance.json, else run.json (benchmarks/protocol.py), else timings.json."""
    for p in sorted(out.glob(f"{ARRANGEMENTS[0]}/{seed}/*/eval/provenance.json")):
        return _json(p), p.relative_to(out).as_posix()
    run = _json(out / "run.json")
    if isinstance(run, dict):
        return ({"device_kind": run.get("card"), "git_commit": run.get("git_commit"),
                 "jax": run.get("jax"), "platform": run.get("platform"),
                 "time": run.get("time")}, "run.json")
    device = (_json(out / TIMINGS_FILE) or {}).get("device")
    if isinstance(device, dict):
        return dict(device), TIMINGS_FILE
    return {}, None


def pack_command(args, parse_seeds, flags_config) -> int:
    """`unit --pack-only` from its parsed arguments (run.py's `parse_seeds`, and its config of
    the command line, used only when the run folder has no config.json)."""
    bundle = pack_only(args.out, args.seed, args.bundle, listing=args.listing,
                       study_seeds=parse_seeds(args.seeds) if args.seeds else None,
                       flags_config=flags_config)
    print(f"[unit] bundle {bundle}")
    return 0


def pack_only(out, seed: int | None, bundle, *, study_seeds=None, flags_config=None,
              listing=None) -> Path:
    """`unit --pack-only`: the bundle of a finished run folder (read, never written). Its
    config is OUT/direct/config.json, else `flags_config()` (the command line's); the study's
    seeds `study_seeds`, else the preset's; the digests from the files, then `listing`
    (a sha256sum listing's text) for files the folder lacks."""
    if out is None or not Path(out).is_dir():
        raise ConfigError(f"--pack-only: --out {out} must name a finished run folder")
    out = Path(out)
    if bundle is None:
        raise ConfigError("--pack-only: name the bundle folder with --bundle DIR")
    config = _json(out / ARRANGEMENTS[0] / "config.json")
    if config is None:  # (files brought back without it): the run's seeds are its CSV's
        if flags_config is None:
            raise ConfigError(f"{out / ARRANGEMENTS[0] / 'config.json'}: missing; give the "
                              "run's --preset (and --set) explicitly")
        config = to_dict(flags_config())
        rows = _read_csv(out / ARRANGEMENTS[0] / "episodes.csv")
        config["train"]["seeds"] = sorted({int(r["train_seed"]) for r in rows})
    seeds = [int(s) for s in config["train"]["seeds"]]
    if seed is None:
        if len(seeds) != 1:
            raise ConfigError(f"{out}: the run has seeds {seeds}; choose one with --seed")
        seed = seeds[0]
    if study_seeds is None:
        study_seeds = get_preset(config["name"]).train.seeds
    prov, where = _found_provenance(out, seed)
    entries = listing_entries(Path(listing).read_text()) if listing else None
    return pack(out, seed, bundle, config=config, study_seeds=study_seeds, provenance=prov,
                provenance_from=where, listing=entries, log_path=None, pack_only=True)
