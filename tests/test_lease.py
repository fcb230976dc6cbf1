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
