"""benchmarks/lease.py, the lease driver, with the unit command on stand-in jobs
(`tests/unit_fakes.py`: the real CLI, runner and bundles, no MJX): which seed runs next
(published bundles skipped), the deadline, the background unit surviving its command, the
bundle copied out (at most 8 files, one folder down), the exit codes, a failing unit."""

import json
import shutil
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bench_loader import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
FAKE_UNIT = f"{sys.executable} {ROOT / 'tests' / 'unit_fakes.py'}"


@pytest.fixture
def lease(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    mod = load_benchmark("lease")

    def call(verb, dest=None, *extra, unit_cmd=FAKE_UNIT, deadline="120"):
        argv = [verb, *([str(dest)] if dest else []), "--preset", "smoke",
                "--root", str(tmp_path / "root"), "--units-dir", str(tmp_path / "published"),
                "--unit-cmd", unit_cmd, "--deadline", deadline, "--poll", "0.5",
                "--status-every", "1", *extra]
        return mod.main(argv)
    return mod, call, tmp_path


def _files_under(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()]


def test_units_run_in_the_background_across_calls_skipping_published_seeds(lease, capsys,
                                                                          monkeypatch):
    mod, call, tmp = lease
    # Seed 101 is published already (a bundle of the same config in the repo's folder).
    seed101 = tmp / "first"
    assert call("loop", seed101, "--seeds", "101,") == 0
    bundle = next(p for p in seed101.iterdir() if p.is_dir())
    assert bundle.name == "smoke-101"
    (tmp / "published").mkdir()
    info = json.loads((bundle / "unit.json").read_text())
    assert info["study_seeds"] == [101]
    shutil.rmtree(tmp / "root")
    # ... but the study's seed list is the preset's (101, 202): a different plan, the same
    # config hash, so 101's bundle counts as published.
    shutil.copytree(bundle, tmp / "published" / "smoke-101")
    capsys.readouterr()

    monkeypatch.setenv("UNIT_FAKES_SLEEP", "2")  # each of the unit's 6 fine-tunes: 2 s
    t0 = time.monotonic()
    assert call("start", tmp / "out1", deadline="8") == mod.EXIT_NOT_DONE
    assert time.monotonic() - t0 < 8 + 1  # back by its deadline (a poll early, at most)
    out = capsys.readouterr().out
    assert "started the unit of seed 202" in out and "unit of seed 101" not in out
    assert "1 of 2 seeds published (101)" in out and "seed 202: " in out
    assert [p.name for p in (tmp / "out1").iterdir()] == [mod.STATUS_FILE]
    state = json.loads((tmp / "root" / mod.STATE).read_text())
    assert state["job"]["seed"] == 202 and mod.pid_alive(state["job"]["pid"])  # still running

    assert call("wait", tmp / "out2", deadline="200") == 0  # it finishes and is copied out
    out = capsys.readouterr().out
    assert "the unit of seed 202 finished" in out and "every seed published" in out
    files = _files_under(tmp / "out2")
    assert len(files) <= 8 and all(len(p.relative_to(tmp / "out2").parts) <= 2 for p in files)
    copied = tmp / "out2" / "smoke-202"
    assert json.loads((copied / "unit.json").read_text())["seed"] == 202
    assert sorted(p.name for p in copied.iterdir()) == sorted(
        p.name for p in (tmp / "root" / "bundles" / "smoke-202").iterdir())
    # The same call again: nothing left to run or copy.
    assert call("wait", tmp / "out3") == 0
    assert "every seed published" in capsys.readouterr().out


def test_status_lines_have_the_step_elapsed_and_an_eta(lease, tmp_path):
    mod = lease[0]
    log = tmp_path / "unit.log"
    now = 1000.0
    log.write_text(textwrap.dedent("""\
        900 [direct 0/6 | 0s elapsed, ETA ?] 3 (seed, interface) cells
        900 [demos] building /r/demos
        950 [demos] done in 50s (compile 40s)
        950 [corpus] reusing /r/pretrain/corpus
        960 [direct/101:original+101:taskctx+101:stage_state/train] training 3 members
    """))
    est = dict.fromkeys(mod.KINDS, 100.0)
    step, left = mod.step_status(log, est, now)
    assert step == "direct train (0m40s in)"
    assert left == pytest.approx(60 + 3 * 100)  # the rest of this step, then three more
    assert mod.step_status(log, {}, now) == ("direct train", None)
    est, source = mod.estimates_from([], "paper")
    assert source == "the H100 estimate" and set(est) == set(mod.KINDS)


def test_a_failing_unit_is_started_again_once_then_the_driver_stops(lease, tmp_path, capsys):
    mod, call, tmp = lease
    stub = tmp / "stub.py"
    stub.write_text(textwrap.dedent(f"""\
        import json, sys
        if "--plan" in sys.argv:
            print(json.dumps({{"preset": "smoke", "config_hash": "abc", "study_seeds": [101],
                               "out": "x"}}))
            sys.exit(0)
        print("[demos] building /x", flush=True)
        sys.exit(1)
    """))
    cmd = f"{sys.executable} {stub}"
    assert call("wait", tmp / "o1", unit_cmd=cmd, deadline="60") == mod.EXIT_FAILED
    out = capsys.readouterr().out
    assert out.count("started the unit of seed 101") == 2
    assert "failure 2" in out and "[demos] building /x" in out
    assert call("wait", tmp / "o2", unit_cmd=cmd) == mod.EXIT_FAILED  # and stays stopped
    assert "failed 2 times; stopped" in capsys.readouterr().out


def test_wait_needs_a_destination(lease):
    mod = lease[0]
    with pytest.raises(SystemExit):
        mod.main(["wait"])


CURVE_STUB = """\
import json, sys, time
from pathlib import Path
argv = sys.argv[1:]
out, dest = Path(argv[argv.index("--out") + 1]), Path(argv[argv.index("--json") + 1])
out.mkdir(parents=True, exist_ok=True)
calls = out / "calls"
calls.write_text(calls.read_text() + "x" if calls.exists() else "x")
fail = "--fail" in argv and len(calls.read_text()) < int(argv[argv.index("--fail") + 1]) + 1
points = {}
for step in (0, 1000):
    print(f"[curve today] step {step}/1000", flush=True)
    time.sleep(1.5)
    points[str(step)] = 0.1
    dest.write_text(json.dumps({"argv": argv, "recipes": {"today": {"success": points}}}))
if fail:
    print("boom", flush=True)
    sys.exit(1)
"""


def test_the_curve_job_runs_in_the_background_and_brings_back_what_it_has(lease, tmp_path,
                                                                         capsys):
    """`--job curve`: learning_curve.py (a stand-in here) started in its own session by the
    first call, still running after it, its JSON copied out as it stands on every call; its
    default arguments are issue 32 item 5.2's (today vs libero10 at 0, 1k, 2.5k, 5k)."""
    mod, call, tmp = lease
    stub = tmp / "curve_stub.py"
    stub.write_text(CURVE_STUB)
    cmd = f"{sys.executable} {stub}"
    assert call("start", tmp / "o1", "--job", "curve", unit_cmd=cmd,
                deadline="2") == mod.EXIT_NOT_DONE
    state = json.loads((tmp / "root" / mod.CURVE_STATE).read_text())
    assert mod.pid_alive(state["job"]["pid"])  # outlives its command
    assert "started the learning curve" in capsys.readouterr().out
    assert call("wait", tmp / "o2", "--job", "curve", unit_cmd=cmd, deadline="60") == 0
    got = json.loads((tmp / "o2" / mod.CURVE_RESULT).read_text())
    assert got["recipes"]["today"]["success"] == {"0": 0.1, "1000": 0.1}
    argv = got["argv"]
    assert argv[argv.index("--preset") + 1] == "smoke"
    assert [argv[i + 1] for i, a in enumerate(argv) if a == "--recipe"] == ["today", "libero10"]
    assert argv[argv.index("--at") + 1] == "0,1000,2500,5000"
    assert "[curve today] step 1000/1000" in (tmp / "o2" / mod.CURVE_LOG).read_text()
    assert len(_files_under(tmp / "o2")) <= 8
    assert (tmp / "root" / "curve" / "calls").read_text() == "x"  # one run, not restarted
    assert call("wait", tmp / "o3", "--job", "curve", unit_cmd=cmd) == 0  # done stays done


def test_a_failing_curve_is_restarted_once_then_the_driver_stops(lease, tmp_path, capsys):
    mod, call, tmp = lease
    stub = tmp / "curve_stub.py"
    stub.write_text(CURVE_STUB)
    cmd = f"{sys.executable} {stub}"
    # fails on its first run only: the restart (a resume for the real script) finishes it
    assert call("wait", tmp / "o1", "--job", "curve", unit_cmd=cmd, deadline="60",
                *("--", "--recipe", "mine", "--fail", "1")) == 0
    out = capsys.readouterr().out
    assert out.count("started the learning curve") == 2 and "failure 1" in out
    got = json.loads((tmp / "o1" / mod.CURVE_RESULT).read_text())
    assert "libero10" not in got["argv"] and "mine" in got["argv"]  # -- replaces the defaults
    shutil.rmtree(tmp / "root")
    assert call("wait", tmp / "o2", "--job", "curve", unit_cmd=cmd, deadline="60",
                *("--", "--fail", "5")) == mod.EXIT_FAILED
    assert "failed 2 times; stopped" in capsys.readouterr().out
    assert (tmp / "o2" / mod.CURVE_RESULT).is_file()  # what it had still comes back
