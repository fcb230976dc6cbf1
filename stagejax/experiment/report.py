"""Tables of the study from the evaluation CSVs alone (no checkpoints, no JAX).

`build(arrangement_dir)` reads `<dir>/episodes.csv` and writes, beside it:
  table.md / table.csv   the study's table: one row per interface (Original, TaskCtx, Ordinal
                         Stage-State: `interface_registry` order);
                         columns Run 1..R (runs ordered by train seed), Mean ± std (sample
                         std, ddof 1) of the success rate in percent, 2 decimals. The episode
                         count of each cell is the number of CSV rows, as in the study.
  report.md              that table, the study's published table, the paired differences
                         per run with a paired bootstrap and a paired t 95% interval, how
                         many runs have A > B beside the study's own count (from its
                         published per-run values), which orderings agree
                         with the study's (sign of each difference, and whether each of our
                         intervals excludes zero), k/n with Wilson 95%
                         intervals per cell, and the per-task success table
  per_task.csv, cells.csv, differences.csv   the same numbers as CSV
  (report.md's header and table.md's note name the stage annotation the run used, from
  `<dir>/annotation_set.json`, which the runner writes beside episodes.csv)
  failing_terms.csv      per task, the combinations of LIBERO goal terms that did not hold
                         at the end of failed episodes, counted per interface (report.md's
                         "Goal terms that failed" table; from the CSV's goal_terms column)
  pointer_source.csv     when the CSV holds both pointer sources (its `pointer` column:
                         learned, oracle): success per interface with each, and oracle −
                         learned (the cost of tracking errors). The study's tables use the
                         learned pointer's rows.
  pointer_diagnostics.csv  per task and interface, the learned pointer against the true
                         stage (from each cell's eval/records.npz): match fraction, mean
                         advance lag, premature and missed advances
  per_task.png           per-task success by interface (pooled over runs, Wilson bars)
  pointer.png            the stage pointer over time for a few episodes against the
                         annotated stage boundaries of a demonstration
                         (`<dir>/../demos/annotations.json`, if present)
  precision.csv          per interface pair: the mean paired difference, its paired
                         bootstrap 95% interval and half-width, the sample std (SD) of the
                         per-run differences, and the paired seeds a ±3-point 95% interval
                         needs, n = ceil((1.96 SD / 3)^2) (normal approximation, at least 2;
                         report.md's "Precision of the paired differences"), then the paired
                         t interval and its half-width (t_low, t_high, t_half_width)
  matched_vs_continuation.csv   (continuation/ and matched/, when both CSVs exist) each
                         continuation interface minus the matched arrangement's Original
                         (Original trained directly for the same steps), paired by (train
                         seed, task, episode) over the seeds both have; report.md's
                         "Continuation against the matched budget"
`build_report(out_dir)` does that for `out_dir/direct`, `out_dir/continuation` and
`out_dir/matched` and writes `out_dir/README_tables.md` = `readme_block(out_dir)`, the
README's results section.

Paired bootstrap (documented, seeded): episodes are paired across interfaces by
(run, task_id, episode) -- the same init state and rollout key. One resample draws R runs with
replacement from the R runs, and for each drawn run resamples its paired episodes with
replacement *within each task* (keeping the 10-task mix); the statistic is the mean over the
drawn runs of the difference in success rate (percentage points). 10,000 resamples from
`numpy.random.default_rng(seed)` (seed 0); the interval is the 2.5 / 97.5 percentiles.
Only (task, episode) pairs present for both interfaces in every run enter the bootstrap.
With R = 3 runs the run level of that resampling has 10 distinct draws, so the report also
gives the paired t interval over the R per-run differences (df = R - 1; `stats.paired_t_interval`),
which assumes they are normal but does not pretend three runs say more than they do.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from stagejax import interface_registry as registry
from stagejax._host import atomic_write_bytes
from stagejax.config import INTERFACE_LABELS, PRESET_ABOUT  # labels: the registry's (live)
from stagejax.errors import InputError
from stagejax.experiment import plots as plots_mod  # matplotlib loads only when a figure is drawn
from stagejax.experiment import source_quality
from stagejax.experiment.stats import (  # noqa: F401 (report.wilson_interval)
    Z95, paired_t_interval, student_t_quantile, wilson_interval)

ARRANGEMENTS = ("direct", "continuation")
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
# The pairs (A, B) whose difference A - B is reported are `interface_registry.pairs()`: each
# interface against every earlier one, for the study's three its discussion order.

# The study's published tables (paper, Tables 2 and 3), verbatim. The published std of
# direct TaskCtx (6.32) comes from unrounded per-run rates; from the rounded ones it is 6.33.
# Only the study's three interfaces are in it: any other is left out of the comparisons with it.
PUBLISHED = {
    "direct": {
        "original": ((64.80, 58.96, 48.60), "57.45", "8.20"),
        "taskctx": ((44.62, 49.00, 57.09), "50.24", "6.32"),
        "stage_state": ((45.80, 62.08, 55.20), "54.36", "8.17"),
    },
    "continuation": {
        "original": ((47.60, 52.00, 47.60), "49.07", "2.54"),
        "taskctx": ((53.89, 49.20, 46.91), "50.00", "3.56"),
        "stage_state": ((57.57, 54.69, 49.00), "53.75", "4.36"),
    },
}
README_BEGIN = "<!-- stagejax-results:begin (generated by `python -m stagejax.run report`) -->"
README_END = "<!-- stagejax-results:end -->"


# ----------------------------------------------------------------------------- statistics


def mean_std(values) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; nan for fewer than two values)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan


def fmt(x: float, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    text = f"{x:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text  # no "-0.00"


def fmt_signed(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x + 0.0:+.2f}".replace("-0.00", "+0.00")


# ----------------------------------------------------------------------------- loading


POINTER_SOURCES = ("learned", "oracle")  # the CSV's pointer column (rollout.pointer)


def load_rows(csv_path, *, all_pointers: bool = False) -> list[dict]:
    """Rows of an evaluation CSV. A CSV may hold both pointer sources (the runner assembles
    the oracle's cells beside the learned ones): the study's tables then use the learned
    pointer's rows (the oracle's alone if there are no others); `all_pointers` keeps all."""
    from stagejax.rollout.csv import read_rows  # the CSV module imports no JAX

    rows = read_rows(csv_path)
    if not rows:
        raise InputError(f"{csv_path}: no episode rows")
    known = registry.names()
    bad = sorted({r["interface"] for r in rows} - set(known))
    if bad:
        raise InputError(f"{csv_path}: unknown interface(s) {bad}; expected {list(known)}")
    if not all_pointers:
        present = [p for p in POINTER_SOURCES if any((r.get("pointer") or "learned") == p
                                                     for r in rows)]
        rows = [r for r in rows if (r.get("pointer") or "learned") == present[0]]
    return rows


class Results:
    """Success indicators of one arrangement, indexed by (interface, train_seed, task, episode)."""

    def __init__(self, rows: list[dict], source: str = "<rows>", order=None):
        self.source = source
        arr = sorted({r["arrangement"] for r in rows})
        self.arrangement = arr[0] if len(arr) == 1 else "+".join(arr)
        # `order`: the interfaces kept, in table order (a comparison across arrangements
        # names its own, e.g. MATCHED_ORIGINAL); default: the registry's
        order = registry.names() if order is None else order
        self.interfaces = [i for i in order if any(r["interface"] == i for r in rows)]
        self.seeds = sorted({r["train_seed"] for r in rows})
        self.tasks = sorted({r["task_id"] for r in rows})
        self.task_names = {r["task_id"]: r["task"] for r in rows}
        self.cells: dict = {}  # (interface, seed) -> {(task, episode): success}
        for r in rows:
            cell = self.cells.setdefault((r["interface"], r["train_seed"]), {})
            key = (r["task_id"], r["episode"])
            if key in cell:
                raise InputError(f"{source}: duplicate row for interface {r['interface']}, train "
                                 f"seed {r['train_seed']}, task {key[0]}, episode {key[1]}")
            cell[key] = int(r["success"])

    def counts(self, interface, seed, task=None) -> tuple[int, int]:
        cell = self.cells.get((interface, seed), {})
        vals = [s for (t, _), s in cell.items() if task is None or t == task]
        return int(sum(vals)), len(vals)

    def rate(self, interface, seed, task=None) -> float:
        k, n = self.counts(interface, seed, task)
        return 100.0 * k / n if n else math.nan

    def run_rates(self, interface) -> list[float]:
        return [self.rate(interface, s) for s in self.seeds]

    def paired_keys(self, a, b) -> list:
        """(task, episode) pairs present for both interfaces in every run, sorted."""
        sets = [set(self.cells.get((i, s), {})) for s in self.seeds for i in (a, b)]
        return sorted(set.intersection(*sets)) if sets else []


# ----------------------------------------------------------------------------- bootstrap


def paired_bootstrap(results: Results, a: str, b: str, *, resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> dict:
    """Paired bootstrap of the mean (over runs) difference in success rate A - B, in points.

    See the module docstring for the resampling scheme. Returns dict(mean, low, high, n_pairs,
    resamples, seed)."""
    keys = results.paired_keys(a, b)
    if not keys or a not in results.interfaces or b not in results.interfaces:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n_pairs": 0,
                "resamples": resamples, "seed": seed}
    # D[r, j] = success_A - success_B of paired episode j in run r.
    d = np.array([[results.cells[(a, s)][k] - results.cells[(b, s)][k] for k in keys]
                  for s in results.seeds], np.float64)
    tasks = np.array([t for t, _ in keys])
    strata = [np.flatnonzero(tasks == t) for t in np.unique(tasks)]
    n_runs, n_eps = d.shape
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples, np.float64)
    chunk = max(1, min(resamples, 2_000_000 // max(1, n_runs * n_eps)))
    for lo in range(0, resamples, chunk):
        m = min(chunk, resamples - lo)
        runs = rng.integers(0, n_runs, size=(m, n_runs))  # drawn runs per resample slot
        total = np.zeros((m, n_runs))
        for idx in strata:  # resample episodes within each task
            pick = idx[rng.integers(0, len(idx), size=(m, n_runs, len(idx)))]
            total += d[runs[..., None], pick].sum(-1)
        stats[lo:lo + m] = (100.0 * total / n_eps).mean(-1)
    low, high = np.percentile(stats, [2.5, 97.5])
    point = float(100.0 * d.mean(1).mean())
    return {"mean": point, "low": float(low), "high": float(high), "n_pairs": len(keys),
            "resamples": resamples, "seed": seed}


# ----------------------------------------------------------------------------- tables


def _md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _csv_text(header, rows) -> str:
    import csv

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def main_table(res: Results) -> tuple[list[str], list[list[str]], list[list]]:
    """(header, markdown rows, csv rows) of the study's table. Best mean in bold."""
    runs = [f"Run {i + 1}" for i in range(len(res.seeds))]
    header = ["Method", *runs, "Mean ± std"]
    means = {i: mean_std(res.run_rates(i)) for i in res.interfaces}
    finite = [m for m, _ in means.values() if math.isfinite(m)]
    best = max(finite) if finite else None
    md, rows = [], []
    for i in res.interfaces:
        rates = res.run_rates(i)
        m, s = means[i]
        cell = f"{fmt(m)} ± {fmt(s)}"
        if best is not None and len(res.interfaces) > 1 and fmt(m) == fmt(best):
            cell = f"**{cell}**"
        md.append([INTERFACE_LABELS[i], *[fmt(r) for r in rates], cell])
        ns = [res.counts(i, s)[1] for s in res.seeds]
        rows.append([INTERFACE_LABELS[i], i, *[fmt(r) for r in rates], fmt(m), fmt(s),
                     ";".join(str(n) for n in ns)])
    csv_header = ["method", "interface", *[f"run_{j + 1}" for j in range(len(res.seeds))],
                  "mean", "std", "episodes"]
    return header, md, [csv_header, *rows]


