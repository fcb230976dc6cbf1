"""Flow matching against independent facts: the linear path, its exact velocity, the loss."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax.model import flow


@pytest.mark.parametrize("num_steps", [1, 4, 7])
def test_exact_velocity_of_linear_path_reproduces_action(num_steps):
    # For x_t = (1-t) noise + t a, the exact velocity field is (a - x) / (1 - t); any Euler
    # step on a straight path lands on the path, so the sampler must return a exactly.
    rng = np.random.default_rng(0)
    action = jnp.asarray(rng.uniform(-1, 1, (3, 16, 7)), jnp.float32)
    noise = jnp.asarray(rng.normal(size=(3, 16, 7)), jnp.float32)
    oracle = lambda x, t: (action - x) / (1.0 - t)[:, None, None]  # noqa: E731
    out = flow.euler_sample(oracle, noise, num_steps)
    np.testing.assert_allclose(np.asarray(out), np.asarray(action), atol=1e-5)


def test_sampler_with_constant_target_velocity_matches_float64():
    rng = np.random.default_rng(1)
    a, n = rng.uniform(-1, 1, (2, 16, 7)), rng.normal(size=(2, 16, 7))
    out = flow.euler_sample(lambda x, t: jnp.asarray(a - n, jnp.float32),
                            jnp.asarray(n, jnp.float32), 4)
    np.testing.assert_allclose(np.asarray(out), a, atol=1e-5)


def test_path_endpoints_and_target():
    rng = np.random.default_rng(2)
    a = jnp.asarray(rng.normal(size=(2, 16, 7)), jnp.float32)
    n = jnp.asarray(rng.normal(size=(2, 16, 7)), jnp.float32)
    np.testing.assert_allclose(flow.noised(a, n, jnp.zeros(2)), n)  # t = 0 is noise
    np.testing.assert_allclose(flow.noised(a, n, jnp.ones(2)), a, atol=1e-6)  # t = 1 is data
    # d x_t / d t of the path equals the target
    dxdt = jax.jacfwd(lambda t: flow.noised(a, n, jnp.full((2,), t)))(0.3)
    np.testing.assert_allclose(dxdt, flow.velocity_target(a, n), atol=1e-5)


def test_loss_zero_at_true_velocity_positive_elsewhere():
    rng = np.random.default_rng(3)
    target = jnp.asarray(rng.normal(size=(4, 16, 32)), jnp.float32)
    mask = np.zeros((4, 16, 32), np.float32)
    mask[:, :, :7] = 1.0
    mask[1, 12:] = 0.0  # chunk past the episode end
    mask = jnp.asarray(mask)
    assert float(flow.masked_mse(target, target, mask)) == 0.0
    bumped = target.at[0, 0, 0].add(0.5)
    want = 0.25 / (float(mask.sum()) + 1e-6)  # GR00T's sum / (mask.sum() + 1e-6)
    assert float(flow.masked_mse(bumped, target, mask)) == pytest.approx(want, rel=1e-5)
    # masked-out errors (padded dims, padded horizon) do not count
    assert float(flow.masked_mse(target.at[0, 0, 20].add(3.0), target, mask)) == 0.0
    assert float(flow.masked_mse(target.at[1, 14, 2].add(3.0), target, mask)) == 0.0


def test_time_distribution():
    t = np.asarray(flow.sample_time(jax.random.PRNGKey(0), (200_000,)), np.float64)
    assert t.min() >= 0.0 and t.max() <= 0.999
    # s ~ Beta(1.5, 1): E[s] = 0.6, so E[t] = 0.4 * 0.999; P(s < 0.5) = 0.5 ** 1.5
    assert t.mean() == pytest.approx(0.4 * 0.999, abs=3e-3)
    assert np.mean(t > 0.5 * 0.999) == pytest.approx(0.5 ** 1.5, abs=5e-3)
    b = np.asarray(flow.discretise(jnp.asarray(t), 1000))
    assert b.min() >= 0 and b.max() <= 998  # t <= 0.999 -> bucket <= 999, never 1000
    assert int(flow.discretise(jnp.asarray([0.0005, 0.5, 0.9999]), 1000)[1]) == 500
