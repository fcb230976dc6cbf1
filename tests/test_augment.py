"""GR00T N1.6's training regularisation in JAX (issue 31 item 3) against independent facts:
the crop's window rule (GR00T's `int(side * fraction)`, centred at `(side - size) // 2`) and
its resize (PIL's bilinear), torchvision's ColorJitter formulas (a float64 numpy
re-implementation, Python's `colorsys` for the hue), dropout rates measured, and the
evaluation: no dropout, the centre crop, each model shown its own view."""

import colorsys
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from model_fixtures import prompt_table, tiny_cfg
from stagejax.data.dataset import NormStats
from stagejax.model import augment, dit, encoder, layers, policy, progress
from stagejax.model import interfaces as model_interfaces
from stagejax.rollout import evaluation

CFG = tiny_cfg()
RNG = np.random.default_rng(0)


# ----------------------------------------------------------------------------- crop
def test_crop_windows_follow_gr00ts_rule():
    # FractionalRandomCrop / FractionalCenterCrop: int(side * fraction), offsets uniform in
    # 0 .. side - size, the centre at (side - size) // 2
    assert [augment.crop_size(s, 0.95) for s in (16, 32, 64, 256)] == [15, 30, 60, 243]
    assert augment.crop_size(3, 0.1) == 1
    assert np.asarray(augment.centre_offsets(2, (64, 32), 0.95)).tolist() == [[2, 1], [2, 1]]
    off = np.asarray(augment.random_offsets(jax.random.PRNGKey(0), 4000, (64, 32), 0.95))
    rows, cols = np.bincount(off[:, 0], minlength=5), np.bincount(off[:, 1], minlength=3)
    assert rows.size == 5 and cols.size == 3  # never outside the image
    assert np.all(np.abs(rows / 4000 - 1 / 5) < 0.03) and np.all(np.abs(cols / 4000 - 1 / 3) < 0.03)


def test_crop_resize_matches_pil_bilinear_of_the_window():
    images = RNG.integers(0, 256, (3, 2, 20, 12, 3), dtype=np.uint8)  # not square on purpose
    offsets = np.array([[0, 0], [1, 0], [1, 1]], np.int32)  # 0.95: windows 19 x 11
    out = np.asarray(augment.crop_resize(jnp.asarray(images), jnp.asarray(offsets), 0.95))
    assert out.shape == images.shape and out.dtype == np.float32
    for b, (oy, ox) in enumerate(offsets):
        for c in range(2):
            for ch in range(3):
                win = images[b, c, oy:oy + 19, ox:ox + 11, ch].astype(np.float32)
                ref = np.asarray(Image.fromarray(win, mode="F").resize((12, 20), Image.BILINEAR))
                np.testing.assert_allclose(out[b, c, :, :, ch], ref, atol=2e-3)


def test_the_evaluation_view_is_the_centre_window():
    img = np.zeros((1, 2, 64, 64, 3), np.uint8)
    img[:, :, :2] = img[:, :, -2:] = img[:, :, :, :2] = img[:, :, :, -2:] = 255  # 2-px frame
    img[:, :, 2:62, 2:62] = RNG.integers(0, 200, (1, 2, 60, 60, 3))
    view = np.asarray(augment.eval_view(jnp.asarray(img), 0.95))  # the 60 px at offset 2
    assert view.max() < 200 and view.shape == img.shape  # the frame is cut off
    same = jnp.asarray(img)
    assert augment.eval_view(same, 1.0) is same and augment.train_view(None, same) is same


