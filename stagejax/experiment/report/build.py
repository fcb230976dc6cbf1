"""Building the report: `build(arrangement_dir)` writes one arrangement's tables, CSVs,
figures and report.md beside its episodes.csv; `build_report(out_dir)` does every
arrangement under OUT, then OUT's summary figures and OUT/README_tables.md."""

from __future__ import annotations

from pathlib import Path

from stagejax.config import INTERFACE_LABELS
from stagejax.errors import InputError
from stagejax.experiment import arrangements
from stagejax.experiment.report.figures import arrangement_figures, write_summary_figures
from stagejax.experiment.report.loading import (Results, annotation_note, horizon_note,
                                                load_rows, preset_name, preset_note,
                                                section_names, study_names, units_note,
                                                units_table)
from stagejax.experiment.report.matched import MATCHED, matched_md, write_matched
from stagejax.experiment.report.pointers import (POINTER_DIAGNOSTICS_HEADER,
                                                 load_pointer_records, pointer_diagnostics_md,
                                                 pointer_diagnostics_rows, pointer_source_md,
                                                 pointer_source_rows)
from stagejax.experiment.report.readme import readme_block, run_header
from stagejax.experiment.report.statistics import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED,
                                                   PUBLISHED, difference_rows, fmt,
                                                   precision_rows, study_wins)
from stagejax.experiment.report.tables import (DIFFERENCES_NOTE, PRECISION_HEADER,
                                               agreement_md, cells_rows, csv_text,
                                               differences_md, failing_terms_md,
                                               failing_terms_rows, learning_target_note,
                                               main_table, md_table, per_task_rows,
                                               precision_csv_rows, precision_md,
                                               published_table, source_quality_md,
                                               table_markdown, write_file)


