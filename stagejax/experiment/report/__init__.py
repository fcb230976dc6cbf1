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
In a folder merged from unit bundles (`report --units`, `experiment.units_merge`), each
table's note and report.md say which of the study's seeds the units hold and which card and
commit made each (`units_note`, from OUT/units.json), report.md lists their shared-step
digests ("Units"), and the README block is headed by the same note with any digests that
differ between units (`run_header`).
`build_report(out_dir)` does that for `out_dir/direct`, `out_dir/continuation` and
`out_dir/matched` and writes `out_dir/README_tables.md` = `readme_block(out_dir)`, the
README's results section.

The modules, each one job: `loading` (the CSVs and the JSON files beside them), `statistics`
(means, the paired bootstrap and t interval, win counts; its docstring documents the
bootstrap), `tables` (Markdown and CSV text), `matched` (the matched budget beside
continuation), `pointers` (learned vs oracle pointer, pointer diagnostics), `figures`,
`readme` (the README block) and `build` (`build`, `build_report`). Their public names are
importable from `stagejax.experiment.report` itself; it imports no JAX.
"""

from __future__ import annotations

from stagejax.errors import InputError
from stagejax.experiment.report.build import build, build_report
from stagejax.experiment.report.figures import (
    FOREST_FIGURE, HEADLINE_FIGURE, arrangement_figures, write_summary_figures)
from stagejax.experiment.report.loading import (
    Results, annotation_note, load_rows, preset_note, section_names, study_names, units_info,
    units_note, units_table)
from stagejax.experiment.report.matched import (
    MATCHED, MATCHED_ORIGINAL, matched_labels, matched_md, matched_pairs, matched_results,
    matched_rows, write_matched)
from stagejax.experiment.report.pointers import (
    POINTER_DIAGNOSTICS_HEADER, load_pointer_records, pointer_diagnostics_md,
    pointer_diagnostics_rows, pointer_source_md, pointer_source_rows)
from stagejax.experiment.report.readme import (
    README_BEGIN, README_END, RUN_INFO, readme_block, readme_matches, run_header,
    update_readme)
from stagejax.experiment.report.statistics import (
    BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, HALF_WIDTH_GOAL, PUBLISHED, agreement_rows,
    difference_rows, fmt, fmt_signed, mean_std, paired_bootstrap, precision_rows,
    published_means, seeds_needed, study_wins)
from stagejax.experiment.report.tables import (
    DIFFERENCES_NOTE, LEARNING_TARGETS, NOT_RECORDED, PRECISION_HEADER, agreement_md,
    cells_rows, differences_md, episodes_note, failing_terms_md, failing_terms_rows,
    learning_target_note, main_table, per_task_rows, precision_csv_rows, precision_md,
    published_table, ranking, source_quality_md, t_label, table_markdown)
from stagejax.experiment.stats import wilson_interval

__all__ = ["InputError", "build", "build_report", "FOREST_FIGURE", "HEADLINE_FIGURE",
           "arrangement_figures", "write_summary_figures", "section_names", "study_names", "Results",
           "annotation_note", "load_rows", "preset_note", "units_info", "units_note",
           "units_table", "MATCHED", "MATCHED_ORIGINAL",
           "matched_labels", "matched_md", "matched_pairs", "matched_results", "matched_rows",
           "write_matched", "POINTER_DIAGNOSTICS_HEADER", "load_pointer_records",
           "pointer_diagnostics_md", "pointer_diagnostics_rows", "pointer_source_md",
           "pointer_source_rows", "README_BEGIN", "README_END", "RUN_INFO", "readme_block",
           "readme_matches", "run_header", "update_readme", "BOOTSTRAP_RESAMPLES",
           "BOOTSTRAP_SEED", "HALF_WIDTH_GOAL", "PUBLISHED", "agreement_rows", "difference_rows",
           "fmt", "fmt_signed", "mean_std", "paired_bootstrap", "precision_rows",
           "published_means", "seeds_needed", "study_wins", "DIFFERENCES_NOTE", "LEARNING_TARGETS",
           "NOT_RECORDED", "PRECISION_HEADER", "ranking", "agreement_md", "cells_rows",
           "differences_md", "episodes_note", "failing_terms_md", "failing_terms_rows",
           "learning_target_note", "main_table", "per_task_rows", "precision_csv_rows",
           "precision_md", "published_table", "source_quality_md", "t_label", "table_markdown",
           "wilson_interval"]
