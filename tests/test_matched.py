"""The matched-budget arrangement (issue 19, item 3): Original fine-tuned directly for
direct + continuation steps, with direct's seeds and data stream, reported beside
continuation. Fast tests fake the training; the slow test runs it through the smoke preset."""

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax import run
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import report
from stagejax.experiment import groups, jobs
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.experiment.runner import RunOptions, Runner
from step_fakes import fake_job, skip_steps
from stagejax.rollout.csv import COLUMNS, write_rows

ROOT = Path(__file__).resolve().parents[1]
SMOKE = C.get_preset("smoke")


def _quiet(cfg, out, **kw):
    return Runner(cfg, RunOptions(out=out, **kw), stream=open(os.devnull, "w"))


# ----------------------------------------------------------------------------- runner


def test_matched_cells_keys_and_folders():
    r = Runner(SMOKE, RunOptions(out=Path("x")))
    assert "matched" in ARRANGEMENTS
    assert groups.cells(SMOKE, "matched") == [(s, "original") for s in SMOKE.train.seeds]
    assert r.folder("finetune", At("matched", 101, "original")) == Path("x/matched/101/original/ckpt")
    key = r.key("finetune", At("matched", 101, "original"))
    assert key != r.key("finetune", At("direct", 101, "original"))
    assert {"direct_steps", "continuation_steps"} <= set(key["config"]["train"])
    longer = Runner(dataclasses.replace(SMOKE, train=dataclasses.replace(
        SMOKE.train, continuation_steps=9)), RunOptions(out=Path("x")))
    assert longer.key("finetune", At("matched", 101, "original")) != key  # its budget
    assert longer.key("finetune", At("direct", 101, "original")) == r.key(
        "finetune", At("direct", 101, "original"))
    # The matched Original does not start from a direct checkpoint (no "source" upstream).
    assert "source" not in key["upstream"] and "pretrain" in key["upstream"]
    narrow = dataclasses.replace(SMOKE, interfaces=("taskctx",))
    with pytest.raises(ConfigError, match="matched trains only \\['original'\\]"):
        groups.cells(narrow, "matched")


def test_matched_trains_original_from_the_source_for_both_budgets(tmp_path, monkeypatch):
    """Same seed and same start as direct's Original, direct + continuation steps."""
    calls = []
    skip_steps(monkeypatch, "demos", "pretrain")

    def fake_finetune(src, inits, recipe, cells, **kw):
        (init_ckpt,), ((seed, interface),) = inits, cells
        calls.append((Path(init_ckpt).relative_to(tmp_path).as_posix(), interface,
                       recipe.steps, seed))
        return [None], None

    monkeypatch.setattr(jobs, "finetune", fake_finetune)
    monkeypatch.setattr(jobs, "save_cell", lambda *a, **k: {})
    r = _quiet(SMOKE, tmp_path)
    r.make("finetune", At("direct", 202, "original"))
    r.make("finetune", At("matched", 202, "original"))
    budget = SMOKE.train.direct_steps + SMOKE.train.continuation_steps
    assert calls == [("pretrain/ckpt", "original", SMOKE.train.direct_steps, 202),
                     ("pretrain/ckpt", "original", budget, 202)]
    assert art.check_complete(r.folder("finetune", At("matched", 202, "original")),
                              r.key("finetune", At("matched", 202, "original")))


def test_grouped_matched_trains_every_seed_in_one_program(tmp_path, monkeypatch):
    seen = []
    skip_steps(monkeypatch, "demos", "pretrain")
    monkeypatch.setattr(jobs, "finetune",
                        lambda src, inits, recipe, members, **kw:
                        seen.append((inits, members, recipe.steps)) or ([None] * len(members), None))
    monkeypatch.setattr(jobs, "save_cell", lambda *a, **k: {})
    r = _quiet(C.override(SMOKE, ["train.group=all"]), tmp_path)
    r.make("finetune", At("matched", 101, "original"))
    (inits, members, steps), = seen
    assert members == [(s, "original") for s in SMOKE.train.seeds]
    assert inits == [r.folder("pretrain")] * len(members)
    assert steps == SMOKE.train.direct_steps + SMOKE.train.continuation_steps


