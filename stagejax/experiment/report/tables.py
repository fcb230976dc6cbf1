"""The report's tables as Markdown and CSV text: the study's table (one row per interface,
runs as columns, mean ± sample std), the study's published table, the paired differences,
the orderings against the study, Wilson intervals per cell, per-task success, the goal terms
that failed and the precision of the differences; `write_file` writes one atomically."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from stagejax import interface_registry as registry
from stagejax._host import atomic_write_bytes
from stagejax.config import INTERFACE_LABELS  # labels: the registry's (live)
from stagejax.experiment import source_quality
from stagejax.experiment.report.loading import Results
from stagejax.experiment.report.statistics import (HALF_WIDTH_GOAL, PUBLISHED, agreement_rows,
                                                   fmt, fmt_signed, mean_std, published_means)
from stagejax.experiment.stats import student_t_quantile, wilson_interval


def md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def csv_text(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def write_file(path: Path, text: str | bytes) -> Path:
    return atomic_write_bytes(path, text.encode() if isinstance(text, str) else text)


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


def table_markdown(res: Results, annotations: str = "") -> str:
    """The study's table after its note; `annotations` (`annotation_note`) names the stages."""
    header, md, _ = main_table(res)
    note = episodes_note(res) + (f" {annotations}" if annotations else "")
    return f"{note}\n\n" + md_table(header, md)


# Issue 15's range for Original's direct mean, per preset: for `paper`, high enough that the
# interfaces can differ (the study's is 57.45%) and low enough that they are not all at the
# ceiling, with no task at 0%; for the laptop-sized `cpu` preset, at least 20%. `smoke`
# trains a few steps: no target.
LEARNING_TARGETS = {"paper": (40.0, 90.0), "cpu": (20.0, 100.0)}


def learning_target_note(res: Results, preset: str | None = "paper") -> str:
    """One line: is Original's direct mean where interfaces can be compared? ('' without a
    target for the preset; a run that does not record its preset is held to `paper`'s)."""
    target = LEARNING_TARGETS.get(preset or "paper")
    base = registry.baseline()
    if target is None or base not in res.interfaces or not res.seeds:
        return ""
    lo, hi = target
    mean = float(np.mean(res.run_rates(base)))
    zero = [t for t in res.tasks if sum(res.counts(base, s, t)[0] for s in res.seeds) == 0]
    ok = lo <= mean <= hi and not zero
    why = []
    if not lo <= mean <= hi:
        why.append(f"the mean is {'below' if mean < lo else 'above'} that range")
    if zero:
        why.append(f"task id(s) {', '.join(str(t) for t in zero)} never succeed")
    span = f"at least {lo:.0f}%" if hi >= 100 else f"{lo:.0f}-{hi:.0f}%"
    return (f"**Learning target {'met' if ok else 'not met'}:** {registry.get(base).label}'s "
            f"direct mean is "
            f"{mean:.1f}% (target for preset `{preset or 'paper'}`: {span} with no task at 0%; "
            f"the study: 57.45%)"
            + ("." if ok else f": {'; '.join(why)}. Differences between interfaces at this "
               "level say little."))


def source_quality_md(run_dir, *, per_task: bool = True) -> str:
    """The source check's "Step 0" table (OUT/pretrain/quality/source_quality.json: every
    interface, whole task and first subgoal; with `per_task`, per task too), '' when absent."""
    result = source_quality.load(Path(run_dir) / "pretrain" / "quality" / source_quality.FILE)
    return source_quality.markdown(result, per_task=per_task) if result else ""


def published_table(arrangement: str) -> str:
    pub = PUBLISHED[arrangement]
    best = max(float(v[1]) for v in pub.values())
    rows = []
    for i in [i for i in registry.names() if i in pub]:
        runs, m, s = pub[i]
        cell = f"{m} ± {s}"
        rows.append([INTERFACE_LABELS[i], *[f"{r:.2f}" for r in runs],
                     f"**{cell}**" if float(m) == best else cell])
    return md_table(["Method", "Run 1", "Run 2", "Run 3", "Mean ± std"], rows)


def interval_text(low, high) -> str:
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
               interval_text(d["boot_low"], d["boot_high"]), interval_text(d["t_low"], d["t_high"]),
               f"{d['wins']}/{d['runs']}"]
        if study:
            won = study.get((d["a"], d["b"]))
            row.append("n/a" if won is None else f"{won[0]}/{won[1]}")
        rows.append(row)
    return md_table(header, rows)


DIFFERENCES_NOTE = (
    "Paired bootstrap: runs resampled with replacement, then episodes within each task "
    "(pairs = same run, task and episode); with 3 runs its run level has little support. "
    "Paired t: mean ± t(0.975, R − 1) · SD / √R over the R per-run differences (t = "
    f"{student_t_quantile(0.975, 2):.2f} for R = 3), assuming they are normal. Study: its "
    "runs with A > B, from its published per-run values.")


def ranking(means: dict) -> str:
    """'A > B > C' by mean, '=' where the two-decimal values tie (the tables' precision)."""
    known = registry.names()
    order = sorted(means, key=lambda i: (-means[i], known.index(i)))
    text = INTERFACE_LABELS[order[0]]
    for prev, cur in zip(order, order[1:]):
        text += (" = " if fmt(means[prev]) == fmt(means[cur]) else " > ") + INTERFACE_LABELS[cur]
    return text


def agreement_md(arrangement: str, res: Results, diffs) -> str:
    """Plain statement of which orderings agree with the study's (README and report.md)."""
    if arrangement not in PUBLISHED:
        return ""
    ours = {i: mean_std(res.run_rates(i))[0] for i in res.interfaces}
    pub = {i: m for i, m in published_means(arrangement).items() if i in res.interfaces}
    rows = agreement_rows(arrangement, diffs)
    lines = [f"Ranking by mean: the study {ranking(pub)}; ours {ranking(ours)}.\n\n",
             md_table(["Difference (points)", "Study", "Ours", "Sign vs the study",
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
            + md_table(["Task", "Terms not holding", *[INTERFACE_LABELS[i] for i in interfaces]],
                       md))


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
             interval_text(r["boot_low"], r["boot_high"]), fmt(r["boot_half_width"]),
             interval_text(r["t_low"], r["t_high"]), fmt(r["t_half_width"]), fmt(r["sd"]),
             "n/a" if r["seeds_needed"] is None else r["seeds_needed"]] for r in rows]
    return (f"Half-width: half the paired bootstrap 95% interval; (t): half the paired t "
            f"interval, t(0.975, R − 1) · SD / √R. Runs for ±{goal}: paired "
            f"seeds whose spread (the sample std of the per-run differences, SD) gives a "
            f"95% interval of ±{goal} points, n = ceil((1.96 · SD / {goal})²) (normal "
            "approximation, at least 2).\n\n" + md_table(header, body))