def episodes_note(res: Results) -> str:
    ns = sorted({res.counts(i, s)[1] for i in res.interfaces for s in res.seeds})
    seeds = ", ".join(str(s) for s in res.seeds)
    count = str(ns[0]) if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
    return (f"Success rate (%) of the {res.arrangement} arrangement; {count} episodes per cell "
            f"(CSV rows); runs = train seeds {seeds}; mean ± sample std (ddof 1) over runs.")


# Issue 15's range for Original's direct mean, per preset: for `paper`, high enough that the
# interfaces can differ (the study's is 57.45%) and low enough that they are not all at the
# ceiling, with no task at 0%; for the laptop-sized `cpu` preset, at least 20%. `smoke`
# trains a few steps: no target.
LEARNING_TARGETS = {"paper": (40.0, 90.0), "cpu": (20.0, 100.0)}


def learning_target_note(res: Results, preset: str | None = "paper") -> str:
    """One line: is Original's direct mean where interfaces can be compared? ('' without a
    target for the preset; a run that does not record its preset is held to `paper`'s)."""
    target = LEARNING_TARGETS.get(preset or "paper")
    if target is None or "original" not in res.interfaces or not res.seeds:
        return ""
    lo, hi = target
    mean = float(np.mean(res.run_rates("original")))
    zero = [t for t in res.tasks
            if sum(res.counts("original", s, t)[0] for s in res.seeds) == 0]
    ok = lo <= mean <= hi and not zero
    why = []
    if not lo <= mean <= hi:
        why.append(f"the mean is {'below' if mean < lo else 'above'} that range")
    if zero:
        why.append(f"task id(s) {', '.join(str(t) for t in zero)} never succeed")
    span = f"at least {lo:.0f}%" if hi >= 100 else f"{lo:.0f}-{hi:.0f}%"
    return (f"**Learning target {'met' if ok else 'not met'}:** Original's direct mean is "
            f"{mean:.1f}% (target for preset `{preset or 'paper'}`: {span} with no task at 0%; "
            f"the study: 57.45%)"
            + ("." if ok else f": {'; '.join(why)}. Differences between interfaces at this "
               "level say little."))