def test_matched_is_a_command(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(Runner, "run_arrangement",
                        lambda self, name: ran.append((name, self.cfg.train.seeds)))
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    assert run.main(["matched", "--preset", "smoke", "--seeds", "3", "--out",
                     str(tmp_path / "o")]) == 0
    assert ran == [("matched", (101, 202, 303))]
    assert "matched" in run.commands()


# ----------------------------------------------------------------------------- report


def _rows(arrangement, successes, seeds=(101, 202, 303), per_task=10):
    """successes[interface] = successes per run (episodes 0..k-1 of task 0 succeed)."""
    rows = []
    for iface, ks in successes.items():
        for j, (seed, k) in enumerate(zip(seeds, ks)):
            for e in range(per_task):
                row = {c: "" for c in COLUMNS}
                row.update({"arrangement": arrangement, "interface": iface, "run": j + 1,
                            "train_seed": seed, "task_id": 0, "task": "task 0", "episode": e,
                            "init_state": e, "success": int(e < k), "steps": 100,
                            "final_stage": 1, "K": 3, "rollout_seed": 7001})
                if "pointer" in row:
                    row["pointer"] = "learned"
                rows.append(row)
    return rows


def test_matched_beside_continuation_on_a_hand_made_csv(tmp_path):
    # 10 episodes per cell. Continuation: Original 5, 5, 5; TaskCtx 6, 4, 5; Stage-State
    # 8, 7, 6 successes. Matched Original: 4, 6, 2 (and a fourth seed continuation lacks).
    write_rows(tmp_path / "continuation" / "episodes.csv", _rows("continuation", {
        "original": [5, 5, 5], "taskctx": [6, 4, 5], "stage_state": [8, 7, 6]}))
    write_rows(tmp_path / "matched" / "episodes.csv",
               _rows("matched", {"original": [4, 6, 2, 9]}, seeds=(101, 202, 303, 404)))
    (tmp_path / "matched" / "config.json").write_text(json.dumps(
        {"train": {"direct_steps": 5000, "continuation_steps": 1000}}))
    report.build_report(tmp_path, resamples=400, plots=False)
    # By hand, in points against matched (40, 60, 20; mean 40 ± 20):
    #   Original   +10, -10, +30 -> mean +10, sd 20.00 -> (1.96 * 20 / 3)^2 = 170.7 -> 171
    #   TaskCtx    +20, -20, +30 -> mean +10, sd sqrt(1400 / 2) = 26.46 -> 298.8 -> 299
    #   Stage-St.  +40, +10, +40 -> mean +30, sd sqrt(600 / 2) = 17.32 -> 128.05 -> 129
    lines = (tmp_path / "matched" / "matched_vs_continuation.csv").read_text().splitlines()
    assert lines[0].endswith(",run_1,run_2,run_3")
    got = {tuple(l.split(",")[:2]): l.split(",") for l in lines[1:]}
    expected = {"original": ("10.00", "20.00", "171", ["10.00", "-10.00", "30.00"]),
                "taskctx": ("10.00", "26.46", "299", ["20.00", "-20.00", "30.00"]),
                "stage_state": ("30.00", "17.32", "129", ["40.00", "10.00", "40.00"])}
    assert set(got) == {(i, "matched_original") for i in expected}
    for i, (mean, sd, needed, per_run) in expected.items():
        row = got[(i, "matched_original")]
        assert (row[2], row[3], row[7], row[9]) == ("3", mean, sd, needed), row
        assert row[13:] == per_run
        low, high = float(row[4]), float(row[5])
        assert low <= float(mean) <= high
    # paired t over the 3 runs, Original: 10 -+ 4.303 * 20 / sqrt(3) = 10 -+ 49.68
    assert got[("original", "matched_original")][10:13] == ["-39.68", "59.68", "49.68"]
    md = (tmp_path / "matched" / "report.md").read_text()
    assert "## Continuation against the matched budget" in md
    assert "runs = train seeds 101, 202, 303 (those of both arrangements)" in md
    assert "| Original (continuation) | 50.00 | 50.00 | 50.00 | 50.00 ± 0.00 |" in md
    assert "| TaskCtx (continuation) | 60.00 | 40.00 | 50.00 | 50.00 ± 10.00 |" in md
    assert "| Original (matched budget) | 40.00 | 60.00 | 20.00 | 40.00 ± 20.00 |" in md
    assert ("| Ordinal Stage-State (continuation) − Original (matched budget) | +40.00 | "
            "+10.00 | +40.00 | +30.00 |") in md
    assert "matched: Original for 6000 steps from the source checkpoint" in md
    # continuation's own report carries the same section; the README block too
    assert "## Continuation against the matched budget" in (
        tmp_path / "continuation" / "report.md").read_text()
    block = (tmp_path / "README_tables.md").read_text()
    assert "### Matched budget beside continuation (matched)" in block
    assert "| Original (matched budget) | 40.00 | 60.00 | 20.00 | 40.00 ± 20.00 |" in block


def test_matched_without_shared_seeds_is_a_clear_error(tmp_path):
    write_rows(tmp_path / "continuation" / "episodes.csv",
               _rows("continuation", {"original": [5]}, seeds=(101,)))
    write_rows(tmp_path / "matched" / "episodes.csv",
               _rows("matched", {"original": [4]}, seeds=(909,)))
    with pytest.raises(report.InputError, match="share no train seed"):
        report.matched_results(tmp_path)


# ----------------------------------------------------------------------------- smoke run


@pytest.mark.slow
def test_matched_and_a_seed_count_through_the_smoke_protocol(tmp_path):
    """direct, continuation and matched of the smoke preset with `--seeds 2` (101, 202) and
    the fine-tunes of each arrangement in capped groups; the report sets matched beside
    continuation."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": str(tmp_path / "jax"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    for command in ("direct", "continuation", "matched"):
        proc = subprocess.run([sys.executable, "-m", "stagejax.run", command, "--preset", "smoke",
                               "--out", str(out), "--seeds", "2", "--train-group", "all",
                               "--group-size", "4"], env=env, capture_output=True, text=True,
                              timeout=2400)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    with open(out / "matched" / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cfg = SMOKE
    assert len(rows) == len(cfg.rollout.tasks) * cfg.rollout.episodes_per_task * 2
    assert {(r["interface"], r["train_seed"]) for r in rows} == {("original", "101"),
                                                                 ("original", "202")}
    budget = cfg.train.direct_steps + cfg.train.continuation_steps
    for seed in (101, 202):
        log = json.loads((out / "matched" / str(seed) / "original" / "ckpt" /
                          jobs.TRAIN_LOG).read_text())
        assert max(log["step"]) == budget, log["step"]
        # 6 direct cells under a cap of 4: two programs of 3 members
        marker = art.read_marker(out / "direct" / str(seed) / "taskctx" / "ckpt")
        assert len(marker["key"]["extra"]["group"]) == 3
    assert "## Continuation against the matched budget" in (out / "matched" / "report.md").read_text()
