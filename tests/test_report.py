"""Contract: experiment.report (tables, Wilson, paired bootstrap, README block from CSVs only)."""

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stagejax.experiment import report
from stagejax.rollout.csv import COLUMNS, write_rows

SEEDS = (101, 202, 303)
IFACES = ("original", "taskctx", "stage_state")


def _rows(arrangement, successes, tasks=(0, 1), per_task=10):
    """successes[interface][run] = set of flat episode positions that succeed."""
    rows = []
    for iface in IFACES:
        for r, seed in enumerate(SEEDS):
            # Shuffle the row order: the report must not depend on it.
            for pos in np.random.default_rng(r).permutation(len(tasks) * per_task):
                t, e = tasks[pos // per_task], int(pos % per_task)
                rows.append({"arrangement": arrangement, "interface": iface, "run": r + 1,
                             "train_seed": seed, "task_id": t, "task": f"task {t} text",
                             "episode": e, "init_state": e % 50,
                             "success": int(pos in successes[iface][r]), "steps": 100,
                             "final_stage": 1, "K": 3, "advance_steps": "", "rollout_seed": 7001,
                             # one goal term per task, holding exactly when the episode succeeds
                             "goal_terms": f"Goal{t}()={int(pos in successes[iface][r])}",
                             "failed_terms": "" if pos in successes[iface][r] else f"Goal{t}()"})
    return rows


def _first(n):
    return set(range(n))


def test_paper_mean_std_from_its_per_run_numbers():
    # Table 2 of the paper: 64.80, 58.96, 48.60 -> 57.45 ± 8.20 (sample std, ddof 1).
    for arrangement, table in report.PUBLISHED.items():
        for iface, (runs, m, s) in table.items():
            mean, std = report.mean_std(runs)
            assert report.fmt(mean) == m
            # direct TaskCtx: the paper's 6.32 comes from unrounded rates (6.326 here).
            assert abs(std - float(s)) <= 0.0065, (arrangement, iface)
    mean, std = report.mean_std([64.80, 58.96, 48.60])
    assert f"{mean:.2f} ± {std:.2f}" == "57.45 ± 8.20"
    # ddof 1, not 0: population std would be 6.70.
    assert abs(np.std([64.80, 58.96, 48.60]) - 6.70) < 0.01


def test_wilson_interval_known_values():
    # Newcombe (1998), Stat. Med. 17:857, Table I: 81/263 -> 0.2553 to 0.3662,
    # 15/148 -> 0.0624 to 0.1605; and 0/n has upper limit z^2 / (n + z^2).
    lo, hi = report.wilson_interval(81, 263)
    assert (round(lo, 4), round(hi, 4)) == (0.2553, 0.3662)
    lo, hi = report.wilson_interval(15, 148)
    assert (round(lo, 4), round(hi, 4)) == (0.0624, 0.1605)
    lo, hi = report.wilson_interval(0, 10)
    assert lo == 0.0 and math.isclose(hi, 1.959963984540054 ** 2 / (10 + 1.959963984540054 ** 2))
    lo2, hi2 = report.wilson_interval(10, 10)
    assert math.isclose(lo2, 1 - hi) and hi2 == 1.0


def test_table_of_a_hand_made_csv(tmp_path):
    # 20 episodes per cell. Original: 12, 10, 8 successes -> 60, 50, 40 -> 50.00 ± 10.00.
    # TaskCtx: 5, 5, 5 -> 25 ± 0. Stage-State: 20, 0, 10 -> 100, 0, 50 -> 50.00 ± 50.00.
    succ = {"original": [_first(12), _first(10), _first(8)],
            "taskctx": [_first(5)] * 3,
            "stage_state": [_first(20), set(), _first(10)]}
    d = tmp_path / "direct"
    write_rows(d / "episodes.csv", _rows("direct", succ))
    written = report.build(d, resamples=500)
    md = (d / "table.md").read_text()
    assert "| Original | 60.00 | 50.00 | 40.00 | **50.00 ± 10.00** |" in md
    assert "| TaskCtx | 25.00 | 25.00 | 25.00 | 25.00 ± 0.00 |" in md
    assert "| Ordinal Stage-State | 100.00 | 0.00 | 50.00 | **50.00 ± 50.00** |" in md
    assert "20 episodes per cell" in md
    lines = (d / "table.csv").read_text().splitlines()
    assert lines[0] == "method,interface,run_1,run_2,run_3,mean,std,episodes"
    assert lines[1] == "Original,original,60.00,50.00,40.00,50.00,10.00,20;20;20"
    # Differences per run: TaskCtx - Original = -35, -25, -15 -> mean -25, 0 wins.
    diff = (d / "differences.csv").read_text().splitlines()
    assert diff[1].startswith("taskctx,original,-35.00,-25.00,-15.00,-25.00,")
    # paired t over the runs: sd 10, t(0.975, 2) = 4.303 -> -25 -+ 4.303 * 10 / sqrt(3)
    # = -25 -+ 24.84; the study's direct TaskCtx beat Original in 1 of its 3 runs, ours in 0
    assert diff[0].endswith(",t_low,t_high,study_wins,wins")
    assert diff[1].endswith(",-49.84,-0.16,1,0")
    # Cells: k/n and Wilson per cell (12/20 -> Wilson 38.66..78.12).
    cells = (d / "cells.csv").read_text().splitlines()
    assert cells[1] == "Original,original,1,101,12,20,60.00,38.66,78.12"
    # Per-task: Original task 0 (positions 0-9) succeeded 10+10+8 of 30.
    per_task = (d / "per_task.csv").read_text().splitlines()
    assert per_task[1].startswith("0,task 0 text,28,30,93.33,")
    assert {"report.md", "per_task.png", "pointer.png"} <= set(written)
    assert (d / "per_task.png").read_bytes()[:4] == b"\x89PNG"
    rep = (d / "report.md").read_text()
    assert "| Original | 64.80 | 58.96 | 48.60 | **57.45 ± 8.20** |" in rep  # published table
    assert ("| Mean | Paired bootstrap 95% CI | Paired t 95% CI (df 2) | Runs A > B | "
            "Study: runs A > B |") in rep
    assert "| -25.00 | [" in rep and "] | [-49.84, -0.16] | 0/3 | 1/3 |" in rep


def test_runs_are_ordered_by_train_seed_and_counts_read_from_rows(tmp_path):
    succ = {i: [_first(2), _first(4), _first(6)] for i in IFACES}
    rows = _rows("continuation", succ)
    # Drop 5 Original rows of seed 202: that cell's count must become 15.
    dropped = [r for r in rows if r["interface"] == "original" and r["train_seed"] == 202][:5]
    rows = [r for r in rows if r not in dropped]
    rows.reverse()
    d = tmp_path / "continuation"
    write_rows(d / "episodes.csv", rows)
    report.build(d, resamples=200, plots=False)
    csv_line = (d / "table.csv").read_text().splitlines()[1]
    k = sum(1 for r in rows if r["interface"] == "original" and r["train_seed"] == 202
            and r["success"])
    assert csv_line.split(",")[3] == f"{100 * k / 15:.2f}"
    assert csv_line.endswith(",20;15;20")


def test_bootstrap_is_seeded_and_brackets_a_clear_difference(tmp_path):
    succ = {"original": [_first(4)] * 3, "taskctx": [_first(16)] * 3,
            "stage_state": [_first(10), _first(12), _first(8)]}
    res = report.Results(_rows("direct", succ))
    a = report.paired_bootstrap(res, "taskctx", "original", resamples=2000, seed=3)
    b = report.paired_bootstrap(res, "taskctx", "original", resamples=2000, seed=3)
    c = report.paired_bootstrap(res, "stage_state", "original", resamples=2000, seed=4)
    assert a == b
    assert a["mean"] == pytest.approx(60.0) and a["n_pairs"] == 20
    assert 0 < a["low"] < 60 < a["high"] <= 100
    # Identical runs: run resampling adds nothing; the interval comes from episodes only.
    # Stage-State differs between runs: its interval is wider than from one run's episodes.
    assert c["low"] < c["mean"] < c["high"]
    d = report.paired_bootstrap(res, "taskctx", "taskctx", resamples=100, seed=0)
    assert d["low"] == d["high"] == 0.0


def test_report_reads_only_csvs_and_imports_no_jax(tmp_path):
    succ = {i: [_first(5), _first(6), _first(7)] for i in IFACES}
    for arr in ("direct", "continuation"):
        write_rows(tmp_path / arr / "episodes.csv", _rows(arr, succ))
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "annotations.json").write_text(json.dumps({
        "format": "stagejax-annotations/1", "k_max": 6, "fps": 20,
        "tasks": [{"task_id": 0, "task": "t", "phrases": [], "demos": [{"demo": 0, "length": 90,
                   "stages": [{"index": 1, "phrase": "a", "frames": [0, 40]},
                              {"index": 2, "phrase": "b", "frames": [40, 90]}]}]}]}))
    code = ("import sys; from stagejax.experiment import report; "
            f"report.build_report({str(tmp_path)!r}, resamples=100); "
            "assert 'jax' not in sys.modules, 'report imported jax'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    block = (tmp_path / "README_tables.md").read_text()
    assert block == report.readme_block(tmp_path, resamples=100)
    assert block.startswith(report.README_BEGIN) and block.rstrip().endswith(report.README_END)
    assert "### Direct fine-tuning" in block and "### Baseline-first continuation" in block
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{report.README_BEGIN}\nold\n{report.README_END}\n\ntail\n")
    assert report.update_readme(readme, tmp_path, resamples=100)
    assert report.readme_matches(readme, tmp_path, resamples=100)
    assert readme.read_text().endswith("\ntail\n")
    assert not report.update_readme(readme, tmp_path, resamples=100)  # idempotent


def test_missing_csvs_raise_a_clear_error(tmp_path):
    from stagejax.errors import InputError

    with pytest.raises(InputError, match="episodes.csv"):
        report.build_report(tmp_path)
    bad = tmp_path / "direct"
    bad.mkdir()
    (bad / "episodes.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="columns"):
        report.build(bad)
    assert COLUMNS[0] == "arrangement"


def test_pointer_trace_steps_at_advances():
    from stagejax.experiment.plots import pointer_trace

    t, k = pointer_trace([16, 40], 100)
    assert t.tolist() == [0, 16, 16, 40, 40, 100] and k.tolist() == [1, 1, 2, 2, 3, 3]
    t, k = pointer_trace([], 7)
    assert t.tolist() == [0, 7] and k.tolist() == [1, 1]


def test_orderings_are_judged_against_the_published_means(tmp_path):
    # Ours: Original 60 > Stage-State 50 > TaskCtx 40 in every run (20 episodes per cell).
    # The study's direct table (57.45 > 54.36 > 50.24) has that ranking; its continuation
    # table (Stage-State 53.75 > TaskCtx 50.00 > Original 49.07) does not.
    succ = {"original": [_first(12)] * 3, "stage_state": [_first(10)] * 3,
            "taskctx": [_first(8)] * 3}
    for arr in ("direct", "continuation"):
        write_rows(tmp_path / arr / "episodes.csv", _rows(arr, succ))
    block = report.readme_block(tmp_path, resamples=500)
    direct, continuation = block.split("### Baseline-first continuation")
    assert ("Ranking by mean: the study Original > Ordinal Stage-State > TaskCtx; ours "
            "Original > Ordinal Stage-State > TaskCtx.") in direct
    # TaskCtx - Original: study 50.24 - 57.45 = -7.21, ours -20; 4 of 20 episodes differ in
    # every run, so the paired interval lies below zero.
    assert "| TaskCtx − Original | -7.21 | -20.00 | agrees | yes |" in direct
    assert "| Ordinal Stage-State − TaskCtx | +4.12 | +10.00 | agrees |" in direct
    assert "3 of 3 orderings have the study's sign" in direct
    assert ("the study Ordinal Stage-State > TaskCtx > Original; ours Original > "
            "Ordinal Stage-State > TaskCtx.") in continuation
    assert "| TaskCtx − Original | +0.93 | -20.00 | disagrees | yes |" in continuation
    assert "| Ordinal Stage-State − Original | +4.68 | -10.00 | disagrees |" in continuation
    assert "1 of 3 orderings have the study's sign" in continuation
    # report.md of an arrangement carries the same section.
    report.build(tmp_path / "direct", resamples=500, plots=False)
    assert "## Orderings against the study" in (tmp_path / "direct" / "report.md").read_text()


def test_ranking_marks_ties_at_the_tables_precision():
    assert report.ranking({"original": 50.0, "taskctx": 50.001, "stage_state": 40.0}) == \
        "TaskCtx = Original > Ordinal Stage-State"


def test_readme_block_is_headed_by_the_runs_date_card_and_wall_time(tmp_path):
    succ = {i: [_first(5), _first(6), _first(7)] for i in IFACES}
    for arr in ("direct", "continuation"):
        write_rows(tmp_path / arr / "episodes.csv", _rows(arr, succ))
    assert report.run_header(tmp_path) == ""  # no run.json: no header line
    info = {"time": "2026-12-12T17:00:00", "card": "NVIDIA H100 80GB HBM3", "preset": "paper",
            "git_commit": "abc1234", "calls": 3, "wall_s": {"direct": 905.4, "continuation": 241.0},
            "total_wall_s": 1190.2}
    (tmp_path / "run.json").write_text(json.dumps(info))
    block = report.readme_block(tmp_path, resamples=200)
    assert ("Run 2026-12-12 on one NVIDIA H100 80GB HBM3, preset `paper`, commit `abc1234`. "
            "Wall time from an empty output folder, compilation included: direct 15 min 05 s, "
            "continuation 4 min 01 s; 19 min 50 s in all over 3 call(s)") in block
    (tmp_path / "run.json").write_text(json.dumps({**info, "devices_used": 8}))
    assert report.run_header(tmp_path).startswith("Run 2026-12-12 on 8 x NVIDIA H100 80GB HBM3,")
    del info["wall_s"]
    (tmp_path / "run.json").write_text(json.dumps(info))
    with pytest.raises(report.InputError, match=r"run\.json: missing field\(s\) wall_s"):
        report.readme_block(tmp_path, resamples=200)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(report.InputError, match=r"run\.json: not valid JSON"):
        report.build_report(tmp_path, resamples=200, plots=False)
    assert not (tmp_path / "direct" / "table.md").exists()  # stopped before writing


def test_report_cli_writes_and_checks_the_readme_section(tmp_path, capsys):
    from stagejax import run

    succ = {i: [_first(5), _first(6), _first(7)] for i in IFACES}
    write_rows(tmp_path / "res" / "direct" / "episodes.csv", _rows("direct", succ))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{report.README_BEGIN}\nold\n{report.README_END}\n\ntail\n")
    out = str(tmp_path / "res")
    assert run.main(["report", "--out", out, "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\n") and text.endswith("\ntail\n") and "old" not in text
    assert "| Original | 25.00 | 30.00 | 35.00 | **30.00 ± 5.00** |" in text
    assert run.main(["report", "--out", out, "--readme", str(readme), "--check"]) == 0
    readme.write_text(text.replace("30.00 ± 5.00", "30.01 ± 5.00"))
    assert run.main(["report", "--out", out, "--readme", str(readme), "--check"]) == 1
    assert "differs from" in capsys.readouterr().out
    readme.write_text("no markers\n")
    assert run.main(["report", "--out", out, "--readme", str(readme)]) == 2
    assert "results markers not found" in capsys.readouterr().err


RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"


@pytest.mark.skipif(not any((RESULTS / a / "episodes.csv").is_file() for a in report.study_names()),
                    reason="no protocol results committed under experiments/results yet")
def test_readme_tables_are_the_ones_rebuilt_from_the_committed_csvs():
    assert report.readme_matches(RESULTS.parent.parent / "README.md", RESULTS)


SOUP, SAUCE = ("In(alphabet_soup_1,basket_1_contain_region)",
               "In(tomato_sauce_1,basket_1_contain_region)")
STOVE, MOKA = "Turnon(flat_stove_1)", "On(moka_pot_1,flat_stove_1_cook_region)"


def test_failing_terms_table_of_a_hand_made_csv(tmp_path):
    """Known failures: task 0 (two basket terms) and task 2 (stove, moka pot), one run.

    original, task 0: 4 episodes: success, sauce only, sauce only, both -> {sauce: 2, both: 1}
    taskctx,  task 0: 4 episodes: soup only, success, success, success -> {soup: 1}
    original, task 2: 2 episodes: moka only, stove + moka              -> {moka: 1, both: 1}
    taskctx,  task 2: 2 episodes: success, success                     -> {}
    """
    def row(iface, t, e, held):
        names = (SOUP, SAUCE) if t == 0 else (STOVE, MOKA)
        return {"arrangement": "direct", "interface": iface, "run": 1, "train_seed": 101,
                "task_id": t, "task": f"task {t} text", "episode": e, "init_state": e,
                "success": int(all(held)), "steps": 520, "final_stage": 1, "K": 3,
                "advance_steps": "", "rollout_seed": 7001,
                "goal_terms": ";".join(f"{n}={h}" for n, h in zip(names, held)),
                "failed_terms": ";".join(n for n, h in zip(names, held) if not h)}

    rows = [row("original", 0, e, h) for e, h in enumerate([(1, 1), (1, 0), (1, 0), (0, 0)])]
    rows += [row("taskctx", 0, e, h) for e, h in enumerate([(0, 1), (1, 1), (1, 1), (1, 1)])]
    rows += [row("original", 2, e, h) for e, h in enumerate([(1, 0), (0, 0)])]
    rows += [row("taskctx", 2, e, h) for e, h in enumerate([(1, 1), (1, 1)])]
    d = tmp_path / "direct"
    write_rows(d / "episodes.csv", rows)
    written = report.build(d, resamples=100, plots=False)
    lines = Path(written["failing_terms.csv"]).read_text().splitlines()
    assert lines == [
        "task_id,task,failed_terms,interface,episodes_ending_so,episodes",
        f'0,task 0 text,"{SOUP}",original,0,4', f'0,task 0 text,"{SOUP}",taskctx,1,4',
        f'0,task 0 text,"{SAUCE}",original,2,4', f'0,task 0 text,"{SAUCE}",taskctx,0,4',
        f'0,task 0 text,"{SOUP};{SAUCE}",original,1,4',
        f'0,task 0 text,"{SOUP};{SAUCE}",taskctx,0,4',
        f'2,task 2 text,"{MOKA}",original,1,2', f'2,task 2 text,"{MOKA}",taskctx,0,2',
        f'2,task 2 text,"{STOVE};{MOKA}",original,1,2',
        f'2,task 2 text,"{STOVE};{MOKA}",taskctx,0,2']
    md = (d / "report.md").read_text()
    section = md[md.index("## Goal terms that failed"):]
    assert "| Task | Terms not holding | Original | TaskCtx |" in section
    assert f"| 0: task 0 text | `{SAUCE}` | 2/4 | 0/4 |" in section
    assert f"| 0: task 0 text | `{SOUP}` + `{SAUCE}` | 1/4 | 0/4 |" in section
    assert f"| 2: task 2 text | `{STOVE}` + `{MOKA}` | 1/2 | 0/2 |" in section


def test_failing_terms_of_an_old_csv_are_reported_as_not_recorded(tmp_path):
    d = tmp_path / "direct"
    rows = _rows("direct", {i: [_first(3)] * 3 for i in IFACES})
    legacy = [c for c in COLUMNS if c not in ("goal_terms", "failed_terms", "pointer")]
    d.mkdir()
    text = ",".join(legacy) + "\n" + "".join(
        ",".join(str(r[c]) for c in legacy) + "\n" for r in rows)
    (d / "episodes.csv").write_text(text)
    written = report.build(d, resamples=100, plots=False)
    assert "failing_terms.csv" not in written
    assert "predates the `goal_terms` column" in (d / "report.md").read_text()


# ----------------------------------------------------------------------------- three runs


def test_study_win_counts_follow_from_its_per_run_values():
    # The paper's Tables 2 and 3, run by run: direct Stage-State beats TaskCtx in runs 1 and
    # 2 (45.80 > 44.62, 62.08 > 49.00; 55.20 < 57.09), ...; continuation Stage-State beats
    # both in all three runs, TaskCtx beats Original only in run 1 (53.89 > 47.60).
    assert report.study_wins("direct") == {("taskctx", "original"): (1, 3),
                                           ("stage_state", "original"): (2, 3),
                                           ("stage_state", "taskctx"): (2, 3)}
    assert report.study_wins("continuation") == {("taskctx", "original"): (1, 3),
                                                 ("stage_state", "original"): (3, 3),
                                                 ("stage_state", "taskctx"): (3, 3)}
    assert report.study_wins("matched") == {}


def test_readme_block_shows_both_intervals_and_the_studys_win_counts(tmp_path):
    succ = {"original": [_first(12)] * 3, "stage_state": [_first(10), _first(14), _first(12)],
            "taskctx": [_first(8)] * 3}
    for arr in ("direct", "continuation"):
        write_rows(tmp_path / arr / "episodes.csv", _rows(arr, succ))
    block = report.readme_block(tmp_path, resamples=300)
    direct, continuation = block.split("### Baseline-first continuation")
    # Stage-State - Original: -10, +10, 0 -> mean 0, sd 10, t half-width 24.84
    assert "| -10.00 | +10.00 | +0.00 | +0.00 | [" in direct
    assert "] | [-24.84, +24.84] | 1/3 | 2/3 |" in direct
    assert "] | [-24.84, +24.84] | 1/3 | 3/3 |" in continuation
    for part in (direct, continuation):
        assert "Paired t 95% CI (df 2)" in part and "Study: runs A > B" in part
        assert "Our bootstrap 95% CI excludes 0 | Our t 95% CI excludes 0 |" in part


T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 10: 2.228, 20: 2.086, 29: 2.045,
        30: 2.042}  # two-sided 95% critical values, any t table (e.g. NIST/SEMATECH 1.4.4.2)


def _t_cdf_by_quadrature(q: float, df: int) -> float:
    """Independent float64 reference: 0.5 + the integral of the t density over [0, q]
    (composite Simpson, 20,000 panels, density from lgamma)."""
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
    x = np.linspace(0.0, q, 40_001)
    f = c * (1.0 + x * x / df) ** (-(df + 1) / 2)
    h = x[1] - x[0]
    return 0.5 + h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())


def test_t_quantiles_match_the_tables_and_an_independent_quadrature():
    from stagejax.experiment import stats

    for df, value in T975.items():
        assert round(stats.student_t_quantile(0.975, df), 3) == value, df
    for df in range(1, 31):
        for p in (0.6, 0.9, 0.975, 0.995):
            q = stats.student_t_quantile(p, df)
            assert _t_cdf_by_quadrature(q, df) == pytest.approx(p, abs=1e-9), (df, p)
    # df 1 and 2 have closed forms: tan(pi (p - 1/2)) and (2p - 1) / sqrt(2 p (1 - p))
    for p in (0.55, 0.8, 0.975, 0.999):
        assert stats.student_t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)),
                                                               rel=1e-12)
        assert stats.student_t_quantile(p, 2) == pytest.approx(
            (2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 200), st.floats(0.001, 0.999))
def test_t_quantile_inverts_the_cdf_and_is_symmetric(df, p):
    from stagejax.experiment import stats

    q = stats.student_t_quantile(p, df)
    assert stats.student_t_cdf(q, df) == pytest.approx(p, abs=1e-12)
    assert stats.student_t_quantile(1 - p, df) == pytest.approx(-q, rel=1e-9, abs=1e-12)
    # heavier tails than the normal: |t| beyond |z| at the same p
    z = statistics.NormalDist().inv_cdf(p)
    assert abs(q) > abs(z) or abs(p - 0.5) < 1e-9


def test_paired_t_interval_of_three_runs():
    from stagejax.experiment import stats

    # the study's direct Stage-State - Original: -19.00, +3.12, +6.60 -> mean -3.09,
    # sd 13.885; 4.303 * 13.885 / sqrt(3) = 34.49
    lo, hi = stats.paired_t_interval([45.80 - 64.80, 62.08 - 58.96, 55.20 - 48.60])
    assert (round(lo, 2), round(hi, 2)) == (-37.59, 31.40)
    assert all(math.isnan(v) for v in stats.paired_t_interval([5.0]))
