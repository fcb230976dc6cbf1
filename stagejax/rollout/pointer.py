"""The shared stage pointer: a pure state machine over (k, frames_in_stage).

Counting rule (with a progress stride of `s` control steps, 8 in the study):
  * `k` is one-based; an episode starts at k = 1 with frames_in_stage = 0.
  * `frames_in_stage` is the number of control steps executed since the pointer last
    changed (or since the episode began, after LIBERO's wait steps, which do not count).
    At the progress query on the observation at control step t it equals t - t_change,
    where t_change is the query step of the last advance (0 for stage 1).
  * The closed loop queries progress on o_t, calls `update` with that count, then executes
    the chunk and adds the number of control steps executed (s) to the returned count.
  * So with s = 8 and min_frames = 15 the counts at successive queries are 0, 8, 16, ...:
    the earliest advance out of any stage is at its third query, 16 control steps after the
    stage began. The advance is recorded at step t of the observation that triggered it; the
    new pointer first conditions the policy request at t + s.
"""

from __future__ import annotations

import jax.numpy as jnp


def update(k, frames_in_stage, p_hat, k_tau, threshold=0.8, min_frames=15):
    """One pointer update. All arguments may be traced arrays (broadcastable scalars).

    Advances by exactly one when `p_hat > threshold` and `frames_in_stage >= min_frames`
    and `k < k_tau`; the frame counter restarts at 0 on advance. Never decreases and never
    exceeds `k_tau`. Returns `(k', frames')` as int32 arrays.
    """
    return update_when(k, frames_in_stage, jnp.asarray(p_hat) > threshold, k_tau, min_frames)


def update_when(k, frames_in_stage, ready, k_tau, min_frames=15):
    """`update` with the stage's completion given as a boolean: the oracle pointer's rule
    (`ready` = the simulator's stage predicate holds), the same minimum and bounds."""
    k = jnp.asarray(k, jnp.int32)
    frames_in_stage = jnp.asarray(frames_in_stage, jnp.int32)
    k_tau = jnp.asarray(k_tau, jnp.int32)
    advance = jnp.asarray(ready, jnp.bool_) & (frames_in_stage >= min_frames) & (k < k_tau)
    new_k = jnp.where(advance, k + 1, k)
    new_frames = jnp.where(advance, jnp.zeros_like(frames_in_stage), frames_in_stage)
    return new_k.astype(jnp.int32), new_frames.astype(jnp.int32)
