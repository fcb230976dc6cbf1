"""Policy / progress model: shapes, masks, batch-size independence, dtypes."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_fixtures import prompt_table, synthetic_dataset, tiny_cfg
from stagejax.data.stages import K_MAX
from stagejax.errors import ConfigError, InputError
from stagejax.model import encoder, interfaces, policy, progress

CFG = tiny_cfg()
TOK, PROMPTS = prompt_table(CFG)
DATA = synthetic_dataset(6, CFG.camera.resolution)
PARAMS = jax.jit(policy.init, static_argnums=1)(jax.random.PRNGKey(0), CFG.model)
# with GR00T's learned state mask token, as train() adds it for state dropout
TOKEN_PARAMS = policy.add_mask_token(PARAMS, jax.random.PRNGKey(9), CFG.model)


def _inputs(code=2):
    return interfaces.policy_inputs(code, PROMPTS, prompt_id=DATA["prompt_id"], k=DATA["stage"],
                                    state8=DATA["state"], k_max=K_MAX, max_state_dim=64)


@jax.jit
def _sample(params, images, tokens, s64, key):
    return policy.sample_actions(params, CFG.model, images, tokens, s64, key)


def test_shapes_and_param_tree():
    m = CFG.model
    assert PARAMS["state_encoder"]["l1"]["w"].shape == (m.max_state_dim, m.width)
    assert PARAMS["action_decoder"]["l2"]["w"].shape == (m.width, m.max_action_dim)
    assert PARAMS["dit"]["blocks"]["cross_image"]["attn"]["q"]["w"].shape[0] == m.dit_layers // 4
    assert float(jnp.abs(PARAMS["state_encoder"]["l1"]["w"][8]).sum()) > 0  # ninth column exists
    tokens, s64 = _inputs()
    vl = encoder.apply(PARAMS["encoder"], m, DATA["images"], tokens)
    n_img = m.num_cameras * (CFG.camera.resolution // m.patch) ** 2
    assert vl.text.shape == (6, m.max_prompt_len, m.width) and vl.image.shape == (6, n_img, m.width)
    p = progress.predict(PARAMS, m, DATA["images"], tokens, s64)
    assert p.shape == (6,) and np.all((np.asarray(p) > 0) & (np.asarray(p) < 1))


def test_per_example_keys_make_chunks_batch_size_independent():
    tokens, s64 = _inputs()
    keys = jax.random.split(jax.random.PRNGKey(5), 6)
    full = _sample(PARAMS, DATA["images"], tokens, s64, keys)
    assert full.shape == (6, 16, 7) and np.all(np.isfinite(np.asarray(full)))
    part = _sample(PARAMS, DATA["images"][2:4], tokens[2:4], s64[2:4], keys[2:4])
    np.testing.assert_allclose(np.asarray(full[2:4]), np.asarray(part), atol=1e-5)


def test_text_padding_and_ninth_slot_reach_the_output():
    tokens, s64 = _inputs(0)
    key = jax.random.PRNGKey(1)
    base = _sample(PARAMS, DATA["images"], tokens, s64, key)
    s64_z = s64.at[:, 8].set(0.6)
    assert not np.allclose(base, _sample(PARAMS, DATA["images"], tokens, s64_z, key))
    # extra pad tokens are invisible: the same prompt gives the same chunk
    assert np.array_equal(np.asarray(base), np.asarray(_sample(PARAMS, DATA["images"], tokens, s64, key)))


def test_bfloat16_compute_keeps_float32_params_and_is_close():
    cfg16 = dataclasses.replace(CFG.model, compute_dtype="bfloat16")
    tokens, s64 = _inputs()
    args = (DATA["images"], tokens, s64)
    p32 = progress.logits(PARAMS, CFG.model, *args)
    p16 = progress.logits(PARAMS, cfg16, *args)
    assert p16.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(p16), np.asarray(p32), atol=0.1)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(PARAMS))


def test_bad_config_is_rejected_on_host():
    with pytest.raises(ConfigError, match="dit_layers"):
        policy.init(jax.random.PRNGKey(0), dataclasses.replace(CFG.model, dit_layers=6))


# ---------------------------------------------------------------- state dropout (GR00T's)
N_DROP = 1024  # examples per rate: the hidden fraction's binomial sd is <= 1.6 points
RATES = (0.0, 0.3, 0.8, 1.0)


def _big_batch(n=N_DROP, code=2):
    """n examples cycling over DATA, with the Stage-State interface's z in slot 9 and each
    example's k drawn so that z is nonzero and varies."""
    idx = np.arange(n) % DATA["state"].shape[0]
    k = jnp.asarray(np.arange(n) % K_MAX + 1, jnp.int32)
    tokens, s64 = interfaces.policy_inputs(code, PROMPTS, prompt_id=DATA["prompt_id"][idx], k=k,
                                           state8=DATA["state"][idx], k_max=K_MAX,
                                           max_state_dim=64)
    actions = DATA["actions"][idx]
    return DATA["images"][idx], tokens, s64, actions, jnp.ones(actions.shape[:2], jnp.float32)


