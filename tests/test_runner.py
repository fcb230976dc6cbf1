"""Contract: experiment.runner — the study's arrangements over cached steps.

Fast tests pin the assembly of OUT/<arrangement>/episodes.csv (fixed order, run numbering,
only complete cells), piece selection and progress lines. The slow tests run the `smoke`
preset end to end through the CLI and kill a run midway."""

import csv
import dataclasses
import io
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import groups, jobs
from stagejax.experiment.progress import Progress
from step_fakes import skip_steps
from stagejax.experiment.runner import RunOptions, Runner
from stagejax.rollout.csv import COLUMNS

ROOT = Path(__file__).resolve().parents[1]


def _quiet(cfg, out, **kw):
    return Runner(cfg, RunOptions(out=out, **kw), stream=open(os.devnull, "w"))


def _write_cell(r, arrangement, seed, interface, successes):
    """A complete evaluation folder of one cell, as the evaluation step publishes it (no goal
    terms recorded, the learned pointer)."""
    folder = r.folder("eval", At(arrangement, seed, interface))
    folder.mkdir(parents=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for e, s in enumerate(successes):
        w.writerow({"arrangement": arrangement, "interface": interface, "run": 0,
                    "train_seed": seed, "task_id": 0, "task": "t", "episode": e,
                    "init_state": e, "success": s, "steps": 10, "final_stage": 1, "K": 5,
                    "advance_steps": "", "rollout_seed": 7001, "goal_terms": "",
                    "failed_terms": "", "pointer": "learned"})
    (folder / "episodes.csv").write_text(buf.getvalue())
    art.mark_done(folder, r.key("eval", At(arrangement, seed, interface)), step="eval")


def _assemble(r, arrangement):
    """The arrangement's assembled CSV (the step `assemble`: its report too)."""
    return r.make("assemble", (arrangement,))[0] / "episodes.csv"


def test_assembled_csv_has_a_fixed_order_and_run_numbers(tmp_path):
    cfg = C.get_preset("smoke")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seeds=(303, 101)))
    r = _quiet(cfg, tmp_path)
    cells = [(s, i) for s in (303, 101) for i in C.INTERFACES]
    random.Random(0).shuffle(cells)  # finishing order must not matter
    for n, (seed, interface) in enumerate(cells):
        _write_cell(r, "direct", seed, interface, [n % 2, 1])
    path = _assemble(r, "direct")
    rows = list(csv.DictReader(open(path)))
    assert len(rows) == 6 * 2
    order = [(row["train_seed"], row["interface"]) for row in rows[::2]]
    assert order == [(str(s), i) for s in (303, 101) for i in C.INTERFACES]
    # run = the seed's position in the config's seed list, whatever the cell CSV said
    assert {(row["train_seed"], row["run"]) for row in rows} == {("303", "1"), ("101", "2")}
    first = path.read_bytes()
    assert _assemble(r, "direct").read_bytes() == first  # deterministic


def test_assembly_refuses_incomplete_cells(tmp_path):
    r = _quiet(C.get_preset("smoke"), tmp_path)
    _write_cell(r, "continuation", 101, "original", [1])
    with pytest.raises(ConfigError, match="incomplete"):
        _assemble(r, "continuation")


def test_only_eval_needs_existing_checkpoints(tmp_path):
    r = _quiet(C.get_preset("smoke"), tmp_path, only="eval")
    with pytest.raises(ConfigError, match="--only train"):
        r.make("finetune", At("direct", 101, "taskctx"))