def build(arrangement_dir, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
          plots: bool = True) -> dict:
    """Tables (and plots) of one arrangement from `<arrangement_dir>/episodes.csv` alone.

    Returns {name: path} of the files written."""
    d = Path(arrangement_dir)
    csv_path = d / "episodes.csv"
    res = Results(load_rows(csv_path), str(csv_path))
    arrangement = res.arrangement if res.arrangement in section_names() else d.name
    written = {}
    header, md, csv_rows = main_table(res)
    ann_note = " ".join(x for x in (annotation_note(d), horizon_note(d)) if x)
    units = units_note(d.parent)
    table_note = " ".join(x for x in (preset_note(d), ann_note, units) if x)
    written["table.md"] = write_file(d / "table.md", table_markdown(res, table_note))
    written["table.csv"] = write_file(d / "table.csv", csv_text(csv_rows[0], csv_rows[1:]))
    diffs = difference_rows(res, resamples=resamples, seed=seed)
    study = study_wins(arrangement)
    diff_header = ["a", "b", *[f"run_{j + 1}" for j in range(len(res.seeds))], "mean",
                   "boot_low", "boot_high", "boot_pairs", "boot_resamples", "boot_seed",
                   "t_low", "t_high", "study_wins", "wins"]
    written["differences.csv"] = write_file(d / "differences.csv", csv_text(diff_header, [
        [x["a"], x["b"], *[fmt(v) for v in x["per_run"]], fmt(x["mean"]), fmt(x["boot_low"]),
         fmt(x["boot_high"]), x["boot_n_pairs"], x["boot_resamples"], x["boot_seed"],
         fmt(x["t_low"]), fmt(x["t_high"]),
         study[(x["a"], x["b"])][0] if (x["a"], x["b"]) in study else "", x["wins"]]
        for x in diffs]))
    cells = cells_rows(res)
    written["cells.csv"] = write_file(d / "cells.csv", csv_text(
        ["method", "interface", "run", "train_seed", "successes", "episodes", "rate",
         "wilson_low", "wilson_high"], cells))
    per_task = per_task_rows(res)
    pt_header = ["task_id", "task"]
    for i in res.interfaces:
        pt_header += [f"{i}_successes", f"{i}_episodes", f"{i}_rate"]
    written["per_task.csv"] = write_file(d / "per_task.csv", csv_text(pt_header, per_task))

    target = learning_target_note(res, preset_name(d)) if arrangement == "direct" else ""
    preset = preset_note(d)
    parts = [f"# {arrangement}: success rates from `{csv_path.name}`\n\n",
             *([f"{preset}\n\n"] if preset else []),
             *([f"{target}\n\n"] if target else []),
             *([f"{ann_note}\n\n"] if ann_note else []),
             *([f"{units_note(d.parent, digests=True)}\n\n"] if units else []),
             table_markdown(res)]
    # step 0 of an arrangement whose fine-tunes start at the source (direct, matched)
    starts_at_source = arrangement in section_names() and \
        arrangements.get(arrangement).init is arrangements.SOURCE
    quality = source_quality_md(d.parent) if starts_at_source else ""
    if quality:
        parts += ["\n## Step 0: the source checkpoint\n\n", quality]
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
        written["precision.csv"] = write_file(d / "precision.csv", csv_text(
            PRECISION_HEADER, precision_csv_rows(precision)))
        parts += ["\n## Precision of the paired differences\n\n", precision_md(precision)]
    if arrangement in ("continuation", MATCHED):  # the matched budget beside continuation
        matched_text = matched_md(d.parent, resamples=resamples, seed=seed)
        if matched_text:
            written.update(write_matched(d.parent, d, resamples=resamples, seed=seed))
            parts += ["\n## Continuation against the matched budget\n\n", matched_text]
    unit_rows = units_table(d.parent)
    if unit_rows:
        parts += ["\n## Units\n\nThe unit bundles merged here, with the digests of their "
                  "shared steps (`stagejax.experiment.units`):\n\n",
                  md_table(unit_rows[0], unit_rows[1:])]
    parts += ["\n## Success counts with Wilson 95% intervals\n\n",
              md_table(["Method", "Run", "Train seed", "k/n", "Rate", "Wilson 95%"],
                       [[c[0], c[2], c[3], f"{c[4]}/{c[5]}", c[6], f"[{c[7]}, {c[8]}]"]
                        for c in cells])]
    pt_md_header = ["Task", *[INTERFACE_LABELS[i] for i in res.interfaces]]
    pt_md = []
    for row in per_task:
        cols = [f"{row[2 + 3 * j + 2]} ({row[2 + 3 * j]}/{row[2 + 3 * j + 1]})"
                for j in range(len(res.interfaces))]
        pt_md.append([f"{row[0]}: {row[1]}", *cols])
    parts += ["\n## Per-task success (pooled over runs), % (k/n)\n\n", md_table(pt_md_header, pt_md)]
    episode_rows = load_rows(csv_path)
    failing = failing_terms_rows(episode_rows)
    if failing is not None:
        written["failing_terms.csv"] = write_file(d / "failing_terms.csv", csv_text(
            ["task_id", "task", "failed_terms", "interface", "episodes_ending_so", "episodes"],
            failing))
    parts += ["\n## Goal terms that failed, per task\n\n", failing_terms_md(episode_rows)]
    source = pointer_source_rows(load_rows(csv_path, all_pointers=True))
    if source is not None:
        written["pointer_source.csv"] = write_file(d / "pointer_source.csv", csv_text(
            ["interface", "learned_successes", "learned_episodes", "learned_rate",
             "oracle_successes", "oracle_episodes", "oracle_rate", "oracle_minus_learned"],
            source))
        parts += ["\n## Pointer source: learned vs oracle\n\n", pointer_source_md(source)]
    diagnostics = pointer_diagnostics_rows(load_pointer_records(d))
    if diagnostics:
        written["pointer_diagnostics.csv"] = write_file(d / "pointer_diagnostics.csv", csv_text(
            POINTER_DIAGNOSTICS_HEADER, diagnostics))
        parts += ["\n## Pointer diagnostics (learned pointer vs true stage)\n\n",
                  pointer_diagnostics_md(diagnostics, res.task_names)]
    if plots:
        figures, lines = arrangement_figures(d, res, arrangement)
        written.update(figures)
        parts += lines
    written["report.md"] = write_file(d / "report.md", "".join(parts))
    return written


def build_report(out_dir, **kw) -> list[Path]:
    """`python -m stagejax.run report --out DIR`: every arrangement under DIR, then
    DIR/README_tables.md. Reads only the CSVs (and demos/annotations.json for one plot)."""
    out = Path(out_dir)
    header = run_header(out)  # a bad run.json stops the report before anything is written
    done = []
    # registration order: matched comes after continuation, whose CSV it reads
    for arrangement in section_names():
        d = out / arrangement
        if (d / "episodes.csv").is_file():
            build(d, **kw)
            done.append(d)
        for other in sorted(d.glob("eval-*/episodes.csv")):  # other horizons (eval-720/)
            build(other.parent, **kw)
            done.append(other.parent)
    if not done:
        raise InputError(f"no {' or '.join(a + '/episodes.csv' for a in study_names())} "
                         f"under {out}")
    header_kw = {k: v for k, v in kw.items() if k in ("resamples", "seed")}
    if kw.get("plots", True):
        write_summary_figures(out, **header_kw)
    write_file(out / "README_tables.md", readme_block(out, header=header, **header_kw))
    return done
