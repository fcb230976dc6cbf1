"""Checkpoints: exact round trip, atomic overwrite, incompatible-config errors."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_fixtures import tiny_cfg
from stagejax.errors import CheckpointError
from stagejax.model import checkpoint, policy, train

CFG = tiny_cfg()


def _state():
    params = jax.jit(policy.init, static_argnums=1)(jax.random.PRNGKey(3), CFG.model)
    # a "trained" ninth state column, as the pretrained source checkpoint carries
    params["state_encoder"]["l1"]["w"] = params["state_encoder"]["l1"]["w"].at[8].set(0.123)
    mask = policy.trainable_mask(params, "finetune")
    tx, _ = train.make_optimizer(CFG.train.recipe("finetune", steps=10), mask)
    opt = tx.init(params)
    # make the moments non-trivial
    grads = jax.tree_util.tree_map(lambda p: jnp.full_like(p, 0.01), params)
    _, opt = jax.jit(tx.update)(grads, opt, params)
    return params, opt, tx


def _equal_trees(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(la, lb):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_round_trip_is_exact(tmp_path):
    params, opt, tx = _state()
    extra = {"norm_stats": {"state_min": [0.0] * 8}}
    checkpoint.save(tmp_path / "ck", params, opt, 42, CFG, extra, key=jax.random.PRNGKey(7))
    ck = checkpoint.load(tmp_path / "ck", CFG, opt_template=tx.init(params))
    _equal_trees(params, ck.params)
    _equal_trees(opt, ck.opt_state)
    assert ck.step == 42 and ck.meta["extra"] == extra
    assert ck.meta["key"] == np.asarray(jax.random.PRNGKey(7)).tolist()
    assert ck.meta["versions"]["jax"] == jax.__version__ and "mujoco" in ck.meta["versions"]
    assert float(ck.params["state_encoder"]["l1"]["w"][8, 0]) == np.float32(0.123)
    # safetensors keys are the flattened param paths
    from safetensors.numpy import load_file
    keys = load_file(str(tmp_path / "ck" / "model.safetensors")).keys()
    assert "dit/blocks/cross_text/attn/q/w" in keys and "state_encoder/l1/w" in keys


def test_overwrite_is_atomic_and_leaves_no_temp(tmp_path):
    params, opt, _ = _state()
    checkpoint.save(tmp_path / "ck", params, None, 1, CFG)
    params2 = jax.tree_util.tree_map(lambda x: x + 1.0, params)
    checkpoint.save(tmp_path / "ck", params2, None, 2, CFG)
    ck = checkpoint.load(tmp_path / "ck", CFG)
    assert ck.step == 2 and ck.opt_state is None
    _equal_trees(params2, ck.params)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


def test_incompatible_config_names_file_and_fields(tmp_path):
    params, opt, _ = _state()
    checkpoint.save(tmp_path / "ck", params, opt, 5, CFG)
    other = dataclasses.replace(CFG, model=dataclasses.replace(CFG.model, width=64, dit_layers=8))
    with pytest.raises(CheckpointError) as e:
        checkpoint.load(tmp_path / "ck", other)
    msg = str(e.value)
    assert "config.json" in msg and "model.width" in msg and "model.dit_layers" in msg
    # compute dtype does not change the parameter tree: loading across it is fine
    bf16 = dataclasses.replace(CFG, model=dataclasses.replace(CFG.model, compute_dtype="bfloat16"))
    assert checkpoint.load(tmp_path / "ck", bf16).step == 5


def test_missing_or_corrupt_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="config.json"):
        checkpoint.load(tmp_path / "nothing", CFG)
    params, _, _ = _state()
    checkpoint.save(tmp_path / "ck", params, None, 1, CFG)
    (tmp_path / "ck" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="model.safetensors"):
        checkpoint.load(tmp_path / "ck", CFG)
    meta = json.loads((tmp_path / "ck" / "config.json").read_text())["checkpoint"]
    assert meta["model_hash"] and meta["config_hash"]