def _preset_name(arrangement_dir) -> str | None:
    info = _optional_json(Path(arrangement_dir) / "config.json")
    return info.get("name") if isinstance(info, dict) else None


def source_quality_md(run_dir) -> str:
    """The source checkpoint's own check (OUT/pretrain/quality), '' when absent."""
    result = source_quality.load(Path(run_dir) / "pretrain" / "quality" / source_quality.FILE)
    return source_quality.markdown(result) if result else ""


def published_table(arrangement: str) -> str:
    pub = PUBLISHED[arrangement]
    best = max(float(v[1]) for v in pub.values())
    rows = []
    for i in [i for i in registry.names() if i in pub]:
        runs, m, s = pub[i]
        cell = f"{m} ± {s}"
        rows.append([INTERFACE_LABELS[i], *[f"{r:.2f}" for r in runs],
                     f"**{cell}**" if float(m) == best else cell])
    return _md_table(["Method", "Run 1", "Run 2", "Run 3", "Mean ± std"], rows)


def study_wins(arrangement: str) -> dict:
    """{(a, b): (runs with A > B, runs)} of the study, from its published per-run values
    (paired by run number, as its tables are); {} for an arrangement it did not have."""
    pub = PUBLISHED.get(arrangement, {})
    out = {}
    for a, b in registry.pairs():
        if a in pub and b in pub:
            runs = list(zip(pub[a][0], pub[b][0]))
            out[(a, b)] = (sum(1 for x, y in runs if x > y), len(runs))
    return out


def difference_rows(res: Results, *, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED,
                    pairs=None):
    """Paired differences A - B for `pairs` (default: `interface_registry.pairs()`) whose
    interfaces both have rows: per run, their mean, the paired bootstrap interval, the paired
    t interval over runs (t_low, t_high; df = runs - 1) and the runs with A > B."""
    out = []
    for a, b in registry.pairs() if pairs is None else pairs:
        if a not in res.interfaces or b not in res.interfaces:
            continue
        per_run = [res.rate(a, s) - res.rate(b, s) for s in res.seeds]
        boot = paired_bootstrap(res, a, b, resamples=resamples, seed=seed)
        wins = sum(1 for d in per_run if d > 0)
        t_low, t_high = paired_t_interval(per_run)
        out.append({"a": a, "b": b, "per_run": per_run, "mean": float(np.mean(per_run)),
                    "wins": wins, "runs": len(per_run), "t_low": t_low, "t_high": t_high,
                    **{f"boot_{k}": v for k, v in boot.items()}})
    return out


def _interval(low, high) -> str:
    return f"[{fmt_signed(low)}, {fmt_signed(high)}]"


def t_label(n_runs: int) -> str:
    return f"Paired t 95% CI (df {n_runs - 1})"


def differences_md(diffs, n_runs: int, labels=INTERFACE_LABELS, study: dict | None = None) -> str:
    """The differences table; `study` (`study_wins`) adds the study's own runs with A > B."""
    header = ["Difference (points)", *[f"Run {j + 1}" for j in range(n_runs)], "Mean",
              "Paired bootstrap 95% CI", t_label(n_runs), "Runs A > B",
              *(["Study: runs A > B"] if study else [])]
    rows = []
    for d in diffs:
        row = [f"{labels[d['a']]} − {labels[d['b']]}",
               *[fmt_signed(x) for x in d["per_run"]], fmt_signed(d["mean"]),
               _interval(d["boot_low"], d["boot_high"]), _interval(d["t_low"], d["t_high"]),
               f"{d['wins']}/{d['runs']}"]
        if study:
            won = study.get((d["a"], d["b"]))
            row.append("n/a" if won is None else f"{won[0]}/{won[1]}")
        rows.append(row)
    return _md_table(header, rows)


DIFFERENCES_NOTE = (
    "Paired bootstrap: runs resampled with replacement, then episodes within each task "
    "(pairs = same run, task and episode); with 3 runs its run level has little support. "
    "Paired t: mean ± t(0.975, R − 1) · SD / √R over the R per-run differences (t = "
    f"{student_t_quantile(0.975, 2):.2f} for R = 3), assuming they are normal. Study: its "
    "runs with A > B, from its published per-run values.")


def published_means(arrangement: str) -> dict:
    """The study's mean success rate (%) per interface, from its published table."""
    return {i: float(v[1]) for i, v in PUBLISHED[arrangement].items()}