# ----------------------------------------------------------------------------- colour jitter
def _ref_jitter(x, order, b, c, s, h, on):
    """torchvision.transforms.ColorJitter on one image in [0, 1] (float64): adjust_brightness
    = blend with black, adjust_contrast = blend with the mean of the grayscale image,
    adjust_saturation = blend with the grayscale image, adjust_hue = hue shift in HSV."""
    def gray(y):
        return 0.2989 * y[..., 0] + 0.587 * y[..., 1] + 0.114 * y[..., 2]

    def blend(y1, y2, r):
        return np.clip(r * y1 + (1 - r) * y2, 0, 1)

    for op in order:
        if op not in on:
            continue
        if op == 0:
            x = blend(x, np.zeros_like(x), b)
        elif op == 1:
            x = blend(x, gray(x).mean(), c)
        elif op == 2:
            x = blend(x, gray(x)[..., None], s)
        else:
            flat = x.reshape(-1, 3)
            hsv = [colorsys.rgb_to_hsv(*p) for p in flat]
            x = np.array([colorsys.hsv_to_rgb((hh + h) % 1.0, ss, vv) for hh, ss, vv in hsv]
                         ).reshape(x.shape)
    return x


@pytest.mark.parametrize("strengths", [(0.3, 0.4, 0.5, 0.08), (0.0, 0.6, 0.0, 0.5)])
def test_color_jitter_matches_torchvisions_formulas(strengths):
    x = RNG.uniform(0, 1, (6, 2, 5, 4, 3)).astype(np.float32)
    draw = augment.draw_jitter(jax.random.PRNGKey(3), 6, strengths)
    out = np.asarray(augment.color_jitter(jnp.asarray(x), draw, strengths))
    on = [i for i, v in enumerate(strengths) if v > 0]
    d = jax.tree_util.tree_map(np.asarray, draw)
    for i in range(6):
        for cam in range(2):  # one draw per example, shared by its cameras (GR00T's replay)
            ref = _ref_jitter(x[i, cam].astype(np.float64), d.order[i], d.brightness[i],
                              d.contrast[i], d.saturation[i], d.hue[i], on)
            np.testing.assert_allclose(out[i, cam], ref, atol=2e-5)
    assert not np.allclose(out, x)


def test_jitter_draws_torchvisions_ranges_per_example():
    d = jax.tree_util.tree_map(np.asarray, augment.draw_jitter(
        jax.random.PRNGKey(0), 4000, (0.3, 0.4, 0.5, 0.08)))
    for factor, s in ((d.brightness, 0.3), (d.contrast, 0.4), (d.saturation, 0.5)):
        assert factor.min() >= 1 - s and factor.max() <= 1 + s  # uniform [1 - s, 1 + s]
        assert abs(factor.mean() - 1) < 0.02 and abs(factor.std() - 2 * s / 12 ** 0.5) < 0.02
    assert d.hue.min() >= -0.08 and d.hue.max() <= 0.08 and abs(d.hue.mean()) < 0.005
    assert all(sorted(o) == [0, 1, 2, 3] for o in d.order)  # torch.randperm(4) each
    assert len({tuple(o) for o in d.order}) == 24
    big = augment.draw_jitter(jax.random.PRNGKey(0), 4000, (2.0, 0, 0, 0)).brightness
    assert float(big.min()) >= 0.0  # max(0, 1 - s)


# ----------------------------------------------------------------------------- dropout
def test_dropout_rate_is_the_configured_one():
    x = jnp.ones((200_000,))
    y = np.asarray(layers.dropout(jax.random.PRNGKey(0), x, 0.2))
    zero = float(np.mean(y == 0))
    assert abs(zero - 0.2) < 4.5 * np.sqrt(0.2 * 0.8 / x.size)
    assert np.allclose(y[y != 0], 1 / 0.8) and abs(y.mean() - 1) < 0.01  # inverted dropout
    assert layers.dropout(None, x, 0.0) is x


def test_attention_weight_dropout_drops_that_share_of_the_weights():
    # identity projections and one-hot keys/values: the output rows are the attention weights
    d, q = 16, 64
    eye = {"w": jnp.eye(d), "b": jnp.zeros(d)}
    p = {"q": eye, "k": eye, "v": eye, "o": eye}
    x = jnp.asarray(RNG.normal(size=(1, q, d)), jnp.float32)
    ctx = jnp.eye(d)[None]
    w = np.asarray(layers.attention(p, x, ctx, None, 1))
    np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-5)  # softmax rows, nothing dropped
    hits = [np.mean(np.asarray(layers.attention(p, x, ctx, None, 1, weight_dropout=(
        jax.random.PRNGKey(k), 0.2))) == 0) for k in range(40)]
    assert abs(np.mean(hits) - 0.2) < 4.5 * np.sqrt(0.16 / (40 * q * d))


