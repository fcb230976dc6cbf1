"""The training images' augmentation (`train_view`) and the matching evaluation view
(`eval_view`), in JAX, per example.

Crop (GR00T N1.6's `FractionalRandomCrop` / `FractionalCenterCrop`,
gr00t/model/gr00t_n1d6/image_augmentations.py): a window of `int(side * scale)` pixels a
side (at least 1), at a random integer offset in training (uniform over every position that
fits) and at the centre (`(side - size) // 2`) at evaluation, resized back to the model's
resolution by bilinear interpolation with half-pixel centres (GR00T resizes back to its
shortest edge). Colour jitter: torchvision's `ColorJitter` semantics (brightness, contrast,
saturation and hue, each factor uniform in [max(0, 1 - s), 1 + s] (hue: [-h, h]), the four
applied in a random order, clamped to [0, 1] after each), after the crop.

One draw per example, shared by its cameras (GR00T's `ReplayCompose` replays one sample's
transform on each of its views). Inputs are uint8 (B, C, H, W, 3); an augmented view is
float32 on the same 0..255 scale (the encoder divides by 255 either way); with nothing to do
the images are returned as they are (the program of before).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

GRAY = (0.2989, 0.587, 0.114)  # torchvision's rgb_to_grayscale weights


# ---------------------------------------------------------------------------------- crop
def crop_size(side: int, scale: float) -> int:
    """GR00T's crop side: int(side * scale), at least 1."""
    return max(1, int(side * scale))


def linear_weights(out_n: int, in_n: int) -> np.ndarray:
    """(out_n, in_n) bilinear resize weights with half-pixel centres, edges clamped: output
    pixel i reads input position (i + 0.5) * in_n / out_n - 0.5."""
    pos = np.clip((np.arange(out_n) + 0.5) * in_n / out_n - 0.5, 0.0, in_n - 1)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, in_n - 1)
    frac = pos - lo
    w = np.zeros((out_n, in_n), np.float64)
    np.add.at(w, (np.arange(out_n), lo), 1.0 - frac)
    np.add.at(w, (np.arange(out_n), hi), frac)
    return w.astype(np.float32)


def crop_resize(images, offsets, scale: float):
    """images (B, C, H, W, 3), offsets i32 (B, 2) (row, column of each example's window) ->
    float32 (B, C, H, W, 3): each window of crop_size(H) x crop_size(W) resized back."""
    _, c, h, w, _ = images.shape
    ch, cw = crop_size(h, scale), crop_size(w, scale)
    ry, rx = jnp.asarray(linear_weights(h, ch)), jnp.asarray(linear_weights(w, cw))

    def one(img, off):
        win = jax.lax.dynamic_slice(img.astype(jnp.float32), (0, off[0], off[1], 0),
                                    (c, ch, cw, 3))
        return jnp.einsum("yi,cijk,xj->cyxk", ry, win, rx)

    return jax.vmap(one)(images, offsets)


def random_offsets(key, batch: int, shape, scale: float):
    """i32 (B, 2): uniform window positions (GR00T: randint(0, side - size + 1))."""
    h, w = shape
    ky, kx = jax.random.split(key)
    oy = jax.random.randint(ky, (batch,), 0, h - crop_size(h, scale) + 1)
    ox = jax.random.randint(kx, (batch,), 0, w - crop_size(w, scale) + 1)
    return jnp.stack([oy, ox], axis=1)


