"""Flow matching, as GR00T N1.6 does it.

Convention (stated once, used everywhere):
  * t = 0 is pure Gaussian noise, t = 1 is the clean action chunk:
        x_t = (1 - t) * noise + t * action,     velocity target  v = action - noise.
  * Training time: s ~ Beta(1.5, 1), t = (1 - s) * 0.999, so t in [0, 0.999], biased to noise.
  * The network sees t discretised into `buckets` (1000) integer buckets: floor(t * buckets).
  * Loss: masked MSE of the predicted velocity, sum(mask * (v_hat - v)^2) / (sum(mask) + 1e-6),
    mask = horizon padding mask x real-action-dim mask.
  * Sampling: x_0 ~ N(0, I); for k = 0..N-1, t = k / N, x += v(x, t) / N  (N Euler steps, 4).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

T_MAX = 0.999
BETA_A, BETA_B = 1.5, 1.0


def sample_time(key, shape):
    s = jax.random.beta(key, BETA_A, BETA_B, shape)
    return (1.0 - s) * T_MAX


def discretise(t, buckets: int):
    return jnp.clip(jnp.floor(t * buckets), 0, buckets - 1).astype(jnp.int32)


def noised(action, noise, t):
    """x_t for action/noise (B, H, A) and t (B,)."""
    t = t[:, None, None]
    return (1.0 - t) * noise + t * action


def velocity_target(action, noise):
    return action - noise


def masked_mse(pred, target, mask):
    """mask broadcastable to pred; GR00T's sum / (mask.sum() + 1e-6)."""
    mask = jnp.broadcast_to(mask, pred.shape).astype(jnp.float32)
    return jnp.sum(jnp.square(pred - target) * mask) / (mask.sum() + 1e-6)


def euler_sample(velocity_fn, noise, num_steps: int):
    """Integrate dx/dt = velocity_fn(x, t) from t = 0 (noise) to t = 1 in `num_steps` steps.

    velocity_fn(x (B, H, A), t f32 (B,)) -> (B, H, A).
    """
    dt = 1.0 / num_steps

    def step(x, k):
        t = jnp.full((x.shape[0],), k * dt, jnp.float32)
        return x + velocity_fn(x, t) * dt, None

    x, _ = jax.lax.scan(step, noise, jnp.arange(num_steps, dtype=jnp.float32))
    return x
