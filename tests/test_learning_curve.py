"""Contract: benchmarks/learning_curve.py checks its evaluation steps before any work.

Checkpoints are kept between compiled training chunks (`train.log_every` steps), so a step that
is not on a chunk boundary would never be saved; the script must refuse it up front, naming the
recipe, instead of failing at evaluation after the demos and the source checkpoint are built."""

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
    assert cfg.train.lr == 3e-4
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
