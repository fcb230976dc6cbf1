"""benchmarks/source_effect.py: the change of an interface difference between two sources'
runs, checked on the published in-domain CSV against itself (no change: zero, with
zero-width intervals) and against a copy with one cell made all-success (the change is that
cell's missing successes, known from the CSV's counts), and refused on unpaired seeds."""

import csv
import math
from pathlib import Path

import pytest

from bench_loader import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = ROOT / "experiments" / "results-cpu" / "in-domain"


def _copy(tmp: Path, name: str, edit=None) -> Path:
    rows = list(csv.DictReader(open(PUBLISHED / "direct" / "episodes.csv")))
    fields = list(rows[0])
    for r in rows:
        if edit:
            edit(r)
    out = tmp / name / "direct"
    out.mkdir(parents=True)
    with open(out / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fields)
        w.writeheader()
        w.writerows(rows)
    return tmp / name


def test_the_same_runs_change_nothing(tmp_path):
    mod = load_benchmark("source_effect")
    old = mod.load(PUBLISHED, "direct")
    res = mod.change_of_difference(old, old, "taskctx", "original")
    assert res["change_per_run"] == [0.0, 0.0, 0.0]
    assert res["t_low"] == res["t_high"] == 0.0
    assert res["bootstrap_low"] == res["bootstrap_high"] == 0.0
    assert res["old_mean"] == pytest.approx(-29 / 3)  # the published -9.67 (README)


def test_one_cell_made_all_success_changes_its_run_by_its_missing_successes(tmp_path):
    mod = load_benchmark("source_effect")
    rows = list(csv.DictReader(open(PUBLISHED / "direct" / "episodes.csv")))
    cell = [r for r in rows if r["interface"] == "taskctx" and r["train_seed"] == "101"]
    missing = 100.0 * sum(r["success"] == "0" for r in cell) / len(cell)

    def edit(r):
        if r["interface"] == "taskctx" and r["train_seed"] == "101":  # every goal term held
            r["success"], r["failed_terms"] = "1", ""
            r["goal_terms"] = ";".join(t.split("=")[0] + "=1" for t in r["goal_terms"].split(";"))
    new = mod.load(_copy(tmp_path, "new", edit), "direct")
    res = mod.change_of_difference(mod.load(PUBLISHED, "direct"), new, "taskctx", "original")
    assert res["change_per_run"] == pytest.approx([missing, 0.0, 0.0])
    assert res["change_mean"] == pytest.approx(missing / 3)
    assert res["bootstrap_mean"] == pytest.approx(missing / 3)
    assert res["t_low"] < missing / 3 < res["t_high"]
    assert not math.isnan(res["bootstrap_low"]) and res["bootstrap_low"] >= 0.0
    other = mod.change_of_difference(mod.load(PUBLISHED, "direct"), new, "stage_state",
                                     "original")
    assert other["change_per_run"] == [0.0, 0.0, 0.0]


def test_runs_of_other_seeds_are_refused(tmp_path):
    mod = load_benchmark("source_effect")

    def edit(r):
        r["train_seed"] = {"101": "111"}.get(r["train_seed"], r["train_seed"])
    new = mod.load(_copy(tmp_path, "new", edit), "direct")
    with pytest.raises(mod.InputError, match="train seeds"):
        mod.change_of_difference(mod.load(PUBLISHED, "direct"), new, "taskctx", "original")
