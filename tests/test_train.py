"""Training: learning ability (overfit a fixed batch), freezing by optimizer mask, logs."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_fixtures import prompt_table, sample_all, sample_uniform, synthetic_dataset, tiny_cfg
from stagejax.data.stages import K_MAX
from stagejax.errors import ConfigError, InputError
from stagejax.model import interfaces, policy, train

CFG = tiny_cfg()
TOK, PROMPTS = prompt_table(CFG)
DATA = synthetic_dataset(8, CFG.camera.resolution)


def fit(params, *, steps, cfg=CFG, phase="finetune", interface=2, seed=101, data=DATA,
        recipe=None, **options):
    """`train.train` of `phase`'s recipe of `cfg` for `steps` steps on the synthetic data."""
    recipe = recipe or cfg.train.recipe(phase, steps=steps)
    res = train.train(params, recipe, cfg, train.TrainData(data, PROMPTS, sample_uniform),
                      [seed], [interface], train.TrainOptions(**options))
    # one run is the group of one: its member, without the member axis
    return res._replace(params=train.member(res.params, 0),
                        opt_state=train.member(res.opt_state, 0))


def test_tiny_model_overfits_eight_examples():
    # A fixed batch (frames, noise and flow times all fixed): the loss must fall by 100x.
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    mask = policy.trainable_mask(params, "pretrain")
    steps = 300  # 150 sufficed for one random init; the vocabulary (init) changed with the annotation sets
    recipe = dataclasses.replace(CFG.train.pretrain, lr=3e-3, warmup_ratio=0.02, steps=steps)
    cfg = CFG
    tx, _ = train.make_optimizer(recipe, mask)
    batch = sample_all(DATA, None, 8)
    tokens, s64 = interfaces.policy_inputs(2, PROMPTS, prompt_id=batch.prompt_id, k=batch.stage,
                                           state8=batch.state, k_max=K_MAX, max_state_dim=64)
    key = jax.random.PRNGKey(1)

    def loss_fn(p):
        return policy.flow_loss(p, cfg.model, images=batch.images, tokens=tokens, state64=s64,
                                actions=batch.actions, action_mask=batch.action_mask, key=key)

    @jax.jit
    def run(p, s):
        def body(c, _):
            p, s = c
            loss, g = jax.value_and_grad(loss_fn)(p)
            u, s = tx.update(g, s, p)
            return (jax.tree_util.tree_map(jnp.add, p, u), s), loss
        return jax.lax.scan(body, (p, s), None, length=steps)

    (_, _), losses = run(params, tx.init(params))
    losses = np.asarray(losses)
    assert np.all(np.isfinite(losses))
    assert losses[-10:].mean() < losses[0] / 100, (losses[0], losses[-10:].mean())


def _moved(a, b):
    return jax.tree_util.tree_map(lambda x, y: bool(np.any(np.asarray(x) != np.asarray(y))), a, b)


