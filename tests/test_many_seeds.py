"""Many paired seeds (issue 19, item 4): `--seeds N` as a count, capped vmapped groups, and the
report's precision table (paired bootstrap half-width, seeds needed for a ±3-point interval)."""

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax import run
from stagejax.errors import ConfigError
from stagejax.experiment import report
from stagejax.experiment.groups import eval_group, split_group, train_group
from stagejax.experiment.runner import RunOptions, Runner
from stagejax.rollout.csv import COLUMNS, write_rows

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- --seeds


def test_seeds_count_gives_the_studys_pattern():
    assert run.parse_seeds("3") == (101, 202, 303)  # the study's three seeds
    thirty = run.parse_seeds("30")
    assert len(thirty) == 30 and thirty[:4] == (101, 202, 303, 404) and thirty[-1] == 3030
    assert run.parse_seeds("100")[-1] == 10100  # the largest count
    # A single number >= 101 is one seed; a comma makes a list, also of one small seed.
    assert run.parse_seeds("101") == (101,)
    assert run.parse_seeds("4242") == (4242,)
    assert run.parse_seeds("7,") == (7,)
    assert run.parse_seeds("30,") == (30,)
    assert run.parse_seeds("5, 3") == (5, 3)
    with pytest.raises(ConfigError, match=r"count of seeds \(1\.\.100\).*--seeds 0,"):
        run.parse_seeds("0")
    with pytest.raises(ConfigError, match="count below 101"):
        run.parse_seeds("thirty")


def test_seeds_count_reaches_the_config_and_a_bad_one_is_a_cli_error(tmp_path):
    args = run.build_parser().parse_args(["matched", "--preset", "smoke", "--seeds", "30",
                                          "--group-size", "40", "--eval-group-size", "9"])
    cfg = run.resolve_config(args)
    assert cfg.train.seeds == tuple(101 * i for i in range(1, 31))
    assert (cfg.train.group_size, cfg.train.eval_group_size) == (40, 9)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": "off",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "stagejax.run", "direct", "--preset", "smoke",
                           "--seeds", "-2", "--out", "o"], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith("error: --seeds '-2'"), proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()
    with pytest.raises(ConfigError, match="--group-size -1"):
        run.resolve_config(run.build_parser().parse_args(
            ["direct", "--preset", "smoke", "--group-size", "-1"]))


# ----------------------------------------------------------------------------- group cap


def test_split_group_of_90_members():
    members = [(101 * (j // 3 + 1), C.INTERFACES[j % 3]) for j in range(90)]  # 30 x 3
    assert [len(p) for p in split_group(members, 40)] == [30, 30, 30]  # not 40 + 40 + 10
    assert [len(p) for p in split_group(members, 45)] == [45, 45]
    assert [len(p) for p in split_group(members, 89)] == [45, 45]
    assert [len(p) for p in split_group(members, 7)] == [7] * 12 + [6]  # 13 parts: 84 + 6
    assert split_group(members, 0) == [members] == split_group(members, 90)
    assert split_group(members, 1) == [[m] for m in members]
    assert sum(split_group(members, 40), []) == members  # consecutive, in order
    # cap 30: ten whole seeds (all three interfaces) per part
    assert [p[0][0] for p in split_group(members, 30)] == [101, 1111, 2121]


@given(st.integers(0, 300), st.integers(0, 400))
def test_split_group_parts_are_even_and_within_the_cap(n, cap):
    parts = split_group(list(range(n)), cap)
    assert sum(parts, []) == list(range(n))
    sizes = [len(p) for p in parts]
    if cap == 0 or n <= cap:
        assert len(parts) == 1
    else:
        assert len(parts) == math.ceil(n / cap) and max(sizes) <= cap
        assert max(sizes) - min(sizes) <= 1


def test_runner_groups_30_seeds_by_the_cap_and_keys_name_the_members():
    cfg = C.get_preset("smoke")
    seeds = run.parse_seeds("30")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, seeds=seeds, group="all", group_size=40, eval_group_size=20),
        rollout=dataclasses.replace(cfg.rollout, eval_group="all"))
    r = Runner(cfg, RunOptions(out=Path("x")))
    groups = {tuple(train_group(cfg, "direct", s, i)) for s in seeds for i in C.INTERFACES}
    assert sorted(len(g) for g in groups) == [30, 30, 30]
    assert sorted(m for g in groups for m in g) == sorted((s, i) for s in seeds
                                                         for i in C.INTERFACES)
    assert train_group(cfg, "direct", 1111, "original")[0] == (1111, "original")  # 2nd part
    eval_groups = {tuple(eval_group(cfg, "direct", s, i)) for s in seeds for i in C.INTERFACES}
    assert sorted(len(g) for g in eval_groups) == [18] * 5  # ceil(90 / 20) = 5 parts
    # matched has one interface: 30 members, one part under the cap of 40
    assert train_group(cfg, "matched", 202, "original") == [(s, "original") for s in seeds]
    key = r.key("finetune", At("direct", 202, "taskctx"))
    assert key["extra"]["group"] == [list(m) for m in train_group(cfg, "direct", 202, "taskctx")]
    # No cap: the whole arrangement, as before the cap existed.
    uncapped = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, group_size=0))
    assert len(train_group(uncapped, "direct", 202, "taskctx")) == 90