def _ranking(means: dict) -> str:
    """'A > B > C' by mean, '=' where the two-decimal values tie (the tables' precision)."""
    known = registry.names()
    order = sorted(means, key=lambda i: (-means[i], known.index(i)))
    text = INTERFACE_LABELS[order[0]]
    for prev, cur in zip(order, order[1:]):
        text += (" = " if fmt(means[prev]) == fmt(means[cur]) else " > ") + INTERFACE_LABELS[cur]
    return text


def _excludes_zero(lo, hi) -> bool:
    return math.isfinite(lo) and math.isfinite(hi) and (lo > 0 or hi < 0)


def agreement_rows(arrangement: str, diffs) -> list[dict]:
    """Per interface pair: the study's difference of means against ours, whether the signs
    agree, and whether our paired bootstrap interval excludes zero (the ordering is then
    resolved by our data, not only by its point estimate). Pairs with an interface the study
    did not have are left out."""
    pub = published_means(arrangement)
    out = []
    for d in diffs:
        if d["a"] not in pub or d["b"] not in pub:
            continue
        study = pub[d["a"]] - pub[d["b"]]
        ours = d["mean"]
        if not math.isfinite(ours):
            verdict = "n/a"
        elif fmt(ours) == fmt(0.0):
            verdict = "no difference in ours"
        elif (ours > 0) == (study > 0):
            verdict = "agrees"
        else:
            verdict = "disagrees"
        out.append({"a": d["a"], "b": d["b"], "study": study, "ours": ours, "verdict": verdict,
                    "ci_excludes_zero": _excludes_zero(d["boot_low"], d["boot_high"]),
                    "t_excludes_zero": _excludes_zero(d.get("t_low", math.nan),
                                                      d.get("t_high", math.nan))})
    return out


def agreement_md(arrangement: str, res: Results, diffs) -> str:
    """Plain statement of which orderings agree with the study's (README and report.md)."""
    if arrangement not in PUBLISHED:
        return ""
    ours = {i: mean_std(res.run_rates(i))[0] for i in res.interfaces}
    pub = {i: m for i, m in published_means(arrangement).items() if i in res.interfaces}
    rows = agreement_rows(arrangement, diffs)
    lines = [f"Ranking by mean: the study {_ranking(pub)}; ours {_ranking(ours)}.\n\n",
             _md_table(["Difference (points)", "Study", "Ours", "Sign vs the study",
                        "Our bootstrap 95% CI excludes 0", "Our t 95% CI excludes 0"],
                       [[f"{INTERFACE_LABELS[r['a']]} − {INTERFACE_LABELS[r['b']]}",
                         fmt_signed(r["study"]), fmt_signed(r["ours"]), r["verdict"],
                         "yes" if r["ci_excludes_zero"] else "no",
                         "yes" if r["t_excludes_zero"] else "no"] for r in rows])]
    agree = [r for r in rows if r["verdict"] == "agrees"]
    lines.append(f"\n{len(agree)} of {len(rows)} orderings have the study's sign; "
                 f"{sum(r['ci_excludes_zero'] for r in agree)} of those are resolved by our "
                 f"bootstrap interval, {sum(r['t_excludes_zero'] for r in agree)} by our paired "
                 "t interval.\n")
    return "".join(lines)


def cells_rows(res: Results):
    rows = []
    for i in res.interfaces:
        for j, s in enumerate(res.seeds):
            k, n = res.counts(i, s)
            lo, hi = wilson_interval(k, n)
            rows.append([INTERFACE_LABELS[i], i, j + 1, s, k, n, fmt(100 * k / n if n else math.nan),
                         fmt(100 * lo), fmt(100 * hi)])
    return rows


def per_task_rows(res: Results):
    rows = []
    for t in res.tasks:
        row = [t, res.task_names.get(t, "")]
        for i in res.interfaces:
            k = sum(res.counts(i, s, t)[0] for s in res.seeds)
            n = sum(res.counts(i, s, t)[1] for s in res.seeds)
            row += [k, n, fmt(100 * k / n if n else math.nan)]
        rows.append(row)
    return rows


NOT_RECORDED = "(not recorded)"


def failing_terms_rows(rows: list[dict]) -> list[list] | None:
    """Per task and combination of goal terms that did not hold at the end of a failed
    episode: [task_id, task, failed terms (';'-joined, goal order), interface, episodes ending
    so (pooled over runs), episodes of the task]. One row per (task, combination, interface),
    tasks in order, combinations by number of terms, then goal order. None when the CSV
    predates the goal_terms column; failures without terms count as NOT_RECORDED."""
    if rows and all(r.get("goal_terms") is None for r in rows):
        return None
    order: dict[int, list[str]] = {}  # task -> its goal terms in goal order
    for r in rows:
        order.setdefault(r["task_id"], [])
        for name in r.get("goal_terms") or {}:
            if name not in order[r["task_id"]]:
                order[r["task_id"]].append(name)
    total: dict = {}  # (task, interface) -> episodes
    count: dict = {}  # (task, combination, interface) -> failed episodes ending so
    for r in rows:
        t, i = r["task_id"], r["interface"]
        total[(t, i)] = total.get((t, i), 0) + 1
        if r["success"]:
            continue
        combo = tuple(r["failed_terms"] or ()) or (NOT_RECORDED,)
        count[(t, combo, i)] = count.get((t, combo, i), 0) + 1
    names = {r["task_id"]: r["task"] for r in rows}
    interfaces = [i for i in registry.names() if any(r["interface"] == i for r in rows)]

    def rank(t, combo):
        pos = [order[t].index(n) if n in order[t] else len(order[t]) for n in combo]
        return len(combo), pos

    out = []
    for t in sorted(order):
        combos = sorted({c for (tt, c, _) in count if tt == t}, key=lambda c: rank(t, c))
        for combo in combos:
            for i in interfaces:
                out.append([t, names[t], ";".join(combo), i, count.get((t, combo, i), 0),
                            total.get((t, i), 0)])
    return out


