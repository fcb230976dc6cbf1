"""The GR00T-style action policy: VL encoder -> action head (state/action encoders, DiT,
decoder). The progress model (`model.progress`) shares this exact param tree.

Param tree (nested dicts):
  encoder        {stub (frozen in fine-tuning), top (4 trainable layers), vlln}
  state_encoder  MLP max_state_dim -> D -> D (ReLU); state is zero-padded to max_state_dim
  action_encoder W1 (max_action_dim -> D), sinusoid(t bucket), W3(swish(W2(concat)))
  action_pos     learned (H, D) position embedding on the action tokens
  dit            32-layer DiT (model.dit)
  action_decoder MLP D -> D -> max_action_dim, masked to the `action_dim` real dims
  progress_head  linear D -> 1 (used only by the progress model)
  state_mask_token  learned (D,) token, only in models trained with state dropout

Training regularisation (`Regularisation`, from the phase's `recipes.Recipe`; never at
sampling): the DiT's dropout and attention dropout (`model.dit.Dropout`), and GR00T N1.6's
state dropout, which replaces the whole state token of an example (z, slot 9 of state64,
included) with probability p by a learned mask token, as GR00T does (its `mask_token`, a
parameter of 0.02 x standard normal made only when p > 0). Here too the token exists only
in a model trained with p > 0 (`add_mask_token`, called by `model.train`), so every other
param tree, checkpoint and the source checkpoint are as before; the checkpoint reader loads
a checkpoint with or without it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from stagejax.errors import ConfigError, InputError
from stagejax.model import dit, encoder, flow, layers

PHASES = ("pretrain", "finetune", "progress")


def check_config(cfg):
    if cfg.dit_layers % 4 != 0 or cfg.dit_layers <= 0:
        raise ConfigError(f"model.dit_layers={cfg.dit_layers} must be a positive multiple of 4 "
                          "(blocks alternate cross-text, self, cross-image, self)")
    if cfg.width % cfg.heads != 0:
        raise ConfigError(f"model.width={cfg.width} is not divisible by model.heads={cfg.heads}")
    if cfg.width % 4 != 0:
        raise ConfigError(f"model.width={cfg.width} must be a multiple of 4")
    if cfg.encoder_layers < 1 or cfg.top_layers < 1:
        raise ConfigError("model.encoder_layers and model.top_layers must be >= 1")
    if cfg.action_dim > cfg.max_action_dim:
        raise ConfigError("model.action_dim cannot exceed model.max_action_dim")


def init(key, cfg):
    """All parameters, float32 (without the state mask token: `add_mask_token`)."""
    check_config(cfg)
    d = cfg.width
    k = jax.random.split(key, 10)
    return {
        "encoder": encoder.init(k[0], cfg),
        "state_encoder": {"l1": layers.dense_init(k[1], cfg.max_state_dim, d),
                          "l2": layers.dense_init(k[2], d, d)},
        "action_encoder": {"w1": layers.dense_init(k[3], cfg.max_action_dim, d),
                           "w2": layers.dense_init(k[4], 2 * d, d),
                           "w3": layers.dense_init(k[5], d, d)},
        "action_pos": jax.random.normal(k[6], (cfg.horizon, d)) * 0.02,
        "dit": dit.init(k[7], cfg),
        "action_decoder": {"l1": layers.dense_init(k[8], d, d),
                           "l2": layers.dense_init(jax.random.fold_in(k[8], 1), d,
                                                   cfg.max_action_dim)},
        "progress_head": layers.dense_init(k[9], d, 1),
    }


def trainable_mask(params, phase: str):
    """Boolean pytree like params: True = updated by the optimizer.

    pretrain: everything (encoder stub included).
    finetune: top layers, VLLN, state/action encoders (and the state mask token, as GR00T
    tunes it with its projectors), action pos, DiT, decoder.
    progress: the same plus the progress head.
    """
    if phase not in PHASES:
        raise ConfigError(f"unknown training phase {phase!r}; choose from {list(PHASES)}")

    def rule(path, _):
        top = path[0].key
        if phase == "pretrain":
            return True
        if top == "encoder":
            return path[1].key != "stub"
        if top == "progress_head":
            return phase == "progress"
        return True

    return jax.tree_util.tree_map_with_path(rule, params)


def action_dim_mask(cfg):
    """f32 (max_action_dim,): 1 on the real action dims."""
    return (jnp.arange(cfg.max_action_dim) < cfg.action_dim).astype(jnp.float32)


def encode_state(params, cfg, state64):
    dtype = layers.dtype_of(cfg.compute_dtype)
    p = params["state_encoder"]
    return layers.dense(p["l2"], jax.nn.relu(layers.dense(p["l1"], state64, dtype)), dtype)


def encode_actions(params, cfg, x_t, t_bucket):
    """x_t (B, H, max_action_dim), t_bucket (B,) -> (B, H, D)."""
    dtype = layers.dtype_of(cfg.compute_dtype)
    p = params["action_encoder"]
    a = layers.dense(p["w1"], x_t, dtype)
    tau = jnp.broadcast_to(layers.sinusoid(t_bucket, cfg.width)[:, None, :], a.shape)
    h = jax.nn.swish(layers.dense(p["w2"], jnp.concatenate([a, tau], -1), dtype))
    return layers.dense(p["w3"], h, dtype)


def head_forward(params, cfg, vl, state_tok, action_tok, t_bucket, drop=None):
    """DiT over [state token, action tokens + pos]; returns (B, 1+H, D). drop: the DiT's
    training dropout (`dit_dropout`), None at evaluation."""
    h = jnp.concatenate([state_tok[:, None, :], action_tok + params["action_pos"][None]], axis=1)
    return dit.apply(params["dit"], cfg, h, t_bucket, vl, drop)


def decode_actions(params, cfg, h):
    dtype = layers.dtype_of(cfg.compute_dtype)
    p = params["action_decoder"]
    out = layers.dense(p["l2"], jax.nn.relu(layers.dense(p["l1"], h, dtype)), dtype)
    return out * action_dim_mask(cfg)


def velocity(params, cfg, vl, state_tok, x_t, t, drop=None):
    """Predicted flow velocity (B, H, max_action_dim) at x_t, flow time t (B,)."""
    t_bucket = flow.discretise(t, cfg.timestep_buckets)
    h = head_forward(params, cfg, vl, state_tok, encode_actions(params, cfg, x_t, t_bucket),
                     t_bucket, drop)
    return decode_actions(params, cfg, h[:, 1:])


def pad_actions(actions, cfg):
    """(B, H, action_dim) -> (B, H, max_action_dim), zero padded."""
    pad = cfg.max_action_dim - actions.shape[-1]
    return jnp.pad(actions, ((0, 0), (0, 0), (0, pad)))


def _normal(key, batch: int, shape):
    """Gaussian noise; a batch of keys (one per example) gives batch-size-independent draws."""
    is_typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    batched = key.ndim == (1 if is_typed else 2)
    if batched:
        return jax.vmap(lambda k: jax.random.normal(k, shape))(key)
    return jax.random.normal(key, (batch,) + shape)


class Regularisation(NamedTuple):
    """A training loss's regularisation (Python floats: static), from its recipe
    (`recipes.Recipe`'s fields of the same names). All 0: the program of before."""

    dropout: float = 0.0
    attention_dropout: float = 0.0
    state_dropout: float = 0.0

    @classmethod
    def of(cls, recipe) -> "Regularisation":
        return cls(recipe.dropout, recipe.attention_dropout, recipe.state_dropout)


# fold_in tags of the regularisation's keys. split(key, n)[i] equals fold_in(key, i) under
# JAX's partitionable threefry, so the tags are far above any split count: these draws are
# independent of the noise and flow-time keys, which stay what they were without them
STATE_DROPOUT_TAG = 0x5D0
DIT_DROPOUT_TAG = 0xD10
MASK_TOKEN = "state_mask_token"
MASK_TOKEN_SCALE = 0.02  # GR00T: 0.02 * torch.randn


def add_mask_token(params, key, cfg):
    """params with GR00T's learned state mask token (0.02 x standard normal, (width,)) if
    they have none yet (a fine-tune with state dropout from a source without one)."""
    if MASK_TOKEN in params:
        return params
    return {**params, MASK_TOKEN: MASK_TOKEN_SCALE * jax.random.normal(key, (cfg.width,))}


def hide_state(state_tok, key, rate: float, token):
    """GR00T's state dropout: (state_tok with each hidden example's row replaced by the mask
    `token` (D,), hidden bool (B,)), one Bernoulli(rate) draw per example."""
    hidden = jax.random.bernoulli(key, rate, state_tok.shape[:1])
    token = jnp.broadcast_to(token.astype(state_tok.dtype), state_tok.shape)
    return jnp.where(hidden[:, None], token, state_tok), hidden


def dit_dropout(key, reg: Regularisation):
    """The DiT's dropout for a training forward pass (key `fold_in(key, DIT_DROPOUT_TAG)`),
    or None when its rates are 0."""
    if reg.dropout <= 0 and reg.attention_dropout <= 0:
        return None
    return dit.Dropout(jax.random.fold_in(key, DIT_DROPOUT_TAG), reg.dropout,
                       reg.attention_dropout)


def flow_loss(params, cfg, *, images, tokens, state64, actions, action_mask, key,
              reg: Regularisation = Regularisation()):
    """GR00T's masked flow-matching loss. actions (B, H, action_dim) normalised.

    reg: the recipe's regularisation; state dropout (`hide_state`, key `fold_in(key,
    STATE_DROPOUT_TAG)`) needs the mask token (`add_mask_token`). All 0 compiles today's
    program."""
    b = actions.shape[0]
    kn, kt = jax.random.split(key)
    dim_mask = action_dim_mask(cfg)
    a = pad_actions(actions, cfg)
    noise = jax.random.normal(kn, a.shape) * dim_mask
    t = flow.sample_time(kt, (b,))
    vl = encoder.apply(params["encoder"], cfg, images, tokens)
    state_tok = encode_state(params, cfg, state64)
    if reg.state_dropout > 0:  # static: with 0 nothing is drawn and the program is unchanged
        if MASK_TOKEN not in params:
            raise InputError(f"flow_loss: state dropout {reg.state_dropout} needs the params' "
                             f"{MASK_TOKEN!r} (model.policy.add_mask_token)")
        state_tok, _ = hide_state(state_tok, jax.random.fold_in(key, STATE_DROPOUT_TAG),
                                  reg.state_dropout, params[MASK_TOKEN])
    v_hat = velocity(params, cfg, vl, state_tok, flow.noised(a, noise, t), t,
                     dit_dropout(key, reg))
    mask = action_mask[:, :, None] * dim_mask[None, None, :]
    return flow.masked_mse(v_hat, flow.velocity_target(a, noise), mask)


def sample_actions(params, cfg, images, tokens, state64, key):
    """Action chunk f32 (B, H, action_dim) by `num_inference_steps` Euler steps from noise.

    key: one key, or one key per example (B,) for results independent of batch size.
    Never hides the state token (state dropout is for training only, as in GR00T).
    """
    b = images.shape[0]
    vl = encoder.apply(params["encoder"], cfg, images, tokens)
    state_tok = encode_state(params, cfg, state64)
    noise = _normal(key, b, (cfg.horizon, cfg.max_action_dim)) * action_dim_mask(cfg)
    x = flow.euler_sample(lambda x, t: velocity(params, cfg, vl, state_tok, x, t), noise,
                          cfg.num_inference_steps)
    return x[..., : cfg.action_dim]
