"""The evaluation CSV: one row per completed episode, the study's columns, atomic writes.

`advance_steps` is the ';'-joined list of the control steps (after the wait steps) at which
the stage pointer advanced, empty when it never did. `success` is 0/1. Rows are written in the
order given (`records_to_rows` yields them sorted by task, episode).

`goal_terms` is every LIBERO goal term of the task with whether it held at the end of the
episode (at the success step; for a failure, at the last step), ';'-joined in the BDDL goal's
order: `In(alphabet_soup_1,basket_1_contain_region)=1;In(tomato_sauce_1,basket_1_contain_region)=0`.
`failed_terms` is the ';'-joined names of the terms that did not hold (empty for a success),
so `failed_terms` can be grouped or filtered on directly. Both are empty when the records did
not carry goal terms. CSVs written before these two columns existed still read (the two
fields come back as None).

`pointer` is the stage pointer that conditioned the interfaces: `learned` (the progress
model, the study's) or `oracle` (the simulator's stage predicates, `rollout.oracle`). CSVs
written before the column existed read as `learned` (the only pointer there was).
"""

from __future__ import annotations

import csv as _csv
import io
import json
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from stagejax import interface_registry, task_registry
from stagejax._host import atomic_write_text, provenance
from stagejax.config import config_hash
from stagejax.errors import InputError

LEGACY_COLUMNS = ("arrangement", "interface", "run", "train_seed", "task_id", "task", "episode",
                  "init_state", "success", "steps", "final_stage", "K", "advance_steps",
                  "rollout_seed")
GOAL_COLUMNS = LEGACY_COLUMNS + ("goal_terms", "failed_terms")  # format /2
COLUMNS = GOAL_COLUMNS + ("pointer",)
POINTERS = ("learned", "oracle")
# The eval folders' cache key carries this, so cells written with the old columns are redone
FORMAT = "stagejax-episodes/3"  # /2: goal_terms and failed_terms; /3: pointer
_INT_COLUMNS = ("run", "train_seed", "task_id", "episode", "init_state", "success", "steps",
                "final_stage", "K", "rollout_seed")


def format_goal_terms(names, held) -> tuple[str, str]:
    """(goal_terms, failed_terms) cells of one episode: names[j] held (truthy) or not."""
    if len(held) < len(names):
        raise InputError(f"{len(names)} goal terms {list(names)} but {len(held)} values")
    goal = ";".join(f"{n}={int(bool(h))}" for n, h in zip(names, held))
    failed = ";".join(n for n, h in zip(names, held) if not h)
    return goal, failed


def parse_goal_terms(text: str) -> dict[str, int]:
    """{term name: 0/1} of a `goal_terms` cell, in its order (ValueError if malformed)."""
    out = {}
    for part in (text or "").split(";"):
        if part == "":
            continue
        name, sep, value = part.rpartition("=")
        if not sep or not name or value not in ("0", "1") or name in out:
            raise ValueError(part)
        out[name] = int(value)
    return out


def records_to_rows(records, *, arrangement: str, run: int, train_seed: int,
                    interface: str | None = None, task_names=None, goal_names=None) -> list[dict]:
    """EpisodeRecords -> CSV row dicts (strings and ints). `interface` defaults to the
    records' interface name (the registry's order, `interface_registry.names()`); `task_names[task_id]` (default: LIBERO's
    instructions, `sim.TASKS[t].language`) fills the `task` column; `goal_names[task_id]`
    (default: LIBERO's goal terms, `sim.tasks.libero_goal_names(t)`) names the columns of
    `records.goal_terms`."""
    goal_terms = getattr(records, "goal_terms", None)
    recorded = goal_terms is not None and np.shape(goal_terms)[-1] > 0
    if task_names is None or (recorded and goal_names is None):
        if task_names is None:
            task_names = [t.language for t in task_registry.TASKS]
        if recorded and goal_names is None:
            # keeps this module JAX-free (the report reads CSVs with it); the sim package,
            # which maps goal terms to LIBERO's names, loads JAX
            from stagejax.sim import tasks as sim_tasks

            goal_names = [sim_tasks.libero_goal_names(t) for t in range(len(task_names))]
    name = interface if interface is not None else interface_registry.names()[records.interface]
    rows = []
    for i in range(len(records)):
        t = int(records.task_id[i])
        goal, failed = (format_goal_terms(goal_names[t], goal_terms[i]) if recorded
                        else ("", ""))
        rows.append({
            "arrangement": arrangement, "interface": name, "run": int(run),
            "train_seed": int(train_seed), "task_id": t, "task": task_names[t],
            "episode": int(records.episode[i]), "init_state": int(records.init_state[i]),
            "success": int(bool(records.success[i])), "steps": int(records.steps[i]),
            "final_stage": int(records.final_stage[i]), "K": int(records.num_stages[i]),
            "advance_steps": ";".join(str(s) for s in records.advances(i)),
            "rollout_seed": int(records.rollout_seed),
            "goal_terms": goal, "failed_terms": failed,
            "pointer": str(getattr(records, "pointer", "learned")),
        })
    return rows