def failing_terms_md(rows: list[dict]) -> str:
    """report.md's table of the goal terms that failed, per task (pooled over runs)."""
    table = failing_terms_rows(rows)
    if table is None:
        return ("Not recorded: this `episodes.csv` predates the `goal_terms` column (re-run "
                "the evaluation to fill it).\n")
    if not table:
        return "No failed episodes.\n"
    interfaces = [i for i in registry.names() if any(r[3] == i for r in table)]
    cells: dict = {}
    for t, name, combo, i, k, n in table:
        cells.setdefault((t, name, combo), {})[i] = f"{k}/{n}"
    md = [[f"{t}: {name}", " + ".join(f"`{c}`" for c in combo.split(";")) if combo != NOT_RECORDED
           else combo, *[v.get(i, "0/0") for i in interfaces]]
          for (t, name, combo), v in cells.items()]
    return ("Failed episodes by the LIBERO goal terms that did not hold at their last step "
            "(pooled over runs): each cell is the interface's episodes of the task that ended "
            "with exactly those terms unmet, of all its episodes of the task.\n\n"
            + _md_table(["Task", "Terms not holding", *[INTERFACE_LABELS[i] for i in interfaces]],
                        md))


# ----------------------------------------------------------------------------- precision

HALF_WIDTH_GOAL = 3.0  # points: the target half-width of a paired difference's 95% interval


def seeds_needed(sd: float, half_width: float = HALF_WIDTH_GOAL, z: float = Z95) -> int | None:
    """Paired seeds (runs) whose mean difference has a 95% interval of +-`half_width` points
    when the per-run paired differences spread with sample std `sd`: the normal
    approximation z * sd / sqrt(n) <= half_width, so n = ceil((1.96 * sd / half_width)^2),
    at least 2 (a spread needs two runs). None without a finite sd (fewer than two runs).
    The study's direct Stage-State - Original (-19.0, +3.12, +6.6; sd 13.9) needs 83."""
    if sd is None or not math.isfinite(sd):
        return None
    return max(2, math.ceil((z * sd / half_width) ** 2 - 1e-9))  # (no ceil(9.000000001) = 10)


def precision_rows(diffs) -> list[dict]:
    """Per difference (`difference_rows`): mean, paired bootstrap interval and its half-width,
    the sample std of the per-run differences, the normal half-width z * sd / sqrt(R) of
    the R runs, and the runs a +-HALF_WIDTH_GOAL-point interval needs (`seeds_needed`)."""
    out = []
    for d in diffs:
        _, sd = mean_std(d["per_run"])
        n = len(d["per_run"])
        out.append({"a": d["a"], "b": d["b"], "runs": n, "mean": d["mean"],
                    "boot_low": d["boot_low"], "boot_high": d["boot_high"],
                    "boot_half_width": (d["boot_high"] - d["boot_low"]) / 2, "sd": sd,
                    "normal_half_width": Z95 * sd / math.sqrt(n) if n else math.nan,
                    "seeds_needed": seeds_needed(sd), "t_low": d["t_low"], "t_high": d["t_high"],
                    "t_half_width": (d["t_high"] - d["t_low"]) / 2})
    return out


PRECISION_HEADER = ["a", "b", "runs", "mean", "boot_low", "boot_high", "boot_half_width",
                    "sd_runs", "normal_half_width", f"seeds_for_pm{HALF_WIDTH_GOAL:g}",
                    "t_low", "t_high", "t_half_width"]


def precision_csv_rows(rows) -> list[list]:
    return [[r["a"], r["b"], r["runs"], fmt(r["mean"]), fmt(r["boot_low"]), fmt(r["boot_high"]),
             fmt(r["boot_half_width"]), fmt(r["sd"]), fmt(r["normal_half_width"]),
             "" if r["seeds_needed"] is None else r["seeds_needed"], fmt(r["t_low"]),
             fmt(r["t_high"]), fmt(r["t_half_width"])] for r in rows]


def precision_md(rows, labels=INTERFACE_LABELS) -> str:
    goal = f"{HALF_WIDTH_GOAL:g}"
    n_runs = {r["runs"] for r in rows}
    t_head = t_label(n_runs.pop()) if len(n_runs) == 1 else "Paired t 95% CI (df R − 1)"
    header = ["Difference (points)", "Runs", "Mean", "Paired bootstrap 95% CI", "Half-width",
              t_head, "Half-width (t)", "SD over runs", f"Runs for ±{goal}"]
    body = [[f"{labels[r['a']]} − {labels[r['b']]}", r["runs"], fmt_signed(r["mean"]),
             _interval(r["boot_low"], r["boot_high"]), fmt(r["boot_half_width"]),
             _interval(r["t_low"], r["t_high"]), fmt(r["t_half_width"]), fmt(r["sd"]),
             "n/a" if r["seeds_needed"] is None else r["seeds_needed"]] for r in rows]
    return (f"Half-width: half the paired bootstrap 95% interval; (t): half the paired t "
            f"interval, t(0.975, R − 1) · SD / √R. Runs for ±{goal}: paired "
            f"seeds whose spread (the sample std of the per-run differences, SD) gives a "
            f"95% interval of ±{goal} points, n = ceil((1.96 · SD / {goal})²) (normal "
            "approximation, at least 2).\n\n" + _md_table(header, body))


# ----------------------------------------------------------------------------- matched budget

MATCHED = "matched"
MATCHED_ORIGINAL = "matched_original"  # the matched arrangement's Original, beside continuation


def matched_labels() -> dict:
    return {**{i: f"{INTERFACE_LABELS[i]} (continuation)" for i in registry.names()},
            MATCHED_ORIGINAL: "Original (matched budget)"}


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
    m_rows = [r for r in load_rows(matched) if r["interface"] == "original"]
    if not m_rows:
        raise InputError(f"{matched}: no Original rows")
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
            + _md_table(["Method", *runs, "Mean ± std"], table)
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
    return {name: _write(Path(dest_dir) / name, _csv_text(header, body))}


# ----------------------------------------------------------------------------- pointer source


def pointer_source_rows(rows: list[dict]) -> list[list] | None:
    """Learned beside oracle pointer, per interface, pooled over runs and tasks: [interface,
    learned k, n, rate %, oracle k, n, rate %, oracle − learned (points)]. The interfaces see
    the same k from either source, so the difference is what the learned pointer's tracking
    errors cost. None unless the rows hold both sources (`rollout.pointer`)."""
    pointers = {r.get("pointer") or "learned" for r in rows}
    if pointers != set(POINTER_SOURCES):
        return None
    out = []
    for i in registry.names():
        counts = {}
        for p in POINTER_SOURCES:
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
            + _md_table(["Method", "Learned k/n", "Learned %", "Oracle k/n", "Oracle %",
                         "Oracle − learned"],
                        [[INTERFACE_LABELS[r[0]], f"{r[1]}/{r[2]}", r[3], f"{r[4]}/{r[5]}", r[6],
                          r[7]] for r in table]))


