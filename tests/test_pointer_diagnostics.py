"""Report tables of the pointer option: learned vs oracle success (from the CSV's pointer
column) and the learned pointer's diagnostics against the true stage (from records.npz).
Every expected number below is computed by hand from the hand-made inputs."""

import csv
import io

import numpy as np

from stagejax.experiment import report
from stagejax.rollout.csv import COLUMNS

# per interface: (learned successes, oracle successes) of task 0 episodes 0..3, seed 101
SUCCESS = {"original": ([1, 1, 0, 0], [1, 1, 1, 0]),
           "taskctx": ([1, 0, 0, 0], [1, 1, 0, 0]),
           "stage_state": ([0, 0, 0, 0], [1, 1, 1, 1])}


def _csv(d, pointers=("learned", "oracle")):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for i, per in SUCCESS.items():
        for p, succ in zip(("learned", "oracle"), per):
            if p not in pointers:
                continue
            for e, s in enumerate(succ):
                w.writerow({"arrangement": "direct", "interface": i, "run": 1, "train_seed": 101,
                            "task_id": 0, "task": "task 0 text", "episode": e, "init_state": e,
                            "success": s, "steps": 100 if s else 520, "final_stage": 1, "K": 3,
                            "advance_steps": "", "rollout_seed": 7001, "goal_terms": "",
                            "failed_terms": "", "pointer": p})
    d.mkdir(parents=True, exist_ok=True)
    (d / "episodes.csv").write_text(buf.getvalue())


def test_pointer_source_table_puts_learned_beside_oracle(tmp_path):
    d = tmp_path / "direct"
    _csv(d)
    written = report.build(d, resamples=100, plots=False)
    rows = list(csv.reader(open(written["pointer_source.csv"])))
    assert rows[0][0] == "interface"
    # learned 2/4 = 50 %, oracle 3/4 = 75 %: +25; 1/4 vs 2/4: +25; 0/4 vs 4/4: +100
    assert rows[1:] == [["original", "2", "4", "50.00", "3", "4", "75.00", "+25.00"],
                        ["taskctx", "1", "4", "25.00", "2", "4", "50.00", "+25.00"],
                        ["stage_state", "0", "4", "0.00", "4", "4", "100.00", "+100.00"]]
    md = (d / "report.md").read_text()
    assert "## Pointer source: learned vs oracle" in md
    assert "| Original | 2/4 | 50.00 | 3/4 | 75.00 | +25.00 |" in md
    # the study's table keeps the learned pointer's rows only (no duplicate-row error)
    table = list(csv.reader(open(written["table.csv"])))
    assert [r[2] for r in table[1:]] == ["50.00", "25.00", "0.00"]


def test_no_pointer_source_table_with_one_source(tmp_path):
    d = tmp_path / "direct"
    _csv(d, pointers=("oracle",))
    written = report.build(d, resamples=100, plots=False)
    assert "pointer_source.csv" not in written
    table = list(csv.reader(open(written["table.csv"])))
    assert [r[2] for r in table[1:]] == ["75.00", "50.00", "100.00"]  # the oracle's alone


def _records(path, task_id, stage, true_stage, adv, true_adv, pointer="learned"):
    path.parent.mkdir(parents=True, exist_ok=True)
    pad = lambda a: np.array([list(x) + [-1] * (5 - len(x)) for x in a], np.int32)  # noqa: E731
    np.savez_compressed(path, task_id=np.array(task_id, np.int32),
                        stage=np.array(stage, np.int32), true_stage=np.array(true_stage, np.int32),
                        advance_steps=pad(adv), true_advance_steps=pad(true_adv),
                        interface=np.asarray(1), rollout_seed=np.asarray(7001),
                        pointer=np.asarray(pointer))


def test_pointer_diagnostics_table(tmp_path):
    d = tmp_path / "direct"
    _csv(d, pointers=("learned",))
    # taskctx, seed 101: episodes A, B of task 0 and C of task 2 (6 requests each)
    _records(d / "101" / "taskctx" / "eval" / "records.npz", [0, 0, 2],
             stage=[[1, 1, 1, 2, 2, 0], [1, 1, 2, 2, 3, 3], [1] * 6],
             true_stage=[[1, 1, 2, 2, 2, 0], [1, 1, 1, 1, 1, 2], [1, 1, 2, 2, 3, 3]],
             adv=[[16], [8, 24], []], true_adv=[[8], [32], [8, 24]])
    # ignored: an oracle-pointer cell, and learned records without a true stage (-1)
    _records(d / "101" / "original" / "eval-oracle" / "records.npz", [0], [[1] * 6], [[1] * 6],
             [[]], [[]], pointer="oracle")
    _records(d / "101" / "original" / "eval" / "records.npz", [0], [[1] * 6], [[-1] * 6],
             [[]], [[]])
    written = report.build(d, resamples=100, plots=False)
    rows = list(csv.reader(open(written["pointer_diagnostics.csv"])))
    assert rows[0] == report.POINTER_DIAGNOSTICS_HEADER
    # Task 0: A has 5 live requests, 4 matching (t index 2 differs); B 6 live, 2 matching
    # -> 6/11 = 0.545. Advances: A 16 vs 8 (lag +8); B 8 vs 32 (lag -24, premature) and 24 vs
    # none (premature, no lag) -> 3 advances, 2 paired, mean lag -8.0, 2 premature, 0 missed.
    # Task 2: C 6 requests, 2 matching (0.333), no advances, 2 oracle advances missed.
    assert rows[1:] == [["0", "taskctx", "2", "11", "6", "0.545", "3", "2", "-8.0", "2", "0"],
                        ["2", "taskctx", "1", "6", "2", "0.333", "0", "0", "n/a", "0", "2"]]
    md = (d / "report.md").read_text()
    assert "## Pointer diagnostics (learned pointer vs true stage)" in md
    assert "| 0: task 0 text | TaskCtx | 0.545 (6/11) | -8.0 (n=2) | 2/3 | 0 |" in md


def test_no_diagnostics_without_records(tmp_path):
    d = tmp_path / "direct"
    _csv(d, pointers=("learned",))
    written = report.build(d, resamples=100, plots=False)
    assert "pointer_diagnostics.csv" not in written
    assert "Pointer diagnostics" not in (d / "report.md").read_text()
