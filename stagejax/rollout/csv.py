"""The evaluation CSV: one row per completed episode, the study's columns, atomic writes.

`advance_steps` is the ';'-joined list of the control steps (after the wait steps) at which
the stage pointer advanced, empty when it never did. `success` is 0/1. Rows are written in the
order given (`records_to_rows` yields them sorted by task, episode).
"""

from __future__ import annotations

import csv as _csv
import io
import json
from pathlib import Path
from typing import Iterable, Mapping

from stagejax.errors import InputError

COLUMNS = ("arrangement", "interface", "run", "train_seed", "task_id", "task", "episode",
           "init_state", "success", "steps", "final_stage", "K", "advance_steps", "rollout_seed")
_INT_COLUMNS = ("run", "train_seed", "task_id", "episode", "init_state", "success", "steps",
                "final_stage", "K", "rollout_seed")


def records_to_rows(records, *, arrangement: str, run: int, train_seed: int,
                    interface: str | None = None, task_names=None) -> list[dict]:
    """EpisodeRecords -> CSV row dicts (strings and ints). `interface` defaults to the
    records' interface name (config.INTERFACES); `task_names[task_id]` (default: LIBERO's
    instructions, `sim.TASKS[t].language`) fills the `task` column."""
    from stagejax.config import INTERFACES

    if task_names is None:
        from stagejax.sim import TASKS

        task_names = [t.language for t in TASKS]
    name = interface if interface is not None else INTERFACES[records.interface]
    rows = []
    for i in range(len(records)):
        t = int(records.task_id[i])
        rows.append({
            "arrangement": arrangement, "interface": name, "run": int(run),
            "train_seed": int(train_seed), "task_id": t, "task": task_names[t],
            "episode": int(records.episode[i]), "init_state": int(records.init_state[i]),
            "success": int(bool(records.success[i])), "steps": int(records.steps[i]),
            "final_stage": int(records.final_stage[i]), "K": int(records.num_stages[i]),
            "advance_steps": ";".join(str(s) for s in records.advances(i)),
            "rollout_seed": int(records.rollout_seed),
        })
    return rows


def format_rows(rows: Iterable[Mapping]) -> str:
    """CSV text with exactly COLUMNS (a row missing a column or with an extra one is an error)."""
    buf = io.StringIO()
    writer = _csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for n, row in enumerate(rows):
        missing = [c for c in COLUMNS if c not in row]
        extra = [c for c in row if c not in COLUMNS]
        if missing or extra:
            raise InputError(f"CSV row {n}: missing columns {missing}, unknown columns {extra}")
        writer.writerow(row)
    return buf.getvalue()


def write_rows(path, rows: Iterable[Mapping]) -> Path:
    """Write rows atomically (temp file + os.replace)."""
    from stagejax.experiment.artifacts import atomic_write_text

    return atomic_write_text(Path(path), format_rows(rows))


def read_rows(path) -> list[dict]:
    """Rows of an evaluation CSV with ints parsed and `advance_steps` as a list of ints.

    Raises InputError naming the file, line and column on a malformed file."""
    path = Path(path)
    try:
        f = open(path, newline="")
    except OSError as e:
        raise InputError(f"{path}: cannot read evaluation CSV ({e})") from None
    with f:
        reader = _csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != COLUMNS:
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
            rows.append(row)
    return rows


def write_provenance(path, cfg=None, **extra) -> Path:
    """Provenance JSON (config hash, jax/mujoco versions, device, XLA flags) beside a CSV."""
    from stagejax.config import config_hash
    from stagejax.experiment.artifacts import atomic_write_text
    from stagejax.experiment.provenance import provenance

    rec = provenance(config_hash(cfg) if cfg is not None else None, **extra)
    return atomic_write_text(Path(path), json.dumps(rec, indent=2, sort_keys=True, default=str) + "\n")
