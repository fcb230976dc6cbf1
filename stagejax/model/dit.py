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
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from stagejax.model import layers

KINDS = ("cross_text", "self_a", "cross_image", "self_b")
TIME_SINUSOID_DIM = 256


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


def _block(p, h, temb_act, ctx, ctx_mask, heads, dtype):
    scale, shift = jnp.split(layers.dense(p["ada"], temb_act, dtype)[:, None, :], 2, axis=-1)
    x = layers.norm(h) * (1.0 + scale) + shift
    h = h + layers.attention(p["attn"], x, x if ctx is None else ctx, ctx_mask, heads, dtype)
    return h + layers.mlp(p["ff"], layers.layer_norm(p["ln"], h), dtype)


def apply(p, cfg, h, t_bucket, vl):
    """h (B, 1+H, D) query tokens, t_bucket i32 (B,), vl: encoder.VLFeatures -> (B, 1+H, D)."""
    dtype = layers.dtype_of(cfg.compute_dtype)
    temb = time_embedding(p["time"], t_bucket, dtype)
    temb_act = jax.nn.silu(temb)

    def quad(h, bp):
        h = _block(bp["cross_text"], h, temb_act, vl.text, vl.text_mask, cfg.heads, dtype)
        h = _block(bp["self_a"], h, temb_act, None, None, cfg.heads, dtype)
        h = _block(bp["cross_image"], h, temb_act, vl.image, None, cfg.heads, dtype)
        h = _block(bp["self_b"], h, temb_act, None, None, cfg.heads, dtype)
        return h, None

    h, _ = jax.lax.scan(quad, h, p["blocks"])
    shift, scale = jnp.split(layers.dense(p["out"]["ada"], temb_act, dtype)[:, None, :], 2, axis=-1)
    h = layers.norm(h) * (1.0 + scale) + shift
    return layers.dense(p["out"]["proj"], h, dtype)
