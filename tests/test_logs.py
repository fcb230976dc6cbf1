"""Watching a run (issue 16, item 4): training appends `train_log.jsonl` as it goes (one line
per `log_every` steps) and TensorBoard event files; every CLI command copies what it prints
to OUT/logs/<command>.log."""

import dataclasses
import json
import struct

import numpy as np
import pytest

from model_fixtures import prompt_table, sample_uniform, synthetic_dataset, tiny_cfg
from stagejax import run
from stagejax.model import policy, train

import jax

CFG = tiny_cfg()
CFG = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, log_every=2))
TOK, PROMPTS = prompt_table(CFG)
DATA = synthetic_dataset(8, CFG.camera.resolution)
KEYS = {"step", "steps", "loss", "lr", "grad_norm", "steps_per_s", "train_s"}


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _tb_scalars(folder):
    """{tag: [(step, value)]} from the TFRecord event files (length u64, crc u32, Event proto,
    crc u32), decoded with tensorboardX's own Event proto."""
    from tensorboardX.proto import event_pb2

    out = {}
    for f in sorted(folder.glob("events.out.tfevents.*")):
        data = f.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            ev = event_pb2.Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def test_train_writes_jsonl_as_it_goes_and_resumes_consistently(tmp_path):
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    jsonl = tmp_path / "ckpt" / "train_log.jsonl"
    seen = []  # lines in the file after each chunk: it is written while training runs
    snap = train.Snapshot(str(tmp_path / "s.snapshot"), "run-a", every_s=0.0)
    tb = tmp_path / "tb"
    recipe, data = CFG.train.recipe("finetune", steps=6), train.TrainData(DATA, PROMPTS,
                                                                         sample_uniform)
    first = train.train(params, recipe, CFG, data, [101], [2], train.TrainOptions(
        snapshot=snap, jsonl_path=jsonl, tensorboard=tb,
        on_chunk=lambda done, s: seen.append(len(_lines(jsonl)))))
    assert seen == [1, 2, 3]  # 6 steps, log_every 2: one line per chunk, appended each time
    lines = _lines(jsonl)
    assert [set(r) for r in lines] == [KEYS] * 3
    assert [r["step"] for r in lines] == [2, 4, 6] and all(r["steps"] == 2 for r in lines)
    loss = np.asarray(first.log["loss"])  # the per-step values of the JSON log
    np.testing.assert_allclose([r["loss"] for r in lines], loss.reshape(3, 2).mean(1))
    assert [r["lr"] for r in lines] == [first.log["lr"][i] for i in (1, 3, 5)]
    assert all(r["steps_per_s"] > 0 and np.isfinite(r["grad_norm"]) for r in lines)
    # The killed-run picture of the resume test in test_train.py: the snapshot holds step 4 of
    # 6. The stale file also carries a line past it, as a killed run's file would.
    with open(jsonl, "a") as f:
        f.write(json.dumps({"step": 8, "stale": True}) + "\n")
    resumed = train.train(params, recipe, CFG, data, [101], [2], train.TrainOptions(
        snapshot=snap, jsonl_path=jsonl, tensorboard=tb))
    assert resumed.log["resumed_at_step"] == 4
    again = _lines(jsonl)
    assert [r["step"] for r in again] == [2, 4, 6]  # rewritten from the snapshot, then appended
    for a, b in zip(lines, again):  # the same training, so the same numbers
        assert (a["loss"], a["lr"], a["grad_norm"]) == (b["loss"], b["lr"], b["grad_norm"])
    # write_log (what the runner calls in the published folder) writes the same lines beside
    train.write_log(tmp_path / "pub" / "train_log.json", resumed.log)
    assert _lines(tmp_path / "pub" / "train_log.jsonl") == again
    pytest.importorskip("tensorboardX")
    scalars = _tb_scalars(tb)
    assert {"loss", "lr", "grad_norm", "steps_per_s"} <= set(scalars)
    # the resumed run purged the events after step 4 and wrote step 6 again
    assert sorted({s for s, _ in scalars["loss"]}) == [2, 4, 6]
    got = dict(scalars["loss"])
    np.testing.assert_allclose([got[s] for s in (2, 4, 6)], [r["loss"] for r in again],
                               rtol=1e-6)


def test_cli_command_copies_what_it_prints_to_out_logs(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()  # a hand-made, empty run folder: `report` refuses it with a message
    assert run.main(["report", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "episodes.csv" in err
    log = (out / "logs" / "report.log").read_text().splitlines()
    assert log[0].startswith("# ") and log[0].endswith(f"report --out {out}")
    assert "\n".join(log[1:]) + "\n" == err  # what the terminal showed, nothing else
    assert run.main(["report", "--out", str(out)]) == 2  # a second run appends
    capsys.readouterr()
    assert (out / "logs" / "report.log").read_text().count("# ") == 2
    assert sorted(p.name for p in out.iterdir()) == [".lock", "logs"]  # beside the step folders


def test_command_log_tees_stdout_and_restores_streams(tmp_path, capsys):
    import sys

    before = sys.stdout, sys.stderr
    with run.command_log(tmp_path, "demos", ["demos", "--preset", "smoke"]) as path:
        print("[demos] task 0: 2 demos")
        print("warning: x", file=sys.stderr)
    assert (sys.stdout, sys.stderr) == before
    cap = capsys.readouterr()
    assert cap.out == "[demos] task 0: 2 demos\n" and cap.err == "warning: x\n"
    assert path == tmp_path / "logs" / "demos.log"
    body = path.read_text().splitlines()[1:]
    assert body == ["[demos] task 0: 2 demos", "warning: x"]


def test_refused_command_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "o"
    assert run.main(["direct", "--preset", "smoke", "--tasks", "12", "--out", str(out)]) == 2
    assert "unknown task 12" in capsys.readouterr().err
    assert not out.exists()
