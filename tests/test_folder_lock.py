"""Contract: one run per run folder. A second command on a folder that a live run holds stops
at once with one error naming the holder; a lock left by a killed run does not block; --wait
waits for the holder instead."""

from __future__ import annotations

import os
import platform
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from stagejax import run
from stagejax._host import LOCK_FILE, FolderBusy, folder_lock

ROOT = Path(__file__).resolve().parents[1]

HOLDER = textwrap.dedent("""
    import sys, time
    from stagejax._host import folder_lock
    with folder_lock(sys.argv[1], "holder"):
        print("held", flush=True)
        time.sleep(float(sys.argv[2]))
""")


def _hold(folder: Path, seconds: float) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder), str(seconds)],
                            stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_command_is_refused_naming_the_holder(tmp_path, capsys):
    holder = _hold(tmp_path, 60)
    try:
        t0 = time.perf_counter()
        rc = run.main(["demos", "--preset", "smoke", "--out", str(tmp_path)])
        took = time.perf_counter() - t0
    finally:
        holder.kill()
        holder.wait()
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and err.count("\n") == 1
    assert f"pid {holder.pid} on {platform.node()}" in err and "holder" in err
    assert str(tmp_path / LOCK_FILE) in err
    assert took < 30  # refused at once, not after building anything
    assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_FILE]  # nothing written


def test_a_killed_holder_leaves_no_lock(tmp_path):
    holder = _hold(tmp_path, 60)
    with pytest.raises(FolderBusy):
        with folder_lock(tmp_path, "second"):
            pass
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    assert (tmp_path / LOCK_FILE).is_file()  # the file stays; the kernel dropped the lock
    with folder_lock(tmp_path, "after the kill") as path:
        assert f'"pid": {os.getpid()}' in path.read_text()


def test_wait_blocks_until_the_holder_finishes(tmp_path):
    holder = _hold(tmp_path, 1.5)
    said = []
    t0 = time.perf_counter()
    with folder_lock(tmp_path, "waiter", wait=True, log=said.append):
        waited = time.perf_counter() - t0
    holder.wait()
    assert len(said) == 1 and f"pid {holder.pid}" in said[0]
    assert waited > 1.0  # it held the lock for 1.5 s after saying so


def test_the_lock_holds_within_one_process_too(tmp_path):
    # flock locks an open file description, so a second open in the same process conflicts:
    # a program that runs two commands on one folder side by side is refused as well
    with folder_lock(tmp_path, "first"):
        with pytest.raises(FolderBusy, match="'first'"):
            with folder_lock(tmp_path, "second"):
                pass
    with folder_lock(tmp_path, "again"):
        pass


def test_a_full_disk_is_one_error_line(tmp_path, monkeypatch, capsys):
    # Real disk-full runs are in benchmarks/faults.py; here: the CLI's handling of ENOSPC
    # raised mid-step, with the command log on the same full disk.
    import errno

    from step_fakes import fake_job

    def full(run_, call):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "demos/x.npz"))

    fake_job(monkeypatch, "demos", full)  # (after the runner's "[demos] building" line)
    real_tee_write = run._Tee.write

    def failing_log_write(self, text):  # the log file's disk is full too
        if self._log is not None and "building" in text:
            self._log.write = lambda t: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full"))
        return real_tee_write(self, text)

    monkeypatch.setattr(run._Tee, "write", failing_log_write)
    rc = run.main(["demos", "--preset", "smoke", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("error: ")
    assert "demos/x.npz: no space left on the device" in err and "rerun" in err


def test_a_full_disk_without_a_file_name_names_the_run_folder(tmp_path, monkeypatch, capsys):
    import errno

    from step_fakes import fake_job

    def full(run_, call):  # a write through an open file: OSError carries no file name
        raise OSError(errno.ENOSPC, "No space left on device")

    fake_job(monkeypatch, "demos", full)
    assert run.main(["demos", "--preset", "smoke", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path}: no space left on the device (No space left on device); " \
                  "free some space and rerun the same command to resume\n"