def test_cache_keys_ignore_what_cannot_change_results():
    cfg = C.get_preset("smoke")
    r = Runner(cfg, RunOptions(out=Path("x")))
    more_envs = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, n_envs=7),
                                    train=dataclasses.replace(cfg.train, seeds=(5,)))
    r2 = Runner(more_envs, RunOptions(out=Path("x")))
    cell = At("direct", 101, "taskctx")
    assert r.key("eval", cell) == r2.key("eval", cell)
    assert r.key("pretrain") == r2.key("pretrain")
    longer = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, direct_steps=9))
    r3 = Runner(longer, RunOptions(out=Path("x")))
    assert r3.key("pretrain") == r.key("pretrain")  # pretraining does not see direct_steps
    assert r3.key("finetune", At("direct", 101, "taskctx")) != r.key("finetune", At("direct", 101, "taskctx"))
    assert r3.key("eval", cell) != r.key("eval", cell)  # through the checkpoint's hash
    # the continuation starts from the Original direct checkpoint, so it sees direct_steps
    assert r3.key("finetune", At("continuation", 101, "taskctx")) != r.key(
        "finetune", At("continuation", 101, "taskctx"))


def _grouped(cfg, group):
    return C.override(cfg, [f"train.group={group}"])


def test_train_group_is_part_of_the_checkpoint_key():
    cfg = C.get_preset("smoke")
    cell = Runner(cfg, RunOptions(out=Path("x")))
    seed = Runner(_grouped(cfg, "seed"), RunOptions(out=Path("x")))
    assert groups.train_group(seed.cfg, "direct", 202, "taskctx") == [(202, i) for i in C.INTERFACES]
    assert groups.train_group(_grouped(cfg, "all"), "direct", 202, "taskctx") == [
        (s, i) for s in cfg.train.seeds for i in C.INTERFACES]
    k_cell = cell.key("finetune", At("direct", 202, "taskctx"))
    k_seed = seed.key("finetune", At("direct", 202, "taskctx"))
    assert k_cell != k_seed and "group" in k_seed["extra"] and "group" not in k_cell["extra"]
    # a narrower --interfaces selection is a different program, hence a different key
    narrow = dataclasses.replace(_grouped(cfg, "seed"), interfaces=("original", "taskctx"))
    assert Runner(narrow, RunOptions(out=Path("x"))).key(
        "finetune", At("direct", 202, "taskctx")) != k_seed
    bad = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, group="pairs"))
    with pytest.raises(ConfigError, match="train group"):
        groups.train_group(bad, "direct", 1, "x")


def test_grouped_finetune_returns_the_asked_cells_checkpoint(tmp_path, monkeypatch):
    """A group trained on behalf of (101, taskctx), with (101, original) already complete,
    must hand back taskctx's checkpoint, not the group's first member's."""
    cfg = _grouped(C.get_preset("smoke"), "seed")
    r = _quiet(cfg, tmp_path)
    done = r.folder("finetune", At("direct", 101, "original"))
    done.mkdir(parents=True)
    art.mark_done(done, r.key("finetune", At("direct", 101, "original")), step="direct")
    skip_steps(monkeypatch, "demos", "pretrain")
    monkeypatch.setattr(jobs, "finetune",
                        lambda src, inits, recipe, members, **kw: ([None] * len(members), None))
    saved = []
    monkeypatch.setattr(jobs, "save_cell",
                        lambda src, tmp, res, tok, *, cell, **kw: saved.append(cell[1]))
    folder, sec = r.make("finetune", At("direct", 101, "taskctx"))
    assert folder == r.folder("finetune", At("direct", 101, "taskctx")) and sec is not None
    assert saved == [i for i in C.INTERFACES if i != "original"]  # the complete one is kept
    assert art.check_complete(folder, r.key("finetune", At("direct", 101, "taskctx")), force=False)


def test_progress_line_counts_and_eta():
    buf = io.StringIO()
    p = Progress("direct", total=4, stream=buf)
    p.finish_unit(None)  # reused: costs nothing, does not set the rate
    assert p.eta() is None
    p.finish_unit(10.0)
    assert p.eta() == pytest.approx(20.0)  # 2 units left at 10 s each
    p.add_success("Original", 3, 4)
    p.add_success("Original", 1, 4)
    line = p.line("seed 101")
    assert "[direct 2/4" in line and "ETA 20s" in line and "Original 4/8" in line


