"""The report's figures (drawn by `experiment.plots`; matplotlib loads only when one is
drawn): per arrangement per_task.png, pointer.png and funnel.png (`arrangement_figures`), and
OUT/headline.png and OUT/forest.png over the arrangements (`write_summary_figures`)."""

from __future__ import annotations

from pathlib import Path

from stagejax._optional import available
from stagejax.experiment import plots as plots_mod
from stagejax.experiment.report.loading import Results, load_rows, study_names
from stagejax.experiment.report.statistics import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED,
                                                   difference_rows, published_means)

HEADLINE_FIGURE, FOREST_FIGURE = "headline.png", "forest.png"


def arrangement_figures(arrangement_dir, res: Results, arrangement: str) -> tuple[dict, list]:
    """per_task.png (success per task by interface), pointer.png (the stage pointer over time
    beside the demos' annotated boundaries, `<dir>/../demos/annotations.json` if present) and
    funnel.png of one arrangement: ({name: path}, report.md's lines for them); ({}, []) without
    matplotlib."""
    if not available("matplotlib", "report plots"):
        return {}, []
    d = Path(arrangement_dir)
    csv_path = d / "episodes.csv"
    written = {"per_task.png": plots_mod.per_task_plot(res, d / "per_task.png")}
    ann = d.parent / "demos" / "annotations.json"
    written["pointer.png"] = plots_mod.pointer_plot(load_rows(csv_path), d / "pointer.png",
                                                    ann if ann.is_file() else None)
    written["funnel.png"] = plots_mod.funnel_plot(load_rows(csv_path), d / "funnel.png",
                                                  f"{arrangement}: stage funnel")
    return written, ["\n![per-task success](per_task.png)\n", "\n![stage pointer](pointer.png)\n",
                     "\n![stage funnel](funnel.png)\n"]


def write_summary_figures(out_dir, *, resamples: int = BOOTSTRAP_RESAMPLES,
                          seed: int = BOOTSTRAP_SEED) -> list[Path]:
    """OUT/headline.png|svg (mean +- sample std per interface and arrangement, each run's dot)
    and OUT/forest.png|svg (paired differences with bootstrap intervals beside the study's),
    from the arrangements' CSVs alone; [] without matplotlib or CSVs."""
    out = Path(out_dir)
    found = {a: Results(load_rows(out / a / "episodes.csv"), str(out / a / "episodes.csv"))
             for a in study_names() if (out / a / "episodes.csv").is_file()}
    if not found or not available("matplotlib", "report plots"):
        return []
    diffs = {a: difference_rows(r, resamples=resamples, seed=seed) for a, r in found.items()}
    return [plots_mod.headline_plot(found, out / HEADLINE_FIGURE),
            plots_mod.forest_plot(diffs, {a: published_means(a) for a in found},
                                  out / FOREST_FIGURE)]
