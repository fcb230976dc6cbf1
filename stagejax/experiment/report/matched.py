"""The matched budget beside continuation: each continuation interface against Original
trained directly for the same steps (the `matched` arrangement's record), paired by (train
seed, task, episode) over the seeds both arrangements have; report.md's "Continuation against
the matched budget" and `matched_vs_continuation.csv`."""

from __future__ import annotations

import json
from pathlib import Path

from stagejax import interface_registry as registry
from stagejax.config import INTERFACE_LABELS
from stagejax.errors import InputError
from stagejax.experiment import arrangements
from stagejax.experiment.report.loading import Results, load_rows
from stagejax.experiment.report.statistics import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED,
                                                   difference_rows, fmt, mean_std,
                                                   precision_rows)
from stagejax.experiment.report.tables import (PRECISION_HEADER, csv_text, differences_md,
                                               md_table, precision_csv_rows, precision_md,
                                               write_file)

MATCHED = arrangements.get("matched").name  # the registry's record (an error if it is gone)
MATCHED_ORIGINAL = "matched_original"  # the matched arrangement's baseline, beside continuation


def matched_labels() -> dict:
    return {**{i: f"{INTERFACE_LABELS[i]} (continuation)" for i in registry.names()},
            MATCHED_ORIGINAL: f"{INTERFACE_LABELS[registry.baseline()]} (matched budget)"}


def matched_pairs() -> tuple:
    """Each continuation interface against Original trained directly for the same steps: with
    the same interface the difference is the restart (5k + 1k vs 6k at one schedule); with a
    stage interface it is stage information at a matched budget."""
    return tuple((i, MATCHED_ORIGINAL) for i in registry.names())


def matched_results(out_dir) -> Results | None:
    """Continuation's cells and the matched Original in one Results (interface
    MATCHED_ORIGINAL), over the train seeds both have; pairs are (seed, task, episode): the
    same rollout keys and init states. None unless both CSVs exist."""
    out = Path(out_dir)
    cont, matched = out / "continuation" / "episodes.csv", out / MATCHED / "episodes.csv"
    if not (cont.is_file() and matched.is_file()):
        return None
    c_rows = load_rows(cont)
    base = registry.baseline()
    m_rows = [r for r in load_rows(matched) if r["interface"] == base]
    if not m_rows:
        raise InputError(f"{matched}: no {registry.get(base).label} rows")
    common = {r["train_seed"] for r in c_rows} & {r["train_seed"] for r in m_rows}
    if not common:
        raise InputError(f"{cont} and {matched} share no train seed; the matched comparison "
                         "pairs runs by seed")
    rows = [r for r in c_rows if r["train_seed"] in common]
    rows += [{**r, "interface": MATCHED_ORIGINAL} for r in m_rows if r["train_seed"] in common]
    return Results(rows, f"{cont} + {matched}", order=(*registry.names(), MATCHED_ORIGINAL))


def _budget_note(out: Path) -> str:
    """The step budgets of both arrangements, from the matched folder's config.json."""
    path = out / MATCHED / "config.json"
    try:
        train = json.loads(path.read_text())["train"]
        d, c = int(train["direct_steps"]), int(train["continuation_steps"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return ""
    return (f" Continuation: {d} direct Original steps, then {c} with each interface; "
            f"matched: Original for {d + c} steps from the source checkpoint.")


def matched_rows(res: Results, *, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED):
    """(table rows [label, *run rates, mean ± std], differences, precision rows)."""
    table = []
    for i in res.interfaces:
        m, sd = mean_std(res.run_rates(i))
        table.append([matched_labels()[i], *[fmt(x) for x in res.run_rates(i)],
                      f"{fmt(m)} ± {fmt(sd)}"])
    diffs = difference_rows(res, resamples=resamples, seed=seed, pairs=matched_pairs())
    return table, diffs, precision_rows(diffs)


def matched_md(out_dir, *, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED) -> str:
    """The matched budget beside continuation: success per run, the paired differences of
    each continuation interface against the matched Original, and their precision ('' when
    either CSV is missing)."""
    out = Path(out_dir)
    res = matched_results(out)
    if res is None:
        return ""
    table, diffs, prec = matched_rows(res, resamples=resamples, seed=seed)
    runs = [f"Run {j + 1}" for j in range(len(res.seeds))]
    seeds = ", ".join(str(s) for s in res.seeds)
    return (f"Success rate (%); runs = train seeds {seeds} (those of both arrangements).\n"
            f"Same train seeds, so the first direct steps of both Originals see the same "
            f"batches; same rollout keys, so episodes pair across the arrangements."
            f"{_budget_note(out)}\n\n"
            + md_table(["Method", *runs, "Mean ± std"], table)
            + "\nPaired differences against the matched Original (points):\n\n"
            + differences_md(diffs, len(res.seeds), labels=matched_labels())
            + "\n" + precision_md(prec, labels=matched_labels()))


def write_matched(out_dir, dest_dir, **kw) -> dict:
    """`dest_dir/matched_vs_continuation.csv` (the precision rows of matched_pairs(), with the
    per-run differences) when both CSVs exist. Returns {name: path}."""
    res = matched_results(out_dir)
    if res is None:
        return {}
    _, diffs, prec = matched_rows(res, **kw)
    header = [*PRECISION_HEADER, *[f"run_{j + 1}" for j in range(len(res.seeds))]]
    body = [[*row, *[fmt(x) for x in d["per_run"]]]
            for row, d in zip(precision_csv_rows(prec), diffs)]
    name = "matched_vs_continuation.csv"
    return {name: write_file(Path(dest_dir) / name, csv_text(header, body))}