# ----------------------------------------------------------------------------- pointer diagnostics

POINTER_RECORDS = "records.npz"  # the runner's EpisodeRecords beside each cell's episodes.csv


def load_pointer_records(arrangement_dir) -> list[tuple[str, dict]]:
    """(interface, arrays) of every learned-pointer cell's `<dir>/<seed>/<interface>/eval/
    records.npz` that carries the true stage (records made before it carry none: skipped)."""
    out = []
    for path in sorted(Path(arrangement_dir).glob(f"*/*/eval/{POINTER_RECORDS}")):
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
            + _md_table(["Task", "Method", "Match", "Lag (steps)", "Premature / advances",
                         "Missed"],
                        [[f"{r[0]}: {task_names.get(r[0], '')}", INTERFACE_LABELS[r[1]],
                          f"{r[5]} ({r[4]}/{r[3]})", f"{r[8]} (n={r[7]})", f"{r[9]}/{r[6]}",
                          r[10]] for r in table]))


# ----------------------------------------------------------------------------- building


def _write(path: Path, text: str | bytes) -> Path:
    return atomic_write_bytes(path, text.encode() if isinstance(text, str) else text)


ANNOTATION_INFO = "annotation_set.json"  # the runner writes it beside episodes.csv


def _optional_json(path: Path):
    """The JSON in `path`, None if there is no such file; bad JSON names the file."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None


def annotation_note(arrangement_dir) -> str:
    """One sentence naming the stage annotation the run used, from
    `<dir>/annotation_set.json` ('' when the folder does not record it)."""
    path = Path(arrangement_dir) / ANNOTATION_INFO
    info = _optional_json(path)
    if info is None:
        return ""
    if not isinstance(info, dict) or not (info.get("set") or info.get("file")):
        raise InputError(f"{path}: field 'set' or 'file' must name the annotation used")
    per_task = info.get("stages_per_task") or {}
    counts = " ".join(f"{t}:{per_task[t]}" for t in sorted(per_task, key=int))  # task:K_tau
    detail = f"K_tau per task {counts}; K_max {info.get('k_max', '?')}" if counts else ""
    if info.get("file"):
        made = f", built as set `{info['file_set']}`" if info.get("file_set") else ""
        what = (f"Stage annotations: file `{info['file']}` (sha256 "
                f"`{str(info.get('sha256', ''))[:12]}`{made}")
        return what + (f"; {detail})." if detail else ").")
    return f"Stage annotations: set `{info['set']}`" + (f" ({detail})." if detail else ".")


def preset_note(arrangement_dir) -> str:
    """One sentence on what the run's preset is (from `<dir>/config.json`, the resolved config
    the runner writes beside episodes.csv); '' for `paper` or when not recorded."""
    name = _preset_name(arrangement_dir)
    if not name or name == "paper":
        return ""
    about = PRESET_ABOUT.get(name, "a preset of its own, not the study's protocol")
    return f"Preset `{name}`: {about}."


def table_markdown(res: Results, annotations: str = "") -> str:
    """The study's table after its note; `annotations` (`annotation_note`) names the stages."""
    header, md, _ = main_table(res)
    note = episodes_note(res) + (f" {annotations}" if annotations else "")
    return f"{note}\n\n" + _md_table(header, md)


