"""Small pure building blocks: dense, layer norm, attention, MLP, sinusoids.

Params are dicts of float32 arrays. Matmuls cast their inputs to the compute dtype
(`ModelConfig.compute_dtype`, e.g. bfloat16) and accumulate in float32; norms and softmax
run in float32.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def dtype_of(name: str):
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}[name]


# ---------------------------------------------------------------- dense
def dense_init(key, d_in: int, d_out: int, scale: float = 1.0, zero: bool = False):
    if zero:
        w = jnp.zeros((d_in, d_out), jnp.float32)
    else:
        w = jax.random.normal(key, (d_in, d_out), jnp.float32) * (scale / math.sqrt(d_in))
    return {"w": w, "b": jnp.zeros((d_out,), jnp.float32)}


def dense(p, x, dtype=jnp.float32):
    """x (..., d_in) @ w (d_in, d_out) + b, in `dtype` with float32 accumulation."""
    y = jnp.einsum("...i,io->...o", x.astype(dtype), p["w"].astype(dtype),
                   preferred_element_type=jnp.float32)
    return y + p["b"]


# ---------------------------------------------------------------- norms
def layer_norm_init(d: int):
    return {"scale": jnp.ones((d,), jnp.float32), "bias": jnp.zeros((d,), jnp.float32)}


def norm(x, eps: float = 1e-6):
    """Non-affine layer norm in float32."""
    x = x.astype(jnp.float32)
    mean = x.mean(-1, keepdims=True)
    var = jnp.square(x - mean).mean(-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + eps)


def layer_norm(p, x, eps: float = 1e-6):
    return norm(x, eps) * p["scale"] + p["bias"]


# ---------------------------------------------------------------- attention
def attention_init(key, d: int, out_scale: float = 1.0):
    kq, kk, kv, ko = jax.random.split(key, 4)
    return {"q": dense_init(kq, d, d), "k": dense_init(kk, d, d), "v": dense_init(kv, d, d),
            "o": dense_init(ko, d, d, scale=out_scale)}


def dropout(key, x, rate: float):
    """Inverted dropout: each element zeroed with probability `rate` (a Python float), the
    kept ones scaled by 1 / (1 - rate); `x` itself when rate is 0 (nothing drawn)."""
    if rate <= 0.0:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros_like(x))


def attention(p, x, ctx, key_mask, heads: int, dtype=jnp.float32, weight_dropout=None):
    """Multi-head attention of queries x (B, Q, D) over ctx (B, K, D).

    key_mask: bool (B, K) or None; False keys are ignored.
    weight_dropout: None, or (key, rate): dropout on the attention weights (training only).
    """
    b, q_len, d = x.shape
    hd = d // heads
    q = dense(p["q"], x, dtype).reshape(b, q_len, heads, hd)
    k = dense(p["k"], ctx, dtype).reshape(b, ctx.shape[1], heads, hd)
    v = dense(p["v"], ctx, dtype).reshape(b, ctx.shape[1], heads, hd)
    logits = jnp.einsum("bqhd,bkhd->bhqk", q.astype(dtype), k.astype(dtype),
                        preferred_element_type=jnp.float32) / math.sqrt(hd)
    if key_mask is not None:
        logits = jnp.where(key_mask[:, None, None, :], logits, -1e9)
    w = jax.nn.softmax(logits, axis=-1)
    if weight_dropout is not None:
        w = dropout(weight_dropout[0], w, weight_dropout[1])
    out = jnp.einsum("bhqk,bkhd->bqhd", w.astype(dtype), v.astype(dtype),
                     preferred_element_type=jnp.float32).reshape(b, q_len, d)
    return dense(p["o"], out, dtype)


# ---------------------------------------------------------------- feed-forward
def mlp_init(key, d: int, ratio: int = 4, out_scale: float = 1.0):
    k1, k2 = jax.random.split(key)
    return {"fc1": dense_init(k1, d, ratio * d), "fc2": dense_init(k2, ratio * d, d, scale=out_scale)}


def mlp(p, x, dtype=jnp.float32, drop=None):
    """fc2(gelu(fc1(x))). drop: None, or (key, rate): dropout on the hidden units and on the
    output (diffusers' FeedForward with `final_dropout`, as GR00T's DiT blocks; training)."""
    h = jax.nn.gelu(dense(p["fc1"], x, dtype), approximate=True)
    if drop is None:
        return dense(p["fc2"], h, dtype)
    k_hidden, k_out = jax.random.split(drop[0])
    return dropout(k_out, dense(p["fc2"], dropout(k_hidden, h, drop[1]), dtype), drop[1])


# ---------------------------------------------------------------- pre-LN transformer layer
def transformer_layer_init(key, d: int, out_scale: float = 1.0):
    ka, km = jax.random.split(key)
    return {"ln1": layer_norm_init(d), "attn": attention_init(ka, d, out_scale),
            "ln2": layer_norm_init(d), "mlp": mlp_init(km, d, out_scale=out_scale)}


def transformer_layer(p, x, key_mask, heads: int, dtype=jnp.float32):
    h = layer_norm(p["ln1"], x)
    x = x + attention(p["attn"], h, h, key_mask, heads, dtype)
    return x + mlp(p["mlp"], layer_norm(p["ln2"], x), dtype)


def stacked_init(init_fn, key, n: int):
    """n independent inits stacked on a leading axis (for lax.scan over layers)."""
    return jax.vmap(init_fn)(jax.random.split(key, n))


def transformer_stack(p_stacked, x, key_mask, heads: int, dtype=jnp.float32):
    def body(h, p):
        return transformer_layer(p, h, key_mask, heads, dtype), None

    x, _ = jax.lax.scan(body, x, p_stacked)
    return x


# ---------------------------------------------------------------- sinusoids
def sinusoid(x, dim: int, max_period: float = 10000.0):
    """Transformer sinusoid of scalar positions/timesteps x (...,) -> (..., dim)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    ang = x.astype(jnp.float32)[..., None] * freqs
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)


def sinusoid_2d(rows: int, cols: int, dim: int):
    """Fixed 2-D position code (rows*cols, dim): half the channels for rows, half for cols."""
    r, c = jnp.meshgrid(jnp.arange(rows), jnp.arange(cols), indexing="ij")
    return jnp.concatenate([sinusoid(r.reshape(-1), dim // 2, 100.0),
                            sinusoid(c.reshape(-1), dim - dim // 2, 100.0)], axis=-1)
