"""The report's summary figures: the stage funnel's numbers by hand, PNG + SVG files, and the
README block's figure links made relative to the README."""

import pytest

from stagejax.experiment import plots, report
from stagejax.rollout.csv import write_rows

pytest.importorskip("matplotlib")


def _row(interface, seed, episode, success, final_stage, k=3):
    return {"arrangement": "direct", "interface": interface, "run": 1 + (seed == 202),
            "train_seed": seed, "task_id": 0, "task": "task 0", "episode": episode,
            "init_state": episode, "success": success, "steps": 100, "final_stage": final_stage,
            "K": k, "advance_steps": "", "rollout_seed": 7001,
            "goal_terms": f"Goal()={success}", "failed_terms": "" if success else "Goal()"}


ROWS = ([_row("original", s, e, int(e == 0), f) for s in (101, 202)
         for e, f in enumerate((3, 1, 2, 1))]
        + [_row("stage_state", s, e, int(e < 2), f) for s in (101, 202)
           for e, f in enumerate((3, 3, 2, 2))])


def test_funnel_fractions_by_hand():
    fr = plots.funnel_fractions(ROWS)
    # original's final stages (3, 1, 2, 1) twice: all reach 1, half reach 2, a quarter reach 3
    assert fr["original"] == [1.0, 0.5, 0.25]
    assert fr["stage_state"] == [1.0, 1.0, 0.5]
    assert "taskctx" not in fr


def test_summary_figures_and_readme_links(tmp_path):
    out = tmp_path / "experiments" / "results"
    write_rows(out / "direct" / "episodes.csv", ROWS)
    report.build_report(out, resamples=200)
    for name in ("headline", "forest"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (out / f"{name}.svg").read_bytes()[:400]
    assert (out / "direct" / "funnel.png").is_file() and (out / "direct" / "funnel.svg").is_file()
    block = (out / "README_tables.md").read_text()
    assert "](headline.png)" in block  # relative to OUT, where README_tables.md lives
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{report.README_BEGIN}\n{report.README_END}\n")
    report.update_readme(readme, out, block=block)
    text = readme.read_text()
    assert "](experiments/results/headline.png)" in text
    assert "](experiments/results/forest.png)" in text
    assert report.readme_matches(readme, out, resamples=200)