# ----------------------------------------------------------------------------- precision


def test_seeds_needed_for_the_issues_spread():
    # The study's direct Stage-State - Original per run (Table 2): 45.80 - 64.80 = -19.00,
    # 62.08 - 58.96 = +3.12, 55.20 - 48.60 = +6.60. By hand: mean -3.0933, deviations
    # -15.9067, 6.2133, 9.6933, sum of squares 385.59, sd sqrt(385.59 / 2) = 13.885;
    # (1.96 * 13.885 / 3)^2 = 82.3 -> 83 seeds (the issue: "about 80").
    pub = report.PUBLISHED["direct"]
    per_run = [a - b for a, b in zip(pub["stage_state"][0], pub["original"][0])]
    _, sd = report.mean_std(per_run)
    assert sd == pytest.approx(13.885, abs=5e-4)
    assert report.seeds_needed(sd) == 83
    # Continuation: 9.97, 2.69, 1.40 -> sd 4.62 -> (1.96 * 4.62 / 3)^2 = 9.1 -> 10 ("about 9").
    pub = report.PUBLISHED["continuation"]
    per_run = [a - b for a, b in zip(pub["stage_state"][0], pub["original"][0])]
    assert report.seeds_needed(report.mean_std(per_run)[1]) == 10
    # sd 15: (1.96 * 5)^2 = 96.04 -> 97; no spread still needs two runs; one run: unknown.
    assert report.seeds_needed(15.0) == 97
    assert report.seeds_needed(0.0) == 2
    assert report.seeds_needed(math.nan) is None


SEEDS4 = (101, 202, 303, 404)


def _rows(arrangement, successes, per_task=10):
    """successes[interface] = successes per run (episodes 0..k-1 of task 0 succeed)."""
    rows = []
    for iface, ks in successes.items():
        for run_index, (seed, k) in enumerate(zip(SEEDS4, ks)):
            for e in range(per_task):
                row = {c: "" for c in COLUMNS}  # (goal terms, pointer, ...: not read here)
                row.update({"arrangement": arrangement, "interface": iface,
                            "run": run_index + 1, "train_seed": seed, "task_id": 0,
                            "task": "task 0", "episode": e, "init_state": e,
                            "success": int(e < k), "steps": 100, "final_stage": 1, "K": 3,
                            "rollout_seed": 7001})
                if "pointer" in row:
                    row["pointer"] = "learned"
                rows.append(row)
    return rows


def test_precision_table_of_a_hand_made_csv(tmp_path):
    # 10 episodes per cell. Stage-State 6, 5, 8, 3 successes; Original 4, 5, 4, 5:
    # differences +20, 0, +40, -20 points -> mean +10, deviations 10, -10, 30, -30,
    # sd sqrt(2000 / 3) = 25.82; (1.96 * 25.82 / 3)^2 = 284.6 -> 285 runs for ±3.
    d = tmp_path / "direct"
    write_rows(d / "episodes.csv", _rows("direct", {"original": [4, 5, 4, 5],
                                                    "stage_state": [6, 5, 8, 3]}))
    written = report.build(d, resamples=400, plots=False)
    lines = written["precision.csv"].read_text().splitlines()
    assert lines[0] == ("a,b,runs,mean,boot_low,boot_high,boot_half_width,sd_runs,"
                        "normal_half_width,seeds_for_pm3,t_low,t_high,t_half_width")
    a, b, runs, mean, low, high, half, sd, normal, needed, t_lo, t_hi, t_half = lines[1].split(",")
    # paired t over the 4 runs: t(0.975, 3) = 3.182 (any t table); 3.182 * 25.82 / 2 = 41.09
    assert (t_lo, t_hi, t_half) == ("-31.09", "51.09", "41.09")
    assert (a, b, runs, mean, sd, needed) == ("stage_state", "original", "4", "10.00",
                                              "25.82", "285")
    assert float(half) == pytest.approx((float(high) - float(low)) / 2, abs=0.006)
    assert float(low) < 10 < float(high)
    # normal half-width of the 4 runs: 1.96 * 25.82 / 2 = 25.30
    assert normal == "25.30"
    md = (d / "report.md").read_text()
    assert "## Precision of the paired differences" in md
    assert "| Ordinal Stage-State − Original | 4 | +10.00 |" in md and "| 25.82 | 285 |" in md
    block = report.readme_block(tmp_path, resamples=400)
    assert "Runs for ±3" in block and "| 25.82 | 285 |" in block
