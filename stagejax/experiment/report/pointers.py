"""The stage pointer in the report: success with the learned pointer beside the oracle's
(from the CSV's pointer column), and the learned pointer against the true stage per task and
interface (from each cell's eval records, `files.RECORDS_FILE`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from stagejax import interface_registry as registry
from stagejax.config import INTERFACE_LABELS, POINTERS
from stagejax.errors import InputError
from stagejax.experiment.files import RECORDS_FILE
from stagejax.experiment.report.statistics import fmt, fmt_signed
from stagejax.experiment.report.tables import md_table


def pointer_source_rows(rows: list[dict]) -> list[list] | None:
    """Learned beside oracle pointer, per interface, pooled over runs and tasks: [interface,
    learned k, n, rate %, oracle k, n, rate %, oracle − learned (points)]. The interfaces see
    the same k from either source, so the difference is what the learned pointer's tracking
    errors cost. None unless the rows hold both sources (`rollout.pointer`)."""
    pointers = {r.get("pointer") or "learned" for r in rows}
    if pointers != set(POINTERS):
        return None
    out = []
    for i in registry.names():
        counts = {}
        for p in POINTERS:
            vals = [r["success"] for r in rows
                    if r["interface"] == i and (r.get("pointer") or "learned") == p]
            counts[p] = (int(sum(vals)), len(vals))
        if not any(n for _, n in counts.values()):
            continue
        rates = {p: 100.0 * k / n if n else math.nan for p, (k, n) in counts.items()}
        out.append([i, *counts["learned"], fmt(rates["learned"]), *counts["oracle"],
                    fmt(rates["oracle"]), fmt_signed(rates["oracle"] - rates["learned"])])
    return out


def pointer_source_md(table: list[list]) -> str:
    return ("Success with the learned pointer (the progress model) and with the oracle pointer "
            "(the simulator's stage predicates, `--pointer oracle`), pooled over runs and "
            "tasks. The interfaces see the same k from either source, so oracle − learned "
            "is the cost of the learned pointer's tracking errors.\n\n"
            + md_table(["Method", "Learned k/n", "Learned %", "Oracle k/n", "Oracle %",
                        "Oracle − learned"],
                       [[INTERFACE_LABELS[r[0]], f"{r[1]}/{r[2]}", r[3], f"{r[4]}/{r[5]}", r[6],
                         r[7]] for r in table]))


def load_pointer_records(arrangement_dir) -> list[tuple[str, dict]]:
    """(interface, arrays) of every learned-pointer cell's `<dir>/<seed>/<interface>/eval/
    records.npz` that carries the true stage (records made before it carry none: skipped)."""
    out = []
    for path in sorted(Path(arrangement_dir).glob(f"*/*/eval/{RECORDS_FILE}")):
        interface = path.parent.parent.name
        if interface not in registry.names():
            continue
        try:
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: unreadable records ({e})") from None
        if str(arrays.get("pointer", "learned")) != "learned" or "true_stage" not in arrays:
            continue
        if (np.asarray(arrays["true_stage"]) < 0).all():
            continue
        out.append((interface, arrays))
    return out


def pointer_diagnostics_rows(records) -> list[list]:
    """Per (task, interface) over learned-pointer episodes (pooled over runs): [task_id,
    interface, episodes, requests, requests with pointer == true stage, that fraction,
    learned advances, advances the oracle also made, mean lag (control steps), premature
    advances, oracle advances the pointer missed].

    records: (interface, arrays) pairs with task_id [N], stage and true_stage [N, R] (0 where
    the episode had ended, -1 where not recorded), advance_steps and true_advance_steps
    [N, K_MAX - 1] (-1 padded). A request counts where both stages are >= 1. Advance j (into
    stage j + 2) of the pointer at step a and of the oracle at step o: its lag is a − o
    (positive: later than the truth); it is premature when the oracle had not made it by a
    (o < 0 or o > a): the pointer ahead of the true stage."""
    acc: dict = {}
    for interface, rec in records:
        task = np.asarray(rec["task_id"])
        stage, true = np.asarray(rec["stage"]), np.asarray(rec["true_stage"])
        adv, tadv = np.asarray(rec["advance_steps"]), np.asarray(rec["true_advance_steps"])
        for e in range(task.shape[0]):
            if (true[e] < 0).all():
                continue
            a = acc.setdefault((int(task[e]), interface), {
                "episodes": 0, "requests": 0, "match": 0, "advances": 0, "lags": [],
                "premature": 0, "missed": 0})
            live = (stage[e] >= 1) & (true[e] >= 1)
            a["episodes"] += 1
            a["requests"] += int(live.sum())
            a["match"] += int((live & (stage[e] == true[e])).sum())
            for j in range(adv.shape[1]):
                s, o = int(adv[e, j]), int(tadv[e, j])
                if s >= 0:
                    a["advances"] += 1
                    if o >= 0:
                        a["lags"].append(s - o)
                    if o < 0 or o > s:
                        a["premature"] += 1
                elif o >= 0:
                    a["missed"] += 1
    order = {i: n for n, i in enumerate(registry.names())}
    out = []
    for (t, i), a in sorted(acc.items(), key=lambda kv: (kv[0][0], order[kv[0][1]])):
        frac = a["match"] / a["requests"] if a["requests"] else math.nan
        lag = float(np.mean(a["lags"])) if a["lags"] else math.nan
        out.append([t, i, a["episodes"], a["requests"], a["match"], fmt(frac, 3),
                    a["advances"], len(a["lags"]), fmt(lag, 1), a["premature"], a["missed"]])
    return out


POINTER_DIAGNOSTICS_HEADER = ["task_id", "interface", "episodes", "requests", "matching",
                              "match_fraction", "advances", "paired_advances", "mean_lag_steps",
                              "premature", "missed"]


def pointer_diagnostics_md(table: list[list], task_names: dict) -> str:
    return ("The learned pointer against the true stage (the oracle's k, computed alongside "
            "and never fed to the policy), per task and interface, pooled over runs. Match: "
            "the fraction of requests where the pointer equals the true stage. Lag: mean of "
            "(pointer's advance step − oracle's advance step) in control steps, over advances "
            "both made (positive: late). Premature: advances made before the oracle's (the "
            "pointer ahead of the truth). Missed: oracle advances the pointer never made.\n\n"
            + md_table(["Task", "Method", "Match", "Lag (steps)", "Premature / advances",
                        "Missed"],
                       [[f"{r[0]}: {task_names.get(r[0], '')}", INTERFACE_LABELS[r[1]],
                         f"{r[5]} ({r[4]}/{r[3]})", f"{r[8]} (n={r[7]})", f"{r[9]}/{r[6]}",
                         r[10]] for r in table]))