def format_rows(rows: Iterable[Mapping]) -> str:
    """CSV text with exactly COLUMNS (a row missing a column or with an extra one is an error;
    a row without `pointer`, as rows were built before that column, is the learned pointer's)."""
    buf = io.StringIO()
    writer = _csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for n, row in enumerate(rows):
        if "pointer" not in row:
            row = {**row, "pointer": "learned"}
        missing = [c for c in COLUMNS if c not in row]
        extra = [c for c in row if c not in COLUMNS]
        if missing or extra:
            raise InputError(f"CSV row {n}: missing columns {missing}, unknown columns {extra}")
        writer.writerow(row)
    return buf.getvalue()


def write_rows(path, rows: Iterable[Mapping]) -> Path:
    """Write rows atomically (temp file + os.replace)."""
    return atomic_write_text(Path(path), format_rows(rows))


def read_rows(path) -> list[dict]:
    """Rows of an evaluation CSV with ints parsed, `advance_steps` as a list of ints,
    `goal_terms` as {name: 0/1} and `failed_terms` as a list of names ({} and [] when the
    episode carries no terms; both None for a CSV written before those columns existed);
    `pointer` as written ("learned" for a CSV written before that column existed).

    Raises InputError naming the file, line and column on a malformed file."""
    path = Path(path)
    try:
        f = open(path, newline="")
    except OSError as e:
        raise InputError(f"{path}: cannot read evaluation CSV ({e})") from None
    with f:
        reader = _csv.DictReader(f)
        header = tuple(reader.fieldnames or ())
        legacy = header == LEGACY_COLUMNS
        if header not in (COLUMNS, GOAL_COLUMNS) and not legacy:
            raise InputError(f"{path}: columns {reader.fieldnames} differ from the evaluation "
                             f"CSV's {list(COLUMNS)}")
        rows = []
        for line, raw in enumerate(reader, start=2):
            row = dict(raw)
            for c in _INT_COLUMNS:
                try:
                    row[c] = int(row[c])
                except (TypeError, ValueError):
                    raise InputError(f"{path}:{line}: column {c!r} must be an integer, "
                                     f"got {row[c]!r}") from None
            if row["success"] not in (0, 1):
                raise InputError(f"{path}:{line}: success must be 0 or 1, got {row['success']}")
            text = row["advance_steps"] or ""
            try:
                row["advance_steps"] = [int(s) for s in text.split(";") if s != ""]
            except ValueError:
                raise InputError(f"{path}:{line}: advance_steps must be ';'-joined integers, "
                                 f"got {text!r}") from None
            if legacy:
                row["goal_terms"] = row["failed_terms"] = None
            else:
                _parse_terms(row, f"{path}:{line}")
            row.setdefault("pointer", "learned")
            if row["pointer"] not in POINTERS:
                raise InputError(f"{path}:{line}: pointer must be one of {list(POINTERS)}, "
                                 f"got {row['pointer']!r}")
            rows.append(row)
    return rows


def _parse_terms(row: dict, where: str) -> None:
    """Parse a row's goal_terms / failed_terms in place, checking they agree with success."""
    try:
        terms = parse_goal_terms(row["goal_terms"])
    except ValueError as e:
        raise InputError(f"{where}: goal_terms must be ';'-joined name=0|1 with distinct names, "
                         f"got {row['goal_terms']!r} (at {str(e)!r})") from None
    failed = [n for n in (row["failed_terms"] or "").split(";") if n != ""]
    if failed != [n for n, v in terms.items() if not v]:
        raise InputError(f"{where}: failed_terms {row['failed_terms']!r} are not the terms of "
                         f"goal_terms {row['goal_terms']!r} that are 0")
    if terms and row["success"] != int(not failed):
        raise InputError(f"{where}: success {row['success']} but goal_terms "
                         f"{row['goal_terms']!r} (success is every term holding)")
    row["goal_terms"], row["failed_terms"] = terms, failed


def write_provenance(path, cfg=None, **extra) -> Path:
    """Provenance JSON (config hash, jax/mujoco versions, device, XLA flags) beside a CSV."""
    rec = provenance(config_hash(cfg) if cfg is not None else None, **extra)
    return atomic_write_text(Path(path), json.dumps(rec, indent=2, sort_keys=True, default=str) + "\n")
