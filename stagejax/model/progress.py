"""The progress regressor: the policy network with a linear scalar head and a sigmoid on the
DiT output at the state token. Action tokens are zero (no action loss); the flow-time
embedding is fixed at bucket 0. Loss: Smooth L1 (beta 1) to p_t."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from stagejax.model import encoder, layers, policy


def logits(params, cfg, images, tokens, state64, drop=None):
    """drop: the DiT's training dropout (`policy.dit_dropout`), None at evaluation."""
    b = images.shape[0]
    vl = encoder.apply(params["encoder"], cfg, images, tokens)
    state_tok = policy.encode_state(params, cfg, state64)
    zeros = jnp.zeros((b, cfg.horizon, cfg.width), jnp.float32)
    h = policy.head_forward(params, cfg, vl, state_tok, zeros, jnp.zeros((b,), jnp.int32),
                            drop)
    dtype = layers.dtype_of(cfg.compute_dtype)
    return layers.dense(params["progress_head"], h[:, 0], dtype)[:, 0]


def predict(params, cfg, images, tokens, state64):
    """Estimated completion of the active stage, f32 (B,) in (0, 1)."""
    return jax.nn.sigmoid(logits(params, cfg, images, tokens, state64))


def smooth_l1(pred, target, beta: float = 1.0):
    d = jnp.abs(pred - target)
    return jnp.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta)


def loss(params, cfg, images, tokens, state64, target, key=None,
         reg: policy.Regularisation = policy.Regularisation()):
    """The training loss; reg: the recipe's DiT dropout (its key from `key`; the progress
    loss has no state dropout)."""
    drop = None if key is None else policy.dit_dropout(key, reg)
    p = jax.nn.sigmoid(logits(params, cfg, images, tokens, state64, drop))
    return smooth_l1(p, target).mean()
