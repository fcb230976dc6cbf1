"""The DiT of GR00T N1.6 over the query sequence [state token, H action tokens].

Blocks come in quads, scanned with `lax.scan` (dit_layers / 4 iterations, compiled once):
  idx % 4 == 0  cross-attention to the text VL tokens only
  idx % 4 == 1  self-attention over the query sequence
  idx % 4 == 2  cross-attention to the image VL tokens only
  idx % 4 == 3  self-attention
Block: h += Attn(AdaLN(h, temb), ctx); h += FF(LN(h)), AdaLN(x) = LN(x) * (1 + scale) + shift
with (scale, shift) = Linear(SiLU(temb)) (zero-initialised, so each block starts as plain LN).
Timestep embedding: 256-dim sinusoid of the discretised flow time, Linear, SiLU, Linear.
Output: (shift, scale) = Linear(SiLU(temb)); LN(h) * (1 + scale) + shift; Linear.

Dropout (training only, `Dropout`: GR00T N1.6's `diffusion_model_cfg.dropout` with
`final_dropout`, and its `attn_dropout`): in every block, on the attention weights
(`attention`), on the attention output twice (diffusers' attention output dropout, then the
block's `final_dropout`: kept with probability (1 - p)^2), and on the feed-forward's hidden
units and output. Block j of quad q draws from `fold_in(fold_in(key, q), j)`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from stagejax.model import layers

KINDS = ("cross_text", "self_a", "cross_image", "self_b")
TIME_SINUSOID_DIM = 256


class Dropout(NamedTuple):
    """The DiT's training dropout: rates (Python floats, static) and the forward pass's key."""

    key: jax.Array
    rate: float = 0.0  # residual branches (GR00T's DiT dropout)
    attention: float = 0.0  # attention weights (GR00T's attn_dropout)


def _block_init(key, d: int, out_scale: float):
    ka, kf, kn = jax.random.split(key, 3)
    return {"ada": layers.dense_init(kn, d, 2 * d, zero=True),
            "attn": layers.attention_init(ka, d, out_scale),
            "ln": layers.layer_norm_init(d),
            "ff": layers.mlp_init(kf, d, out_scale=out_scale)}


def init(key, cfg):
    d = cfg.width
    quads = cfg.dit_layers // 4
    out_scale = 1.0 / math.sqrt(2 * cfg.dit_layers)
    k = jax.random.split(key, 3 + len(KINDS))
    blocks = {kind: layers.stacked_init(lambda kk: _block_init(kk, d, out_scale), k[3 + i], quads)
              for i, kind in enumerate(KINDS)}
    return {
        "time": {"l1": layers.dense_init(k[0], TIME_SINUSOID_DIM, d),
                 "l2": layers.dense_init(k[1], d, d)},
        "blocks": blocks,
        "out": {"ada": layers.dense_init(k[2], d, 2 * d, zero=True),
                "proj": layers.dense_init(jax.random.fold_in(k[2], 1), d, d)},
    }


def time_embedding(p, t_bucket, dtype):
    """t_bucket i32 (B,) in [0, buckets) -> (B, D)."""
    e = layers.sinusoid(t_bucket, TIME_SINUSOID_DIM)
    return layers.dense(p["l2"], jax.nn.silu(layers.dense(p["l1"], e, dtype)), dtype)


def _block(p, h, temb_act, ctx, ctx_mask, heads, dtype, drop: Dropout | None = None):
    scale, shift = jnp.split(layers.dense(p["ada"], temb_act, dtype)[:, None, :], 2, axis=-1)
    x = layers.norm(h) * (1.0 + scale) + shift
    ctx = x if ctx is None else ctx
    if drop is None:
        h = h + layers.attention(p["attn"], x, ctx, ctx_mask, heads, dtype)
        return h + layers.mlp(p["ff"], layers.layer_norm(p["ln"], h), dtype)
    k_w, k_out, k_ff = jax.random.split(drop.key, 3)
    w_drop = (k_w, drop.attention) if drop.attention > 0 else None
    a = layers.attention(p["attn"], x, ctx, ctx_mask, heads, dtype, weight_dropout=w_drop)
    h = h + layers.dropout(k_out, a, 1.0 - (1.0 - drop.rate) ** 2)
    ff_drop = (k_ff, drop.rate) if drop.rate > 0 else None
    return h + layers.mlp(p["ff"], layers.layer_norm(p["ln"], h), dtype, drop=ff_drop)


def apply(p, cfg, h, t_bucket, vl, drop: Dropout | None = None):
    """h (B, 1+H, D) query tokens, t_bucket i32 (B,), vl: encoder.VLFeatures -> (B, 1+H, D).
    drop: training dropout (module docstring); None (evaluation, sampling): none."""
    dtype = layers.dtype_of(cfg.compute_dtype)
    temb = time_embedding(p["time"], t_bucket, dtype)
    temb_act = jax.nn.silu(temb)
    if drop is not None and drop.rate <= 0 and drop.attention <= 0:
        drop = None  # nothing to drop: today's program
    ctxs = ((vl.text, vl.text_mask), (None, None), (vl.image, None), (None, None))

    def blocks(h, bp, q=None):
        for j, (kind, (ctx, mask)) in enumerate(zip(KINDS, ctxs)):
            d = None if q is None else drop._replace(
                key=jax.random.fold_in(jax.random.fold_in(drop.key, q), j))
            h = _block(bp[kind], h, temb_act, ctx, mask, cfg.heads, dtype, d)
        return h

    if drop is None:  # the scan of before dropout existed, unchanged
        h, _ = jax.lax.scan(lambda h, bp: (blocks(h, bp), None), h, p["blocks"])
    else:
        quads = jax.tree_util.tree_leaves(p["blocks"])[0].shape[0]
        h, _ = jax.lax.scan(lambda h, xs: (blocks(h, *xs), None), h,
                            (p["blocks"], jnp.arange(quads)))
    shift, scale = jnp.split(layers.dense(p["out"]["ada"], temb_act, dtype)[:, None, :], 2, axis=-1)
    h = layers.norm(h) * (1.0 + scale) + shift
    return layers.dense(p["out"]["proj"], h, dtype)
