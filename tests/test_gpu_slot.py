"""benchmarks/gpu_slot.py with a fake protocol: pieces cut by SIGTERM, the loop, `--once`'s
exit codes, the copies after every piece, the status lines, pass-through and the budget."""

import json
import sys
import textwrap

import pytest

from bench_loader import load_benchmark

# Finishes on its N-th call (N from the pass-through `--set calls=N`); earlier calls leave what
# protocol.py leaves (the ledger, timings.json, a step's DONE marker), then exit 124 at once
# with `--self-stop` (no race between the fake's start and a short piece on a loaded machine),
# else wait for the driver's SIGTERM.
FAKE = textwrap.dedent('''
    import json, os, signal, sys, time
    from pathlib import Path
    argv = sys.argv[1:]
    out = Path(argv[argv.index("--out") + 1])
    need = int(argv[argv.index("--set") + 1].split("=")[1])
    ignore_term = "--ignore-term" in argv
    out.mkdir(parents=True, exist_ok=True)
    ledger_path = out / "protocol_calls.json"
    ledger = json.loads(ledger_path.read_text()) if ledger_path.exists() else {"calls": []}
    ledger["calls"].append({"total_wall_s": 1.0})
    ledger_path.write_text(json.dumps(ledger))
    n = len(ledger["calls"])
    print(f"fake call {n}", flush=True)
    (out / "cache_env").write_text(os.environ.get("STAGEJAX_JAX_CACHE", ""))
    (out / "timings.json").write_text(json.dumps({"steps": {f"step{n}": {}}}))
    (out / "logs").mkdir(exist_ok=True)
    (out / "logs" / "direct.log").write_text(f"direct log after call {n}\\n")
    if n >= 2:
        (out / "demos").mkdir(exist_ok=True)
        (out / "demos" / "DONE.json").write_text("{}")
    if n < need and "--self-stop" in argv:  # as if `timeout` had stopped it right here
        sys.exit(124)
    if n < need:
        signal.signal(signal.SIGTERM, signal.SIG_IGN if ignore_term else
                      (lambda *_: sys.exit(124)))
        time.sleep(60)
        sys.exit(3)  # never reached within a test's piece
    for arr in ("direct", "continuation"):
        (out / arr / "101" / "original" / "ckpt").mkdir(parents=True)
        (out / arr / "101" / "original" / "ckpt" / "DONE.json").write_text("{}")
        (out / arr / "episodes.csv").write_text(f"{arr},ok\\n")
    (out / "run.json").write_text("{}")
    (out / "protocol_done.json").write_text(json.dumps({"argv": argv}))
''')


@pytest.fixture
def slot(tmp_path):
    fake = tmp_path / "fake_protocol.py"
    fake.write_text(FAKE)
    mod = load_benchmark("gpu_slot")

    def run(calls, *extra, dest="dest", piece="60"):
        return mod.main([str(tmp_path / dest), "--out", str(tmp_path / "run"), "--piece", piece,
                         "--protocol-cmd", f"{sys.executable} {fake}",
                         "--set", f"calls={calls}", *extra])
    return mod, run, tmp_path


def test_loop_runs_pieces_until_done_and_copies_after_each(slot, capsys, monkeypatch):
    mod, run, tmp = slot
    monkeypatch.delenv("STAGEJAX_JAX_CACHE", raising=False)
    assert run(3, "--self-stop") == 0
    assert (tmp / "run" / "cache_env").read_text() == str(tmp / "run-jaxcache")
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("[gpu_slot] piece")]
    assert len(lines) == 3
    assert "piece 1 exit 124" in lines[0] and "| not done |" in lines[0]
    assert "steps: nothing yet" in lines[0] and "over 1 call(s)" in lines[0]
    assert "steps: demos" in lines[1]
    assert "piece 3 exit 0" in lines[2] and "| DONE |" in lines[2] and "over 3 call(s)" in lines[2]
    assert "direct train 1 eval 0 +csv" in lines[2]
    dest = tmp / "dest"
    assert (dest / "direct" / "episodes.csv").read_text() == "direct,ok\n"
    assert (dest / "continuation" / "episodes.csv").read_text() == "continuation,ok\n"
    assert (dest / "logs" / "direct.log").read_text() == "direct log after call 3\n"
    assert json.loads((dest / "timings.json").read_text()) == {"steps": {"step3": {}}}
    assert (dest / "run.json").is_file()
    assert len(json.loads((dest / "protocol_calls.json").read_text())["calls"]) == 3
    slot_log = (dest / "gpu_slot.log").read_text()  # every piece's output, in order
    assert [l for l in slot_log.splitlines() if l.startswith("fake call")] == \
        ["fake call 1", "fake call 2", "fake call 3"]
    assert not [p for p in dest.rglob(".*")]  # no temp file left behind
    # The run is done: another call runs no piece and says so.
    assert run(3, "--self-stop") == 0
    assert "already complete" in capsys.readouterr().out
    assert len(json.loads((tmp / "run" / "protocol_calls.json").read_text())["calls"]) == 3