def build(arrangement_dir, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
          plots: bool = True) -> dict:
    """Tables (and plots) of one arrangement from `<arrangement_dir>/episodes.csv` alone.

    Returns {name: path} of the files written."""
    d = Path(arrangement_dir)
    csv_path = d / "episodes.csv"
    res = Results(load_rows(csv_path), str(csv_path))
    arrangement = res.arrangement if res.arrangement in ARRANGEMENTS else d.name
    written = {}
    header, md, csv_rows = main_table(res)
    ann_note = annotation_note(d)
    table_note = " ".join(x for x in (preset_note(d), ann_note) if x)
    written["table.md"] = _write(d / "table.md", table_markdown(res, table_note))
    written["table.csv"] = _write(d / "table.csv", _csv_text(csv_rows[0], csv_rows[1:]))
    diffs = difference_rows(res, resamples=resamples, seed=seed)
    study = study_wins(arrangement)
    diff_header = ["a", "b", *[f"run_{j + 1}" for j in range(len(res.seeds))], "mean",
                   "boot_low", "boot_high", "boot_pairs", "boot_resamples", "boot_seed",
                   "t_low", "t_high", "study_wins", "wins"]
    written["differences.csv"] = _write(d / "differences.csv", _csv_text(diff_header, [
        [x["a"], x["b"], *[fmt(v) for v in x["per_run"]], fmt(x["mean"]), fmt(x["boot_low"]),
         fmt(x["boot_high"]), x["boot_n_pairs"], x["boot_resamples"], x["boot_seed"],
         fmt(x["t_low"]), fmt(x["t_high"]),
         study[(x["a"], x["b"])][0] if (x["a"], x["b"]) in study else "", x["wins"]]
        for x in diffs]))
    cells = cells_rows(res)
    written["cells.csv"] = _write(d / "cells.csv", _csv_text(
        ["method", "interface", "run", "train_seed", "successes", "episodes", "rate",
         "wilson_low", "wilson_high"], cells))
    per_task = per_task_rows(res)
    pt_header = ["task_id", "task"]
    for i in res.interfaces:
        pt_header += [f"{i}_successes", f"{i}_episodes", f"{i}_rate"]
    written["per_task.csv"] = _write(d / "per_task.csv", _csv_text(pt_header, per_task))

    target = learning_target_note(res, _preset_name(d)) if arrangement == "direct" else ""
    preset = preset_note(d)
    parts = [f"# {arrangement}: success rates from `{csv_path.name}`\n\n",
             *([f"{preset}\n\n"] if preset else []),
             *([f"{target}\n\n"] if target else []),
             *([f"{ann_note}\n\n"] if ann_note else []), table_markdown(res)]
    quality = source_quality_md(d.parent)
    if quality:
        parts += ["\n## Source checkpoint\n\n", quality]
    if arrangement in PUBLISHED:
        parts += ["\n## The study's published table\n\n", published_table(arrangement)]
    if diffs:  # (none with one interface, e.g. the matched arrangement's Original)
        parts += ["\n## Paired differences per run\n\n",
                  f"A − B in percentage points. Paired bootstrap: {resamples} resamples, seed "
                  f"{seed}. {DIFFERENCES_NOTE}\n\n",
                  differences_md(diffs, len(res.seeds), study=study)]
    if arrangement in PUBLISHED:
        parts += ["\n## Orderings against the study\n\n", agreement_md(arrangement, res, diffs)]
    if diffs:
        precision = precision_rows(diffs)
        written["precision.csv"] = _write(d / "precision.csv", _csv_text(
            PRECISION_HEADER, precision_csv_rows(precision)))
        parts += ["\n## Precision of the paired differences\n\n", precision_md(precision)]
    if arrangement in ("continuation", MATCHED):  # the matched budget beside continuation
        matched_text = matched_md(d.parent, resamples=resamples, seed=seed)
        if matched_text:
            written.update(write_matched(d.parent, d, resamples=resamples, seed=seed))
            parts += ["\n## Continuation against the matched budget\n\n", matched_text]
    parts += ["\n## Success counts with Wilson 95% intervals\n\n",
              _md_table(["Method", "Run", "Train seed", "k/n", "Rate", "Wilson 95%"],
                        [[c[0], c[2], c[3], f"{c[4]}/{c[5]}", c[6], f"[{c[7]}, {c[8]}]"]
                         for c in cells])]
    pt_md_header = ["Task", *[INTERFACE_LABELS[i] for i in res.interfaces]]
    pt_md = []
    for row in per_task:
        cols = [f"{row[2 + 3 * j + 2]} ({row[2 + 3 * j]}/{row[2 + 3 * j + 1]})"
                for j in range(len(res.interfaces))]
        pt_md.append([f"{row[0]}: {row[1]}", *cols])
    parts += ["\n## Per-task success (pooled over runs), % (k/n)\n\n", _md_table(pt_md_header, pt_md)]
    episode_rows = load_rows(csv_path)
    failing = failing_terms_rows(episode_rows)
    if failing is not None:
        written["failing_terms.csv"] = _write(d / "failing_terms.csv", _csv_text(
            ["task_id", "task", "failed_terms", "interface", "episodes_ending_so", "episodes"],
            failing))
    parts += ["\n## Goal terms that failed, per task\n\n", failing_terms_md(episode_rows)]
    source = pointer_source_rows(load_rows(csv_path, all_pointers=True))
    if source is not None:
        written["pointer_source.csv"] = _write(d / "pointer_source.csv", _csv_text(
            ["interface", "learned_successes", "learned_episodes", "learned_rate",
             "oracle_successes", "oracle_episodes", "oracle_rate", "oracle_minus_learned"],
            source))
        parts += ["\n## Pointer source: learned vs oracle\n\n", pointer_source_md(source)]
    diagnostics = pointer_diagnostics_rows(load_pointer_records(d))
    if diagnostics:
        written["pointer_diagnostics.csv"] = _write(d / "pointer_diagnostics.csv", _csv_text(
            POINTER_DIAGNOSTICS_HEADER, diagnostics))
        parts += ["\n## Pointer diagnostics (learned pointer vs true stage)\n\n",
                  pointer_diagnostics_md(diagnostics, res.task_names)]
    from stagejax._optional import available

    if plots and available("matplotlib", "report plots"):
        written["per_task.png"] = plots_mod.per_task_plot(res, d / "per_task.png")
        ann = d.parent / "demos" / "annotations.json"
        written["pointer.png"] = plots_mod.pointer_plot(load_rows(csv_path), d / "pointer.png",
                                                        ann if ann.is_file() else None)
        written["funnel.png"] = plots_mod.funnel_plot(load_rows(csv_path), d / "funnel.png",
                                                      f"{arrangement}: stage funnel")
        parts += ["\n![per-task success](per_task.png)\n", "\n![stage pointer](pointer.png)\n",
                  "\n![stage funnel](funnel.png)\n"]
    written["report.md"] = _write(d / "report.md", "".join(parts))
    return written


HEADLINE_FIGURE, FOREST_FIGURE = "headline.png", "forest.png"


def write_summary_figures(out_dir, *, resamples: int = BOOTSTRAP_RESAMPLES,
                          seed: int = BOOTSTRAP_SEED) -> list[Path]:
    """OUT/headline.png|svg (mean +- sample std per interface and arrangement, each run's dot)
    and OUT/forest.png|svg (paired differences with bootstrap intervals beside the study's),
    from the arrangements' CSVs alone; [] without matplotlib or CSVs."""
    from stagejax._optional import available

    out = Path(out_dir)
    found = {a: Results(load_rows(out / a / "episodes.csv"), str(out / a / "episodes.csv"))
             for a in ARRANGEMENTS if (out / a / "episodes.csv").is_file()}
    if not found or not available("matplotlib", "report plots"):
        return []
    diffs = {a: difference_rows(r, resamples=resamples, seed=seed) for a, r in found.items()}
    return [plots_mod.headline_plot(found, out / HEADLINE_FIGURE),
            plots_mod.forest_plot(diffs, {a: published_means(a) for a in found},
                                  out / FOREST_FIGURE)]


def _figure_links(out: Path, prefix: str) -> str:
    """The README block's figure lines (paths relative to the file the block goes in)."""
    if not (out / HEADLINE_FIGURE).is_file():
        return ""
    lines = [f"![mean success per interface and arrangement]({prefix}{HEADLINE_FIGURE})\n"]
    if (out / FOREST_FIGURE).is_file():
        lines.append(f"\n![paired differences beside the study's]({prefix}{FOREST_FIGURE})\n")
    return "".join(lines) + "\n"


