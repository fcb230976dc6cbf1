"""Behaviour cloning works through the real rollout path (the train/eval mismatch check).

A policy trained on one task's scripted demos and rolled out with `rollout.evaluation` from
the very init states those demos started from must mostly succeed. Any mismatch between
training and rollout (image orientation, state or action normalisation, chunk alignment,
gripper binarisation, the action path) drives this to about 0 (an untrained policy: 0/10),
so the threshold, 70%, is far from both. Settings: `benchmarks/overfit.py`'s probe with 10
demos, 3,000 steps and one rollout per state. Measured: 1,771 s wall (16 min CPU time) on the
shared 2-core CPU at load average 4-8; on an idle one about half that.
"""

import pytest
from bench_loader import load_benchmark


@pytest.mark.slow
def test_policy_clones_its_demos_from_their_own_init_states():
    probe = load_benchmark("overfit")
    res = probe.run_probe(task=5, demos=10, steps=3000, batch=32, lr=3e-4, dit_layers=4,
                          width=64, resolution=32, evals=("train",), train_rollouts=1,
                          lanes=10, log=lambda *_: None)
    train = res["eval"]["train"]
    assert train["episodes"] == 10
    rate = train["successes"] / train["episodes"]
    assert rate >= 0.7, (f"{train['successes']}/10 rollouts from the demos' own init states "
                         f"succeeded (open loop: {res['open_loop']})")
    # The executed actions track the demos far better than the mean action does.
    assert res["open_loop"]["ratio"] < 0.5, res["open_loop"]
