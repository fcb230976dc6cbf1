"""Contract: rollout.pointer.update (one-based, monotone, bounded, thresholded stage pointer)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stagejax.config import RolloutConfig
from stagejax.data.stages import K_MAX
from stagejax.rollout import pointer

_update = jax.jit(pointer.update, static_argnames=("threshold", "min_frames"))

ks = st.integers(1, K_MAX)
frames = st.integers(0, 600)
probs = st.floats(0.0, 1.0, allow_nan=False, width=32)
# The rule is applied to float32 progress: float32(0.8) itself is "not above 0.8".
THRESH32 = np.float32(0.8)


def _call(k, f, p, k_tau):
    nk, nf = _update(np.int32(k), np.int32(f), np.float32(p), np.int32(k_tau))
    return int(nk), int(nf)


def test_defaults_are_the_studys_protocol_numbers():
    cfg = RolloutConfig()
    assert cfg.progress_threshold == 0.8 and cfg.min_stage_frames == 15
    assert cfg.action_stride == 8 and cfg.progress_stride == 8


@settings(max_examples=60, deadline=None)
@given(k_tau=ks, data=st.data(), f=st.integers(0, 14), p=probs)
def test_no_advance_before_15_frames(k_tau, data, f, p):
    k = data.draw(st.integers(1, k_tau))
    assert _call(k, f, p, k_tau) == (k, f)


@settings(max_examples=60, deadline=None)
@given(k_tau=ks, data=st.data(), f=frames, p=st.floats(0.0, float(np.float32(0.8)), width=32))
def test_no_advance_at_or_below_threshold(k_tau, data, f, p):
    k = data.draw(st.integers(1, k_tau))
    assert _call(k, f, p, k_tau) == (k, f)


def test_threshold_is_strict():
    # The comparison is made in float32: p_hat = float32(0.8) does not advance, the next
    # float32 up does.
    assert _call(1, 100, np.float32(0.8), 3) == (1, 100)
    assert _call(1, 100, np.nextafter(np.float32(0.8), np.float32(1)), 3) == (2, 0)
    assert _call(1, 15, 0.81, 3) == (2, 0)  # exactly 15 frames is enough


@settings(max_examples=80, deadline=None)
@given(k_tau=ks, data=st.data(), f=frames, p=probs)
def test_monotone_bounded_at_most_one_step(k_tau, data, f, p):
    k = data.draw(st.integers(1, k_tau))
    nk, nf = _call(k, f, p, k_tau)
    assert k <= nk <= k_tau
    assert nk - k in (0, 1)
    if nk == k + 1:
        assert nf == 0  # counter restarts on advance
        assert np.float32(p) > THRESH32 and f >= 15
    else:
        assert nf == f
        assert k == k_tau or np.float32(p) <= THRESH32 or f < 15


@settings(max_examples=40, deadline=None)
@given(k_tau=ks, ps=st.lists(probs, min_size=1, max_size=200))
def test_closed_loop_sequence_matches_numpy_reference(k_tau, ps):
    """Drive the pointer as the loop does (query, then +8 control steps) and compare with an
    independent numpy re-statement of the paper's rule."""
    k, f = 1, 0
    rk, rf = 1, 0
    for p in ps:
        k, f = _call(k, f, p, k_tau)
        if np.float32(p) > THRESH32 and rf >= 15 and rk < k_tau:
            rk, rf = rk + 1, 0
        assert (k, f) == (rk, rf)
        f, rf = f + 8, rf + 8
        assert 1 <= k <= k_tau


@given(k_tau=ks)
@settings(max_examples=6, deadline=None)
def test_reaches_k_tau_with_high_progress(k_tau):
    """With stride 8 and 15 frames, stage j can end at its third query (0, 8, 16 frames):
    advances at control steps 16, 32, ..., and the pointer then stays at K_tau."""
    k, f, advances = 1, 0, []
    for q in range(8 * K_MAX):
        new_k, f = _call(k, f, 0.99, k_tau)
        if new_k != k:
            advances.append(8 * q)
        k, f = new_k, f + 8
    assert k == k_tau
    assert advances == [16 * j for j in range(1, k_tau)]


def test_vmap_and_jit_agree_with_scalar_calls():
    rng = np.random.default_rng(0)
    n = 257
    k_tau = rng.integers(1, K_MAX + 1, n).astype(np.int32)
    k = np.minimum(rng.integers(1, K_MAX + 1, n), k_tau).astype(np.int32)
    f = rng.integers(0, 40, n).astype(np.int32)
    p = rng.random(n).astype(np.float32)
    vk, vf = jax.jit(jax.vmap(pointer.update))(k, f, p, k_tau)
    for i in range(0, n, 16):
        assert (int(vk[i]), int(vf[i])) == _call(k[i], f[i], p[i], k_tau[i])
    assert vk.dtype == jnp.int32 and vf.dtype == jnp.int32
    # Custom threshold / min_frames are honoured.
    assert pointer.update(1, 3, 0.6, 2, threshold=0.5, min_frames=3)[0] == 2