def _rebase_figures(block: str, out_dir, readme_path) -> str:
    """A README_tables.md block (figure links relative to OUT) with its figure links made
    relative to the README."""
    rel = os.path.relpath(Path(out_dir).resolve(), Path(readme_path).resolve().parent)
    prefix = "" if rel == "." else rel.replace(os.sep, "/") + "/"
    for name in (HEADLINE_FIGURE, FOREST_FIGURE):
        block = block.replace(f"]({name})", f"]({prefix}{name})")
    return block


RUN_INFO = "run.json"  # benchmarks/protocol.py's result, copied beside the arrangements
_RUN_FIELDS = ("time", "card", "preset", "git_commit", "calls", "wall_s", "total_wall_s")


def _minutes(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s"


def run_header(out_dir) -> str:
    """When, where and how fast the CSVs were made, from `out_dir/run.json` ('' if absent)."""
    path = Path(out_dir) / RUN_INFO
    info = _optional_json(path)
    if info is None:
        return ""
    missing = [k for k in _RUN_FIELDS if k not in info] if isinstance(info, dict) else ["(object)"]
    if missing:
        raise InputError(f"{path}: missing field(s) {', '.join(missing)}")
    walls = info["wall_s"]
    if not all(isinstance(walls.get(a), (int, float)) for a in ARRANGEMENTS):
        raise InputError(f"{path}: field wall_s needs numbers for {' and '.join(ARRANGEMENTS)}")
    n = info.get("devices_used", 1)
    where = f"one {info['card']}" if n == 1 else f"{n} x {info['card']}"
    return (f"Run {str(info['time'])[:10]} on {where}, preset `{info['preset']}`, "
            f"commit `{info['git_commit']}`. Wall time from an empty output folder, compilation "
            f"included: direct {_minutes(walls['direct'])}, continuation "
            f"{_minutes(walls['continuation'])}"
            + (f", matched {_minutes(walls[MATCHED])}"
               if isinstance(walls.get(MATCHED), (int, float)) else "")
            + f"; {_minutes(info['total_wall_s'])} in all over "
            f"{info['calls']} call(s) of `benchmarks/protocol.py`.")


def readme_block(out_dir, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                 header: str | None = None) -> str:
    """The README's results section, rebuilt from `out_dir/<arrangement>/episodes.csv` alone.

    `header` (default: `run_header(out_dir)`, the run's date, card and wall time) is placed
    verbatim after the begin marker."""
    out = Path(out_dir)
    if header is None:
        header = run_header(out)
    parts = [README_BEGIN + "\n"]
    if header:
        parts.append(header.rstrip("\n") + "\n\n")
    parts.append(_figure_links(out, ""))
    found = False
    for arrangement in ARRANGEMENTS:
        p = out / arrangement / "episodes.csv"
        if not p.is_file():
            continue
        found = True
        res = Results(load_rows(p), str(p))
        diffs = difference_rows(res, resamples=resamples, seed=seed)
        title = {"direct": "Direct fine-tuning", "continuation": "Baseline-first continuation"}
        parts += [f"### {title[arrangement]} ({arrangement})\n\n", "Ours. ",
                  table_markdown(res, " ".join(x for x in (preset_note(out / arrangement),
                                                           annotation_note(out / arrangement))
                                               if x)),
                  "\nThe study's published table:\n\n", published_table(arrangement),
                  "\nPaired differences (points) with paired bootstrap and paired t 95% "
                  "intervals, and the runs with A > B in ours and in the study's table. ",
                  DIFFERENCES_NOTE, "\n\n",
                  differences_md(diffs, len(res.seeds), study=study_wins(arrangement)), "\n",
                  "Orderings against the study:\n\n", agreement_md(arrangement, res, diffs),
                  "\n"]
        if len(res.seeds) > 1 and diffs:
            parts += ["Precision:\n\n", precision_md(precision_rows(diffs)), "\n"]
    matched_csv = out / MATCHED / "episodes.csv"
    if matched_csv.is_file():
        found = True
        text = matched_md(out, resamples=resamples, seed=seed)
        if not text:  # no continuation to compare with: the matched table alone
            res = Results(load_rows(matched_csv), str(matched_csv))
            text = table_markdown(res, annotation_note(out / MATCHED))
        parts += [f"### Matched budget beside continuation ({MATCHED})\n\n", text, "\n"]
    if not found:
        raise InputError(f"no {' or '.join(a + '/episodes.csv' for a in ARRANGEMENTS)} under {out}")
    parts.append(README_END + "\n")
    return "".join(parts)


def update_readme(readme_path, out_dir, block: str | None = None, **kw) -> bool:
    """Replace the text between the README markers with `block` (default: `readme_block`,
    which reruns the bootstraps; `build_report`'s README_tables.md holds the same text)."""
    path = Path(readme_path)
    text = path.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise InputError(f"{path}: results markers not found; add the lines\n{README_BEGIN}\n"
                         f"{README_END}")
    lo = text.index(README_BEGIN)
    hi = text.index(README_END) + len(README_END) + 1
    block = readme_block(out_dir, **kw) if block is None else block
    new = text[:lo] + _rebase_figures(block, out_dir, path) + text[hi:]
    if new != text:
        _write(path, new)
    return new != text


def readme_matches(readme_path, out_dir, **kw) -> bool:
    """Whether the README's results section equals the one rebuilt from the CSVs."""
    text = Path(readme_path).read_text()
    return _rebase_figures(readme_block(out_dir, **kw), out_dir, readme_path) in text


def build_report(out_dir, **kw) -> list[Path]:
    """`python -m stagejax.run report --out DIR`: every arrangement under DIR, then
    DIR/README_tables.md. Reads only the CSVs (and demos/annotations.json for one plot)."""
    out = Path(out_dir)
    header = run_header(out)  # a bad run.json stops the report before anything is written
    done = []
    for arrangement in (*ARRANGEMENTS, MATCHED):  # matched last: it reads continuation's CSV
        d = out / arrangement
        if (d / "episodes.csv").is_file():
            build(d, **kw)
            done.append(d)
    if not done:
        raise InputError(f"no {' or '.join(a + '/episodes.csv' for a in ARRANGEMENTS)} under {out}")
    header_kw = {k: v for k, v in kw.items() if k in ("resamples", "seed")}
    if kw.get("plots", True):
        write_summary_figures(out, **header_kw)
    _write(out / "README_tables.md", readme_block(out, header=header, **header_kw))
    return done
