"""benchmarks/protocol.py in pieces: a call stopped by SIGTERM keeps its wall in the ledger,
and the call that finishes sums every call (the runner is faked: this tests the ledger)."""

import json
import os
import signal
import time
from pathlib import Path

import pytest

from bench_loader import load_benchmark


def test_protocol_in_pieces_sums_every_call(tmp_path, monkeypatch):
    from stagejax import run

    out, results = tmp_path / "run", tmp_path / "results"
    state = {"kill": True}

    def fake_main(argv):
        command = argv[0]
        time.sleep(0.05)
        if command == "continuation" and state["kill"]:
            state["kill"] = False
            os.kill(os.getpid(), signal.SIGTERM)  # what `timeout` sends
            time.sleep(1)
        steps = {"demos": {"wall_s": 1.0, "compile_s": 0.5}}
        (Path(argv[argv.index("--out") + 1]) / "timings.json").write_text(json.dumps({"steps": steps}))
        assert "--set" in argv and "train.direct_steps=3" in argv
        return 0

    monkeypatch.setattr(run, "main", fake_main)
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    bench = load_benchmark("protocol")
    args = ["--preset", "smoke", "--out", str(out), "--results", str(results),
            "--set", "train.direct_steps=3"]
    with pytest.raises(SystemExit) as stop:
        bench.main(args)
    assert stop.value.code == 124
    ledger = json.loads((out / "protocol_calls.json").read_text())
    assert len(ledger["calls"]) == 1 and not ledger["calls"][0]["completed"]
    first = ledger["calls"][0]["total_wall_s"]
    assert first > 0 and "direct" in ledger["calls"][0]["wall_s"]
    assert not results.exists()
    assert not (out / "protocol_done.json").exists()  # gpu_slot.py's signal: not done

    assert bench.main(args) == 2  # a non-empty folder needs --resume
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    assert bench.main(args + ["--resume"]) == 0
    ledger = json.loads((out / "protocol_calls.json").read_text())
    assert [c["completed"] for c in ledger["calls"]] == [False, True]
    done = json.loads((out / "protocol_done.json").read_text())
    assert done["argv"] == args + ["--resume"] and done["calls"] == 2
    (result_file,) = results.glob("protocol_smoke_*.json")
    result = json.loads(result_file.read_text())
    assert result["calls"] == 2
    assert result["total_wall_s"] == pytest.approx(first + ledger["calls"][1]["total_wall_s"], abs=0.15)
    assert result["overrides"] == ["train.direct_steps=3"]
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # The same result sits beside the CSVs, and the report heads the README tables with it.
    assert json.loads((out / "run.json").read_text()) == result
    from stagejax.experiment import report

    header = report.run_header(out)
    assert header.startswith(f"Run {result['time'][:10]} on one {result['card']}, preset `smoke`")
    assert "over 2 call(s)" in header
