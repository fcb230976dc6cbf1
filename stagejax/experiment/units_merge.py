"""Merging unit bundles into the folder the report reads (`report --units DIR --out OUT`).

`merge(units_root, out)` reads every bundle under `units_root` (`units.find_bundles`), refuses
bundles of different configs (their `config_hash`) and two bundles of one seed, each with one
error naming the bundles, and writes into `out` what a run with the units' seeds (in the
study's order) would have left for the report:

    OUT/<arrangement>/episodes.csv   the units' rows, the run's pointer first, then seeds in
                                     the study's order (`run` = the seed's place among them):
                                     byte for byte the CSV such a run assembles when each
                                     cell's results do not depend on the other seeds
    OUT/<arrangement>/config.json    the units' config with those seeds
    OUT/<arrangement>/annotation_set.json
    OUT/pretrain/quality/source_quality.json   the first unit's source check
    OUT/units.json                   (`UNITS_INFO`) the units: seed, card, commit, digests;
                                     which shared-step digests differ between units

Units whose shared steps differ (another card, other rounding) are merged and flagged: the
report's headers read `units.json` (`report.loading.units_note`).
"""

from __future__ import annotations

import os
from pathlib import Path

from stagejax._host import atomic_write_bytes, atomic_write_json
from stagejax.config import POINTERS
from stagejax.errors import ConfigError
from stagejax.experiment.files import ANNOTATION_INFO, UNITS_INFO
from stagejax.experiment.units import (ARRANGEMENTS, DIGEST_RULES, SOURCE_QUALITY_FILE, Unit,
                                       find_bundles)
from stagejax.rollout import csv as rollout_csv

UNITS_FORMAT = "stagejax-units/1"


def _names(units) -> str:
    return ", ".join(str(u.path) for u in units)


def check(units: list[Unit]) -> tuple[list[Unit], list[int]]:
    """(the units in the study's seed order, the study's seed list); ConfigError for units of
    different configs, for two units of one seed and for seed lists that disagree."""
    by_hash: dict[str, list[Unit]] = {}
    for u in units:
        by_hash.setdefault(u.info["config_hash"], []).append(u)
    if len(by_hash) > 1:
        groups = "; ".join(f"config {h} ({us[0].info['preset']}): {_names(us)}"
                           for h, us in sorted(by_hash.items()))
        raise ConfigError(f"unit bundles of different configs cannot be merged: {groups}. "
                          "Merge one config's units (move the others to a folder of their own)")
    by_seed: dict[int, list[Unit]] = {}
    for u in units:
        by_seed.setdefault(u.seed, []).append(u)
    dupes = {s: us for s, us in by_seed.items() if len(us) > 1}
    if dupes:
        raise ConfigError("two or more unit bundles of one seed: " + "; ".join(
            f"seed {s}: {_names(us)}" for s, us in sorted(dupes.items()))
            + ". Keep one bundle per seed")
    study = max((list(u.info["study_seeds"]) for u in units), key=len)
    bad = [u for u in units if list(u.info["study_seeds"]) != study[:len(u.info["study_seeds"])]]
    if bad:
        raise ConfigError(f"unit bundles {_names(bad)} belong to the seed list "
                          f"{bad[0].info['study_seeds']}, not a start of {study}")
    return sorted(units, key=lambda u: study.index(u.seed)), study


def check_command(units_root, *, compare_only: bool = False) -> None:
    """`report --units`'s checks before anything is written (`compare_only`: --check, which
    changes nothing, so it cannot merge)."""
    if compare_only:
        raise ConfigError("--check reads --out as it is: merge with `report --units DIR --out "
                          "OUT` first, then `report --out OUT --readme README.md --check`")
    check(find_bundles(units_root))


def _digest_summary(units: list[Unit]) -> tuple[dict, dict]:
    """({step: {digest: [seeds]}} for the steps whose digests differ, {step: [seeds]} of the
    units whose digest of a step is unknown)."""
    differ, unknown = {}, {}
    for step in DIGEST_RULES:
        seen: dict[str, list[int]] = {}
        for u in units:
            d = (u.info.get("digests") or {}).get(step)
            if d is None:
                unknown.setdefault(step, []).append(u.seed)
            else:
                seen.setdefault(d, []).append(u.seed)
        if len(seen) > 1:
            differ[step] = seen
    return differ, unknown


def _is_run_folder(out: Path) -> bool:
    return any(next(out.glob(p), None) for p in ("demos/DONE.json", "*/*/DONE.json",
                                                 "*/*/*/*/DONE.json"))


def merge(units_root, out) -> dict:
    """Write the merged folder (module doc) and return its units.json record."""
    units, study = check(find_bundles(units_root))
    out = Path(out)
    if _is_run_folder(out):
        raise ConfigError(f"--out {out} holds a run's step folders; merge units into a folder "
                          "of their own (e.g. experiments/results)")
    seeds = [u.seed for u in units]
    config = dict(units[0].info["config"])
    config["train"] = {**config["train"], "seeds": seeds}
    own = config["rollout"]["pointer"]
    pointers = [own] + [p for p in POINTERS if p != own]
    for arrangement in ARRANGEMENTS:
        rows = []
        for pointer in pointers:
            for run, u in enumerate(units, start=1):
                for r in u.rows(arrangement):
                    if (r.get("pointer") or "learned") == pointer:
                        rows.append({**r, "run": str(run)})
        rollout_csv.write_rows(out / arrangement / "episodes.csv", rows)
        atomic_write_json(out / arrangement / "config.json", config)
        ann = units[0].info.get("annotation_set")
        if ann is not None:
            atomic_write_json(out / arrangement / ANNOTATION_INFO, ann)
    quality = out / "pretrain" / "quality" / SOURCE_QUALITY_FILE
    source = next((u for u in units if (u.path / SOURCE_QUALITY_FILE).is_file()), None)
    if source is not None:
        atomic_write_bytes(quality, (source.path / SOURCE_QUALITY_FILE).read_bytes())
    elif (out / UNITS_INFO).is_file():  # an earlier merge's: not these units'
        quality.unlink(missing_ok=True)
    differ, unknown = _digest_summary(units)
    root = Path(units_root)
    record = {
        "format": UNITS_FORMAT, "preset": units[0].info["preset"],
        "config_hash": units[0].info["config_hash"], "study_seeds": study, "seeds": seeds,
        "missing": [s for s in study if s not in seeds],
        "units": [{"seed": u.seed, "bundle": os.path.relpath(u.path, root),
                   "card": u.info.get("card"), "platform": u.info.get("platform"),
                   "commit": u.info.get("commit"), "packed": u.info.get("packed"),
                   "pack_only": u.info.get("pack_only"), "wall_s": u.info.get("wall_s"),
                   "digests": u.info.get("digests")} for u in units],
        "digests_differ": differ, "digests_unknown": unknown,
        "source_quality_from": None if source is None else source.seed,
    }
    atomic_write_json(out / UNITS_INFO, record)
    return record
