"""The cluster launcher (`python -m stagejax.experiment.cluster`) through submitit's own
LocalExecutor: two `smoke` units as two jobs (the unit command on stand-in jobs,
`tests/unit_fakes.py`), their bundles gathered and merged into the CSVs of one
`--seeds 101,202` run, byte for byte. A relaunch runs only the seeds without a bundle."""

import sys
from pathlib import Path

import pytest

import unit_fakes
from stagejax import run
from stagejax.experiment import cluster

pytest.importorskip("submitit")  # the `cluster` extra (in the `test` extra)

ROOT = Path(__file__).resolve().parents[1]
FAKE_UNIT = f"{sys.executable} {ROOT / 'tests' / 'unit_fakes.py'}"


def test_two_units_as_two_local_jobs_merge_to_the_runs_csvs(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("PYTHONPATH", ":".join([str(ROOT), *sys.path]))  # the jobs' imports
    unit_fakes.install(monkeypatch)
    full = tmp_path / "full"
    for command in ("direct", "continuation"):
        assert run.main([command, "--preset", "smoke", "--seeds", "101,202", "--out",
                         str(full)]) == 0
    args = ["--preset", "smoke", "--bundles", str(tmp_path / "bundles"), "--runs",
            str(tmp_path / "runs"), "--executor", "local", "--timeout-min", "10",
            "--gpus-per-job", "0", "--unit-cmd", FAKE_UNIT, "--shared-from", str(full),
            "--merge", str(tmp_path / "merged")]
    capsys.readouterr()
    assert cluster.main(args) == 0
    out = capsys.readouterr().out
    assert "2 seeds, 0 bundled, 2 to run" in out
    assert "seed 101: done" in out and "seed 202: done" in out
    for rel in ("direct/episodes.csv", "continuation/episodes.csv"):
        assert (tmp_path / "merged" / rel).read_bytes() == (full / rel).read_bytes(), rel
    assert len(list((tmp_path / "runs" / "submitit").glob("*_submitted.pkl"))) == 2
    # Everything is bundled: a relaunch submits nothing, and merges again.
    assert cluster.main(args) == 0
    assert "2 bundled, 0 to run" in capsys.readouterr().out


def test_bad_executor_parameters_are_one_error(tmp_path, capsys):
    assert cluster.main(["--preset", "smoke", "--bundles", str(tmp_path / "b"), "--runs",
                         str(tmp_path / "r"), "--executor", "local", "--param", "nokeyvalue",
                         "--unit-cmd", FAKE_UNIT]) == 2
    assert "error: --param 'nokeyvalue': expected KEY=VALUE" in capsys.readouterr().err
