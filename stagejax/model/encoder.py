"""Vision-language side: the frozen encoder stub (stands in for Eagle), the four trainable top
layers, and VLLN.

The stub embeds both camera images as patches (uint8 -> [0, 1] floats, a linear patch
projection, a fixed 2-D sinusoid and a learned camera embedding) and the prompt tokens (learned
token and position embeddings), then runs `encoder_layers` joint transformer layers over
`[text tokens, image tokens]`. `top_layers` more layers and a LayerNorm (VLLN) follow. The
output keeps the split: `VLFeatures.text` (B, L, D) with its pad mask, `VLFeatures.image`
(B, C*P, D), so the DiT's cross blocks can see text-only or image-only tokens (N1.6).

`encode_frozen` and `encode_top` are separate so that the frozen stub's output can be
computed once per (frame, prompt) and cached.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from stagejax.model import layers
from stagejax.model.tokenizer import PAD_ID


class VLFeatures(NamedTuple):
    text: jax.Array  # f32 (B, L, D)
    text_mask: jax.Array  # bool (B, L); False at pad tokens
    image: jax.Array  # f32 (B, C*P, D)


def init(key, cfg):
    d = cfg.width
    k = jax.random.split(key, 6)
    out_scale_stub = 1.0 / math.sqrt(2 * cfg.encoder_layers)
    out_scale_top = 1.0 / math.sqrt(2 * cfg.top_layers)
    stub = {
        "patch": layers.dense_init(k[0], cfg.patch * cfg.patch * 3, d),
        "camera": jax.random.normal(k[1], (cfg.num_cameras, d)) * 0.02,
        "token": jax.random.normal(k[2], (cfg.vocab_size, d)) * 0.02,
        "text_pos": jax.random.normal(k[3], (cfg.max_prompt_len, d)) * 0.02,
        "layers": layers.stacked_init(
            lambda kk: layers.transformer_layer_init(kk, d, out_scale_stub), k[4],
            cfg.encoder_layers),
    }
    top = layers.stacked_init(
        lambda kk: layers.transformer_layer_init(kk, d, out_scale_top), k[5], cfg.top_layers)
    return {"stub": stub, "top": top, "vlln": layers.layer_norm_init(d)}


def patchify(images, patch: int):
    """uint8 (B, C, H, W, 3) -> float (B, C, H/p * W/p, p*p*3) in [0, 1]."""
    b, c, h, w, _ = images.shape
    x = images.astype(jnp.float32) / 255.0
    x = x.reshape(b, c, h // patch, patch, w // patch, patch, 3)
    x = x.transpose(0, 1, 2, 4, 3, 5, 6)
    return x.reshape(b, c, (h // patch) * (w // patch), patch * patch * 3)


def encode_frozen(p_stub, cfg, images, tokens):
    """The frozen stub. images u8 (B, C, H, W, 3), tokens i32 (B, L) -> (x (B, L+C*P, D), mask)."""
    dtype = layers.dtype_of(cfg.compute_dtype)
    b, c, h, w, _ = images.shape
    gh, gw = h // cfg.patch, w // cfg.patch
    img = layers.dense(p_stub["patch"], patchify(images, cfg.patch), dtype)  # (B, C, P, D)
    img = img + layers.sinusoid_2d(gh, gw, cfg.width)[None, None] * 0.1
    img = img + p_stub["camera"][None, :c, None, :]
    img = img.reshape(b, c * gh * gw, cfg.width)
    txt = p_stub["token"][tokens] + p_stub["text_pos"][None, : tokens.shape[1]]  # (B, L, D)
    x = jnp.concatenate([txt, img], axis=1)
    mask = jnp.concatenate([tokens != PAD_ID, jnp.ones((b, img.shape[1]), bool)], axis=1)
    x = layers.transformer_stack(p_stub["layers"], x, mask, cfg.heads, dtype)
    return x, mask


def encode_top(p, cfg, x, mask) -> VLFeatures:
    """Trainable top layers and VLLN on the stub's output; split into text and image tokens."""
    dtype = layers.dtype_of(cfg.compute_dtype)
    x = layers.transformer_stack(p["top"], x, mask, cfg.heads, dtype)
    x = layers.layer_norm(p["vlln"], x)
    n_text = cfg.max_prompt_len
    return VLFeatures(text=x[:, :n_text], text_mask=mask[:, :n_text], image=x[:, n_text:])


def apply(p, cfg, images, tokens) -> VLFeatures:
    x, mask = encode_frozen(p["stub"], cfg, images, tokens)
    return encode_top(p, cfg, x, mask)