def test_dit_dropout_is_keyed_and_off_means_the_program_of_before():
    _, prompts = prompt_table(CFG)
    params = policy.init(jax.random.PRNGKey(0), CFG.model)
    images = jnp.asarray(RNG.integers(0, 256, (4, 2, 16, 16, 3), dtype=np.uint8))
    tokens = prompts.task_tokens[jnp.arange(4)]
    vl = encoder.apply(params["encoder"], CFG.model, images, tokens)
    h = jnp.asarray(RNG.normal(size=(4, 17, CFG.model.width)), jnp.float32)
    t = jnp.arange(4, dtype=jnp.int32) * 100

    fwd = jax.jit(lambda key, rate, att: dit.apply(
        params["dit"], CFG.model, h, t, vl, dit.Dropout(key, rate, att)), static_argnums=(1, 2))
    none = np.asarray(jax.jit(lambda: dit.apply(params["dit"], CFG.model, h, t, vl))())
    np.testing.assert_array_equal(np.asarray(fwd(jax.random.PRNGKey(1), 0.0, 0.0)), none)
    a, b = fwd(jax.random.PRNGKey(1), 0.2, 0.2), fwd(jax.random.PRNGKey(2), 0.2, 0.2)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(fwd(jax.random.PRNGKey(1), 0.2, 0.2)))
    assert not np.allclose(a, b) and not np.allclose(a, none)


# ----------------------------------------------------------------------------- evaluation
def test_evaluation_has_no_dropout_and_shows_each_model_its_own_view():
    """The agent's policy sees the centre crop its recipe trained with, the progress model
    its own (here the whole image), and a chunk depends only on its key: no dropout."""
    cfg = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, finetune=dataclasses.replace(
        CFG.train.finetune, dropout=0.2, attention_dropout=0.2, crop_scale=0.95)))
    _, prompts = prompt_table(cfg)
    params = policy.init(jax.random.PRNGKey(0), cfg.model)
    ns = NormStats(*(np.full(n, v, np.float32) for n, v in ((8, -1), (8, 1), (7, -1), (7, 1))))
    arrays = evaluation.AgentArrays(params, params, jnp.int32(0), prompts, ns)
    fns = evaluation.make_agent(cfg, arrays, evaluation.Views(0.95, 1.0))
    obs = type("Obs", (), {})()
    obs.images = jnp.asarray(RNG.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8))
    obs.state = jnp.asarray(RNG.uniform(-1, 1, 8), jnp.float32)
    key, k = jax.random.PRNGKey(5), jnp.int32(1)
    act = jax.jit(lambda key: fns.act(obs, 0, k, key))
    np.testing.assert_array_equal(np.asarray(act(key)), np.asarray(act(key)))
    tokens, s64 = model_interfaces.policy_inputs(
        0, prompts, prompt_id=jnp.zeros(1, jnp.int32), k=k[None],
        state8=ns.normalize_state(obs.state[None]), max_state_dim=cfg.model.max_state_dim)
    want = policy.sample_actions(params, cfg.model, augment.eval_view(obs.images[None], 0.95),
                                 tokens, s64, key[None])
    want = evaluation.binarize_gripper(ns.denormalize_action(want[0, :cfg.rollout.action_stride]))
    np.testing.assert_allclose(np.asarray(act(key)), np.asarray(want), atol=1e-6)
    whole = evaluation.make_agent(cfg, arrays).act(obs, 0, k, key)
    assert not np.allclose(np.asarray(whole), np.asarray(want))  # the crop reaches the policy
    ptok, ps64 = model_interfaces.progress_inputs(prompts, jnp.zeros(1, jnp.int32), k[None],
                                                  ns.normalize_state(obs.state[None]),
                                                  cfg.model.max_state_dim)
    np.testing.assert_allclose(
        float(fns.progress(obs, 0, k)),
        float(progress.predict(params, cfg.model, obs.images[None], ptok, ps64)[0]), atol=1e-6)