# ----------------------------------------------------------------------------- end to end

SMOKE = C.get_preset("smoke")


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax-cache")


def _env(cache, **extra):
    return {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": str(cache),
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
            **extra}


def _cli(args, cache, timeout=2400, **extra):
    proc = subprocess.run([sys.executable, "-m", "stagejax.run", *args], env=_env(cache, **extra),
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, jax_cache):
    """`direct` then `continuation` of the smoke preset, uninterrupted, with wall times."""
    out = tmp_path_factory.mktemp("smoke") / "out"
    walls = {}
    for command in ("direct", "continuation"):
        t0 = time.perf_counter()
        _cli([command, "--preset", "smoke", "--out", str(out)], jax_cache)
        walls[command] = time.perf_counter() - t0
    return out, walls


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_smoke_protocol_end_to_end(smoke_run):
    out, _ = smoke_run
    cfg = SMOKE
    expected = (len(cfg.rollout.tasks) * cfg.rollout.episodes_per_task * len(cfg.interfaces)
                * len(cfg.train.seeds))
    for arrangement in ("direct", "continuation"):
        rows = _rows(out / arrangement / "episodes.csv")
        assert len(rows) == expected
        assert {r["arrangement"] for r in rows} == {arrangement}
        assert {int(r["task_id"]) for r in rows} == set(cfg.rollout.tasks)
        assert {(r["run"], r["train_seed"]) for r in rows} == {
            (str(i + 1), str(s)) for i, s in enumerate(cfg.train.seeds)}
        assert (out / arrangement / "table.md").is_file()
        for seed in cfg.train.seeds:
            for interface in cfg.interfaces:
                cell = out / arrangement / str(seed) / interface
                assert art.read_marker(cell / "ckpt") and art.read_marker(cell / "eval")
                assert (cell / "eval" / "provenance.json").is_file()
    timings = (out / "timings.json").read_text()
    assert "pretrain" in timings and "progress" in timings
    # The 10-minute budget for smoke is a speed target: benchmarks/protocol.py measures it.


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_csv(smoke_run, tmp_path, jax_cache):
    reference = (smoke_run[0] / "direct" / "episodes.csv").read_bytes()
    out = tmp_path / "out"
    args = [sys.executable, "-m", "stagejax.run", "direct", "--preset", "smoke", "--out", str(out)]
    proc = subprocess.Popen(args, env=_env(jax_cache), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 600
        while time.time() < deadline and proc.poll() is None:
            if list((out / "direct").glob("*/*/eval/DONE.json")):
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # the process group this test started
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    assert not (out / "direct" / "episodes.csv").exists()
    _cli(["direct", "--preset", "smoke", "--out", str(out)], jax_cache)
    assert (out / "direct" / "episodes.csv").read_bytes() == reference


def _strip(rows):
    drop = ("arrangement", "run", "train_seed")
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


@pytest.mark.slow
def test_eval_is_independent_of_n_envs_and_devices(smoke_run, tmp_path, jax_cache):
    """issue 6: n_envs 2 and 5 give the same CSV; issue 8: 8 (virtual) devices the same."""
    out = smoke_run[0]
    cell = out / "direct" / str(SMOKE.train.seeds[0]) / "taskctx"
    reference = _strip(_rows(cell / "eval" / "episodes.csv"))
    base = ["eval", "--preset", "smoke", "--out", str(out), "--ckpt", str(cell / "ckpt"),
            "--interface", "taskctx"]
    for n in (2, 5):
        _cli(base + ["--n-envs", str(n), "--dest", str(tmp_path / f"n{n}")], jax_cache)
        assert _strip(_rows(tmp_path / f"n{n}" / "episodes.csv")) == reference
    _cli(base + ["--devices", "8", "--dest", str(tmp_path / "d8")], jax_cache,
         XLA_FLAGS="--xla_force_host_platform_device_count=8")
    assert _strip(_rows(tmp_path / "d8" / "episodes.csv")) == reference