def centre_offsets(batch: int, shape, scale: float):
    h, w = shape
    off = ((h - crop_size(h, scale)) // 2, (w - crop_size(w, scale)) // 2)
    return jnp.broadcast_to(jnp.asarray(off, jnp.int32), (batch, 2))


# ---------------------------------------------------------------------------------- jitter
class JitterDraw(NamedTuple):
    """One example's colour jitter: the order of the four ops (a permutation of brightness,
    contrast, saturation, hue = 0..3) and their factors (1 and hue 0 for an op that is off)."""

    order: jax.Array  # i32 (B, 4)
    brightness: jax.Array  # f32 (B,)
    contrast: jax.Array
    saturation: jax.Array
    hue: jax.Array


def draw_jitter(key, batch: int, strengths) -> JitterDraw:
    """Per-example factors as torchvision draws them: uniform in [max(0, 1 - s), 1 + s]
    (hue: [-h, h]), and a random order (`torch.randperm(4)`)."""
    b, c, s, h = (float(v) for v in strengths)
    kb, kc, ks, kh, ko = jax.random.split(key, 5)

    def factor(k, v):
        return jax.random.uniform(k, (batch,), minval=max(0.0, 1.0 - v), maxval=1.0 + v)

    order = jax.vmap(lambda k: jax.random.permutation(k, 4))(jax.random.split(ko, batch))
    return JitterDraw(order.astype(jnp.int32), factor(kb, b), factor(kc, c), factor(ks, s),
                      jax.random.uniform(kh, (batch,), minval=-h, maxval=h))


def _gray(x):
    return GRAY[0] * x[..., 0] + GRAY[1] * x[..., 1] + GRAY[2] * x[..., 2]


def _blend(a, b, ratio):
    return jnp.clip(ratio * a + (1.0 - ratio) * b, 0.0, 1.0)


def rgb_to_hsv(x):
    """torchvision's `_rgb2hsv` on (..., 3) in [0, 1] -> (h, s, v) in [0, 1]."""
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    maxc, minc = x.max(-1), x.min(-1)
    eqc = maxc == minc
    cr = maxc - minc
    s = cr / jnp.where(eqc, 1.0, maxc)
    div = jnp.where(eqc, 1.0, cr)
    rc, gc, bc = (maxc - r) / div, (maxc - g) / div, (maxc - b) / div
    hr = jnp.where(maxc == r, bc - gc, 0.0)
    hg = jnp.where((maxc == g) & (maxc != r), 2.0 + rc - bc, 0.0)
    hb = jnp.where((maxc != g) & (maxc != r), 4.0 + gc - rc, 0.0)
    h = jnp.mod(((hr + hg + hb) / 6.0 + 1.0), 1.0)
    return h, s, maxc


def hsv_to_rgb(h, s, v):
    """torchvision's `_hsv2rgb` -> (..., 3)."""
    i = jnp.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.astype(jnp.int32) % 6
    p = jnp.clip(v * (1.0 - s), 0.0, 1.0)
    q = jnp.clip(v * (1.0 - s * f), 0.0, 1.0)
    t = jnp.clip(v * (1.0 - s * (1.0 - f)), 0.0, 1.0)
    table = jnp.stack([jnp.stack(c, -1) for c in
                       ((v, q, p, p, t, v), (t, v, v, q, p, p), (p, p, t, v, v, q))], -2)
    pick = jax.nn.one_hot(i, 6, dtype=v.dtype)  # (..., 6)
    return jnp.einsum("...cs,...s->...c", table, pick)


def _ops(x, d: JitterDraw, idx):
    """The four adjustments of one example's cameras x (C, H, W, 3) in [0, 1] (idx: which)."""
    if idx == 0:
        return _blend(x, 0.0, d.brightness)
    if idx == 1:  # the mean of each camera image's grayscale, as torchvision's per image
        mean = _gray(x).mean(axis=(-2, -1), keepdims=True)[..., None]
        return _blend(x, mean, d.contrast)
    if idx == 2:
        return _blend(x, _gray(x)[..., None], d.saturation)
    h, s, v = rgb_to_hsv(x)
    return hsv_to_rgb(jnp.mod(h + d.hue, 1.0), s, v)


def color_jitter(images01, draw: JitterDraw, strengths):
    """images01 f32 (B, C, H, W, 3) in [0, 1] jittered by `draw`; ops whose strength is 0 are
    skipped (torchvision leaves them out), the others run in each example's order."""
    on = [i for i, v in enumerate(strengths) if v > 0]

    def one(x, d):
        for pos in range(4):
            which = d.order[pos]
            for i in on:
                x = jnp.where(which == i, _ops(x, d, i), x)
        return x

    return jax.vmap(one)(images01, draw)


# ---------------------------------------------------------------------------------- views
def train_view(key, images, crop_scale: float = 1.0, jitter=(0.0, 0.0, 0.0, 0.0)):
    """A training batch's images, augmented (module docstring); `images` unchanged when
    crop_scale is 1 and every jitter strength is 0."""
    do_jitter = any(v > 0 for v in jitter)
    if crop_scale >= 1.0 and not do_jitter:
        return images
    b, _, h, w, _ = images.shape
    k_crop, k_jit = jax.random.split(key)
    x = images.astype(jnp.float32)
    if crop_scale < 1.0:
        x = crop_resize(images, random_offsets(k_crop, b, (h, w), crop_scale), crop_scale)
    if do_jitter:
        x = color_jitter(x / 255.0, draw_jitter(k_jit, b, jitter), jitter) * 255.0
    return x


def eval_view(images, crop_scale: float = 1.0):
    """What a model trained with `crop_scale` sees at evaluation: the centre crop resized
    back; `images` unchanged at 1."""
    if crop_scale >= 1.0:
        return images
    b, _, h, w, _ = images.shape
    return crop_resize(images, centre_offsets(b, (h, w), crop_scale), crop_scale)