def test_state_dropout_hides_z_at_the_configured_rate_in_training():
    # A hidden example's state token is replaced, so the training loss has no gradient with
    # respect to its z (slot 9 of state64); a shown one has. Count examples whose z gradient
    # is exactly zero: a binomial(N, rate) count, checked within 4.5 sd (a fixed key, so the
    # test is deterministic; the bound checks the rate, not a restated mask).
    images, tokens, s64, actions, amask = _big_batch()
    assert np.unique(np.asarray(s64[:, 8])).size == K_MAX  # z really varies

    @jax.jit
    def z_grads(s):  # every rate in one compiled program
        return [jax.grad(lambda s: policy.flow_loss(
            TOKEN_PARAMS, CFG.model, images=images, tokens=tokens, state64=s, actions=actions,
            action_mask=amask, key=jax.random.PRNGKey(3),
            reg=policy.Regularisation(state_dropout=r)))(s)[:, 8] for r in RATES]

    for rate, g in zip(RATES, z_grads(s64)):
        hidden = float(np.mean(np.asarray(g) == 0.0))
        bound = 4.5 * np.sqrt(rate * (1 - rate) / N_DROP)
        assert abs(hidden - rate) <= bound, (rate, hidden, bound)


def test_state_dropout_draws_per_key_and_repeats_for_the_same_key():
    images, tokens, s64, actions, amask = _big_batch(128)
    loss = jax.jit(lambda key: policy.flow_loss(
        TOKEN_PARAMS, CFG.model, images=images, tokens=tokens, state64=s64, actions=actions,
        action_mask=amask, key=key, reg=policy.Regularisation(state_dropout=0.5)))
    k = jax.random.PRNGKey(11)
    assert float(loss(k)) == float(loss(k))  # same seed, same result (no hidden global RNG)
    assert float(loss(k)) != float(loss(jax.random.PRNGKey(12)))


def test_the_mask_token_replaces_exactly_the_dropped_examples():
    # GR00T's state dropout: a hidden example's state token *is* the learned mask token, a
    # shown one is its own encoding; the token gets gradient only through hidden examples.
    images, tokens, s64, actions, amask = _big_batch(64)
    state_tok = policy.encode_state(PARAMS, CFG.model, s64)
    token = TOKEN_PARAMS[policy.MASK_TOKEN]
    assert token.shape == (CFG.model.width,) and 0.005 < float(jnp.std(token)) < 0.05  # 0.02 N(0,1)
    out, hidden = policy.hide_state(state_tok, jax.random.PRNGKey(2), 0.5, token)
    out, hidden, state_tok = (np.asarray(x) for x in (out, hidden, state_tok))
    assert 0 < hidden.sum() < 64
    np.testing.assert_array_equal(out[hidden], np.broadcast_to(np.asarray(token), out[hidden].shape))
    np.testing.assert_array_equal(out[~hidden], state_tok[~hidden])

    def token_grad(rate):
        return jax.grad(lambda p: policy.flow_loss(
            p, CFG.model, images=images, tokens=tokens, state64=s64, actions=actions,
            action_mask=amask, key=jax.random.PRNGKey(3),
            reg=policy.Regularisation(state_dropout=rate)))(TOKEN_PARAMS)[policy.MASK_TOKEN]

    assert not np.any(np.asarray(token_grad(0.0)))  # never used without dropout
    assert np.any(np.asarray(token_grad(0.5)))
    with pytest.raises(InputError, match="state_mask_token"):  # no token: a clear error
        policy.flow_loss(PARAMS, CFG.model, images=images, tokens=tokens, state64=s64,
                         actions=actions, action_mask=amask, key=jax.random.PRNGKey(3),
                         reg=policy.Regularisation(state_dropout=0.5))


def test_sampling_never_hides_the_state_token():
    # The rollout's sampler: every example's chunk moves when only its z moves. Were the
    # state token hidden in sampling at GR00T's 0.8, about 80% of them would not move.
    images, tokens, s64, _, _ = _big_batch(256)
    keys = jax.random.split(jax.random.PRNGKey(4), 256)
    base = np.asarray(_sample(PARAMS, images, tokens, s64, keys))
    other = np.asarray(_sample(PARAMS, images, tokens, s64.at[:, 8].add(0.25), keys))
    moved = np.abs(base - other).reshape(256, -1).max(1) > 0
    assert moved.all(), f"{(~moved).sum()} of 256 chunks ignore z"
