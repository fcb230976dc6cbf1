"""Contract: benchmarks/learning_curve.py checks its evaluation steps before any work.

Checkpoints are kept between compiled training chunks (`train.log_every` steps), so a step that
is not on a chunk boundary would never be saved; the script must refuse it up front, naming the
recipe, instead of failing at evaluation after the demos and the source checkpoint are built."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import learning_curve as lc  # noqa: E402

from stagejax import config as C  # noqa: E402

SMOKE = C.get_preset("smoke")  # log_every 2, direct_steps 4


def test_points_on_chunk_boundaries_are_planned():
    name, assigns, cfg, points = lc.plan_recipe(SMOKE, "a", ["train.lr=3e-4"], [2, 4, 8])
    assert (name, assigns, points) == ("a", ["train.lr=3e-4"], [2, 4])  # 8 > direct_steps
    assert cfg.train.finetune.lr == cfg.train.progress.lr == 3e-4
    # a recipe's own at= replaces --at; the budget's end is allowed even off a boundary
    _, assigns, cfg, points = lc.plan_recipe(
        SMOKE, "b", ["train.direct_steps=7", "at=4/7"], [2])
    assert assigns == ["train.direct_steps=7"] and points == [4, 7]


@pytest.mark.parametrize("assigns", [["train.direct_steps=6", "at=3/6"],
                                     ["train.direct_steps=6", "at=8"]])
def test_points_off_the_chunks_are_refused_up_front(assigns):
    with pytest.raises(SystemExit, match=r"--recipe b: evaluation steps \[(3|8)\]"):
        lc.plan_recipe(SMOKE, "b", assigns, [2])


def test_step_zero_is_the_source_and_negative_steps_are_refused():
    # step 0 is the fine-tune's start: the source checkpoint's weights, nothing trained
    assert lc.plan_recipe(SMOKE, "a", [], [0, 4])[3] == [0, 4]
    with pytest.raises(SystemExit, match=r"evaluation steps \[-2\]"):
        lc.plan_recipe(SMOKE, "b", ["at=-2/4"], [2])


def test_the_curve_is_the_fine_tune_job_with_an_on_chunk_hook(tmp_path, monkeypatch):
    """The benchmark trains through `jobs.finetune` (seed 101, Original, the recipe's direct
    steps) and saves the `--at` points from its `on_chunk` hook, step 0 from the source's
    weights; the other chunks' states are not saved. (The training and the evaluation are
    stand-ins here: they are the jobs' own, tested with the runner.)"""
    import numpy as np

    from stagejax.experiment import jobs
    from stagejax.experiment.runner import Runner
    from stagejax.model import train

    from step_fakes import skip_steps

    skip_steps(monkeypatch, "demos", "corpus", "pretrain")
    monkeypatch.setattr(jobs, "load_tokenizer", lambda folder: "tok")
    monkeypatch.setattr(jobs, "load_params", lambda src, ckpt: "source weights")
    saved, trained = {}, []

    def save_weights(src, folder, params, step, tok, extra):
        saved[step] = (params, extra["recipe"], extra["seed"])
        (Path(folder) / "weights").write_text(str(params))

    def finetune(src, inits, recipe, cells, *, name, snapshot, on_chunk):
        steps = recipe.steps
        ((seed, interface),), (init_ckpt,) = cells, inits
        trained.append((interface, steps, seed, Path(init_ckpt).name))
        for done in range(2, steps + 1, 2):  # smoke: log_every 2; the state has a member axis
            on_chunk(done, train.TrainState(np.array([f"weights at {done}"]), None, None))
        log = {"steps_per_s": 1.0, "compile_s": {}, "loss": [0.5], "resumed_at_step": 0}
        return [train.TrainResult("final", None, steps, log)], "tok"

    def run_eval(src, inputs, interfaces, *, label, log, devices):
        one = type("R", (), {"success": np.array([1, 0]), "task_id": np.array([2, 2])})
        return [one] * len(interfaces), 0.0

    monkeypatch.setattr(jobs, "save_weights", save_weights)
    monkeypatch.setattr(jobs, "finetune", finetune)
    monkeypatch.setattr(jobs, "run_eval", run_eval)
    monkeypatch.setattr(jobs, "cell_inputs", lambda src, ckpts, progress: None)
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    out = tmp_path / "lc"
    assert lc.main(["--preset", "smoke", "--out", str(out), "--recipe", "a:", "--at", "0,2",
                    "--no-source-check", "--json", str(tmp_path / "lc.json")]) == 0
    assert trained == [("original", SMOKE.train.direct_steps, lc.SEED, "ckpt")]
    assert saved == {0: ("source weights", "a", lc.SEED), 2: ("weights at 2", "a", lc.SEED)}
    assert all((out / "curves" / "a" / f"step{s}" / "DONE.json").is_file() for s in (0, 2))
    assert json.loads((tmp_path / "lc.json").read_text())["recipes"]["a"]["success"] == {
        "0": 0.5, "2": 0.5}


def test_a_named_recipe_is_applied_before_its_assignments():
    """`--recipe libero10` is NVIDIA's LIBERO-10 recipe (its finetune_libero_10.sh: batch 640,
    lr 1e-4, state dropout 0.8; its evaluation's 720 steps, ../shared/reference/gr00t-recipes.md),
    as `run --recipe libero10` gives it; a name outside the registry keeps the preset's recipe."""
    _, _, cfg, _ = lc.plan_recipe(SMOKE, "libero10", [], [4])
    ft = cfg.train.finetune
    assert (ft.batch_size, ft.lr, ft.state_dropout, cfg.rollout.max_steps) == (640, 1e-4, 0.8, 720)
    _, _, cfg, _ = lc.plan_recipe(SMOKE, "libero10", ["train.batch_size=8"], [4])
    assert cfg.train.finetune.batch_size == 8 and cfg.train.finetune.state_dropout == 0.8
    _, _, cfg, _ = lc.plan_recipe(SMOKE, "today", [], [4])
    assert cfg == SMOKE