@pytest.mark.parametrize("phase,loss", [("finetune", "flow"), ("progress", "progress")])
def test_frozen_params_bit_identical_trainable_moved(phase, loss, tmp_path):
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    mask = policy.trainable_mask(params, phase)
    res = fit(params, phase=phase, interface=[0, 1, 2], steps=3, log_path=tmp_path / "log.json")
    assert res.log["loss_name"] == loss
    moved = _moved(params, res.params)
    flat_m = jax.tree_util.tree_leaves_with_path(mask)
    flat_moved = jax.tree_util.tree_leaves(moved)
    for (path, m), mv in zip(flat_m, flat_moved):
        name = jax.tree_util.keystr(path)
        if not m:
            assert not mv, f"frozen {name} changed"
        elif loss == "flow" or "action" not in name:
            # (the progress loss never reads the action encoder/decoder: no gradient there)
            assert mv, f"trainable {name} did not move"
    assert not any(jax.tree_util.tree_leaves(_moved(params["encoder"]["stub"],
                                                    res.params["encoder"]["stub"])))
    log = json.loads((tmp_path / "log.json").read_text())
    assert log["step"] == [1, 2, 3] and len(log["loss"]) == 3 and log["lr"][0] == 0.0 < log["lr"][1]
    assert (tmp_path / "log.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pretrain_mask_trains_the_encoder_stub():
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    mask = policy.trainable_mask(params, "pretrain")
    assert all(jax.tree_util.tree_leaves(mask))
    ft = policy.trainable_mask(params, "finetune")
    assert not any(jax.tree_util.tree_leaves(ft["encoder"]["stub"]))
    assert all(jax.tree_util.tree_leaves(ft["encoder"]["top"])) and all(
        jax.tree_util.tree_leaves(ft["dit"]))
    pr = policy.trainable_mask(params, "progress")
    assert all(jax.tree_util.tree_leaves(pr["progress_head"]))
    assert not any(jax.tree_util.tree_leaves(ft["progress_head"]))


def test_lr_schedule_warmup_then_cosine():
    s = train.lr_schedule(1e-4, 1000, 0.05)
    assert float(s(0)) == 0.0 and float(s(50)) == pytest.approx(1e-4)
    assert float(s(25)) == pytest.approx(0.5e-4)
    assert float(s(525)) == pytest.approx(0.5e-4, rel=1e-3)  # cosine half-way after warmup
    assert float(s(1000)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.slow
def test_members_match_groups_of_one():
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    many = train.train(params, CFG.train.recipe("finetune", steps=2), CFG,
                       train.TrainData(DATA, PROMPTS, sample_uniform), [101, 202], [0, 2])
    one = fit(params, steps=2, seed=202)
    np.testing.assert_allclose(np.asarray(many.log["loss"])[:, 1], one.log["loss"], rtol=2e-4)
    a = train.member(many.params, 1)["dit"]["blocks"]["self_a"]["attn"]["q"]["w"]
    np.testing.assert_allclose(a, one.params["dit"]["blocks"]["self_a"]["attn"]["q"]["w"],
                               atol=1e-5)


@pytest.mark.slow
def test_members_over_devices_match_one_device():
    """issue 8: members split over 4 (virtual CPU) devices (3 members padded to 4) give the
    one-device parameters up to float rounding (not bitwise: see train.train)."""
    import os
    from model_fixtures import run_on_cpu_devices

    code = r'''
import jax, numpy as np
from model_fixtures import prompt_table, sample_uniform, synthetic_dataset, tiny_cfg
from stagejax.model import policy, train
cfg = tiny_cfg()
_, prompts = prompt_table(cfg)
data = synthetic_dataset(8, cfg.camera.resolution)
params = policy.init(jax.random.PRNGKey(0), cfg.model)
def run(devs):
    return train.train(params, cfg.train.recipe("finetune", steps=3), cfg,
                       train.TrainData(data, prompts, sample_uniform), [101, 202, 303],
                       [0, 1, 2], train.TrainOptions(devices=devs))
def worst(a, b):
    la, lb = jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)
    assert all(x.shape == y.shape and x.shape[0] == 3 for x, y in zip(la, lb))
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(la, lb))
assert len(jax.devices()) == 4
one, four = run(jax.devices()[:1]), run(jax.devices()[:4])
assert four.log["devices"] == 4 and np.shape(four.log["loss"][-1]) == (3,)
moved = sum(int(np.any(np.asarray(x)[0] != np.asarray(p))) for x, p in
            zip(jax.tree_util.tree_leaves(one.params), jax.tree_util.tree_leaves(params)))
assert moved > 0
# 3 Adam steps of lr <= 1e-4 move a weight by at most ~3e-4: rounding is far below that
assert worst(one, four) < 3e-5, worst(one, four)
print("ok")
'''
    assert run_on_cpu_devices(code, 4, timeout=900).strip().endswith("\nok")


def test_killed_run_resumes_from_snapshot_and_matches_unbroken(tmp_path):
    """A run that saved its state at step 4 of 6 and was killed resumes there and ends with the
    unbroken run's parameters; a snapshot of another run (tag) is ignored."""
    cfg = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, log_every=2))
    params = policy.init(jax.random.PRNGKey(0), cfg.model)
    unbroken = fit(params, cfg=cfg, steps=6)
    snap = train.Snapshot(str(tmp_path / "s.snapshot"), "run-a", every_s=0.0)
    # every_s=0 saves after every chunk but the last: the file left holds step 4, as if the
    # process had been killed during the last chunk.
    fit(params, cfg=cfg, steps=6, snapshot=snap)
    resumed = fit(params, cfg=cfg, steps=6, snapshot=snap)
    assert resumed.log["resumed_at_step"] == 4
    assert resumed.log["step"] == list(range(1, 7))
    for a, b in zip(jax.tree_util.tree_leaves(unbroken.params),
                    jax.tree_util.tree_leaves(resumed.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = fit(params, cfg=cfg, steps=6, snapshot=snap._replace(tag="run-b"))
    assert other.log["resumed_at_step"] == 0


def test_state_dropout_reaches_the_fine_tune_from_the_recipe():
    # At rate 1 every state token is replaced by the mask token: no gradient reaches the
    # state encoder, whose biases (no weight decay) stay bit-identical while the rest trains
    # (at rate 0 they move: test_frozen_params_bit_identical_trainable_moved), and the mask
    # token, added by train() (0.02 x N(0, 1)), is what trains in their place. The rest of
    # NVIDIA's LIBERO-10 regularisation (dropout, crop, jitter) trains with it.
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    hide_all = dataclasses.replace(CFG.train.recipe("finetune", steps=2), state_dropout=1.0,
                                   dropout=0.2, attention_dropout=0.2, crop_scale=0.95,
                                   color_jitter=(0.3, 0.4, 0.5, 0.08))
    res = fit(params, recipe=hide_all, steps=2)
    assert np.all(np.isfinite(res.log["loss"]))
    assert res.log["state_dropout"] == 1.0 and res.log["recipe"]["crop_scale"] == 0.95
    for layer in ("l1", "l2"):
        np.testing.assert_array_equal(res.params["state_encoder"][layer]["b"],
                                      params["state_encoder"][layer]["b"])
    assert np.any(np.asarray(res.params["action_encoder"]["w1"]["b"])
                  != np.asarray(params["action_encoder"]["w1"]["b"]))
    assert policy.MASK_TOKEN not in params and res.params[policy.MASK_TOKEN].shape == (32,)
    init = 0.02 * jax.random.normal(jax.random.fold_in(jax.random.PRNGKey(101),
                                                       train.MASK_TOKEN_TAG), (32,))
    assert 0 < np.abs(np.asarray(res.params[policy.MASK_TOKEN]) - np.asarray(init)).max() < 1e-2
    assert policy.MASK_TOKEN not in fit(params, steps=2).params  # no dropout, no token
    with pytest.raises(ConfigError, match="state_dropout"):  # the progress loss has none
        dataclasses.replace(CFG.train.progress, state_dropout=0.5)
    with pytest.raises(InputError, match="steps must be >= 1"):  # a budget-less fine-tune
        fit(params, recipe=CFG.train.finetune, steps=0)


def test_a_nan_loss_stops_training_before_anything_is_saved(tmp_path):
    """A fine-tune whose loss turns NaN stops with an error naming the step; the last good
    snapshot stays as it was, and the NaN state is neither snapshotted nor returned."""
    cfg = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, log_every=2))
    params = policy.init(jax.random.PRNGKey(0), cfg.model)
    snap = train.Snapshot(str(tmp_path / "s.snapshot"), "run-a", every_s=0.0)
    kw = dict(cfg=cfg, steps=6, snapshot=snap)
    fit(params, data=DATA, **kw)  # leaves the snapshot of step 4 (see above)
    good = (tmp_path / "s.snapshot").read_bytes()
    nan_data = dict(DATA, actions=DATA["actions"] * jnp.nan)  # the data go bad after step 4
    with pytest.raises(train.TrainingDiverged,
                       match=r"not finite at step 5: .*no checkpoint .*snapshot .* is kept"):
        fit(params, data=nan_data, **kw)  # resumes at 4, fails in 5-6
    assert (tmp_path / "s.snapshot").read_bytes() == good
    with pytest.raises(train.TrainingDiverged, match=r"at step 1: .*no snapshot had been"):
        fit(params, data=nan_data, **dict(kw, snapshot=snap._replace(path=str(tmp_path / "other"))))


def test_a_snapshot_altered_on_disk_is_ignored(tmp_path, capsys):
    """The snapshot carries a sha256 of its tensors: one flipped byte makes the run start over
    (and say so) rather than train on from a broken state."""
    cfg = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, log_every=2))
    params = policy.init(jax.random.PRNGKey(0), cfg.model)
    snap = train.Snapshot(str(tmp_path / "s.snapshot"), "run-a", every_s=0.0)
    kw = dict(cfg=cfg, steps=6, snapshot=snap)
    fit(params, **kw)  # leaves the snapshot of step 4
    data = bytearray((tmp_path / "s.snapshot").read_bytes())
    data[-10] ^= 0x40  # inside the last tensor
    (tmp_path / "s.snapshot").write_bytes(bytes(data))
    res = fit(params, **kw)
    assert res.log["resumed_at_step"] == 0
    assert "changed since it was written" in capsys.readouterr().out