def test_once_runs_one_piece_per_call(slot, capsys):
    mod, run, tmp = slot
    codes = [run(2, "--once", "--self-stop", dest=f"d{i}") for i in range(3)]
    assert codes == [mod.EXIT_NOT_DONE, 0, 0]
    out = capsys.readouterr().out
    assert out.count("fake call") == 2 and "already complete" in out
    assert not (tmp / "d0" / "direct" / "episodes.csv").exists()  # copies after piece 1 only
    assert (tmp / "d0" / "timings.json").is_file()
    assert (tmp / "d1" / "direct" / "episodes.csv").is_file()
    assert (tmp / "d2" / "direct" / "episodes.csv").is_file()  # copied again when done
    assert "| DONE |" in (tmp / "d1" / "gpu_slot_status.txt").read_text()


def test_other_arguments_make_another_run(slot):
    mod, run, tmp = slot
    assert run(1) == 0
    marker = json.loads((tmp / "run" / "protocol_done.json").read_text())
    assert marker["argv"][-2:] == ["--set", "calls=1"]  # the pass-through reached protocol.py
    assert not mod.is_done(tmp / "run", marker["argv"][:-1] + ["calls=2"])


def test_a_piece_is_stopped_by_sigterm_and_the_budget_stops_the_next(slot, capsys):
    mod, run, tmp = slot
    assert run(5, "--budget", "5", piece="4") == mod.EXIT_NOT_DONE  # 4 s fits once, not twice
    out = capsys.readouterr().out
    pieces = [l for l in out.splitlines() if l.startswith("[gpu_slot] piece")]
    assert len(pieces) == 1 and "piece 1 exit 124" in pieces[0]
    assert "less than a piece" in out


def test_a_piece_that_ignores_sigterm_is_killed(slot, monkeypatch):
    mod, run, tmp = slot
    monkeypatch.setattr(mod, "KILL_AFTER", 0.5)
    assert run(2, "--once", "--ignore-term", piece="2") == mod.EXIT_NOT_DONE


def test_piece_longer_than_nine_minutes_is_refused(slot):
    mod, _, tmp = slot
    with pytest.raises(SystemExit):
        mod.main([str(tmp / "dest"), "--piece", "541"])


def test_pieces_without_progress_stop_the_driver(slot, capsys):
    """The fake's only step folder appears in its 2nd call; then nothing changes, so pieces
    3, 4 and 5 make no progress, and the driver stops rather than redo them forever."""
    mod, run, tmp = slot
    assert run(10, "--self-stop") == mod.EXIT_STALLED
    out = capsys.readouterr().out
    assert out.count("fake call") == 5 and "3 piece(s) in a row" in out
    pieces = [l for l in out.splitlines() if l.startswith("[gpu_slot] piece")]
    assert "(no step finished" in pieces[0] and "(no step finished" not in pieces[1]
    # The same count carries over between --once calls (RUN_DIR/gpu_slot.json).
    for f in (tmp / "run").iterdir():
        if f.is_file():
            f.unlink()
    codes = [run(10, "--once", "--self-stop", dest=f"d{i}") for i in range(3)]
    assert codes == [mod.EXIT_NOT_DONE, mod.EXIT_NOT_DONE, mod.EXIT_STALLED]
