"""The batched env: init-state mapping vs reference.json, determinism, batch-size invariance,
zero-action drift, no NaN / no object through the table under random actions, bad input."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax import sim
from stagejax.config import SimConfig
from stagejax.errors import InputError, UnknownTaskError

REF = os.path.join(os.path.dirname(sim.__file__), "data", "libero10.json")


@pytest.fixture(scope="module")
def scene():
    return sim.build_scene(SimConfig())


@pytest.fixture(scope="module")
def fns(scene):
    reset = jax.jit(jax.vmap(lambda ti, i: sim.reset(scene, ti, i)))
    step = jax.jit(jax.vmap(lambda s, a: sim.step(scene, s, a)))
    priv = jax.jit(jax.vmap(lambda s: sim.privileged(scene, s)))
    return reset, step, priv


def _row0_all_tasks(scene):
    inits = [jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(scene, t)) for t in range(10)]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *inits)


def test_init_mapping_matches_reference_rows(scene):
    data = json.load(open(REF))
    for t in (0, 3, 9):
        init = sim.libero_init_states(scene, t)
        assert init.slot_pos.shape == (50, 8, 3)
        row = data["tasks"][t]["init_states"][7]
        for j in data["tasks"][t]["joints"]:
            a = 1 + j["qposadr"]
            if j["type"] == "free":
                s = sim.TASKS[t].slot_of(j["name"][:-7])
                np.testing.assert_allclose(init.slot_pos[7, s], row[a:a + 3], atol=1e-6)
                np.testing.assert_allclose(init.slot_quat[7, s], row[a + 3:a + 7], atol=1e-6)
    assert float(sim.libero_init_states(scene, 3).fixture_q[0, 2]) < -0.14  # drawer starts open
    assert float(sim.libero_init_states(scene, 9).fixture_q[0, 4]) < -1.3  # door starts open
    assert float(sim.libero_init_states(scene, 8).fixture_q[0, 3]) >= 0.5  # stove starts on


def test_settled_xy_within_5mm_and_zero_action_holds(scene, fns):
    reset, step, priv = fns
    init = _row0_all_tasks(scene)
    st = reset(jnp.arange(10), init)
    p = priv(st)
    err = np.linalg.norm(np.asarray(p.slot_pos[:, :, :2] - init.slot_pos[:, :, :2]), axis=-1)
    err = np.where(np.asarray(p.slot_in_use), err, 0)
    assert err.max() < 0.005, np.round(err * 1000, 1)
    e0 = np.asarray(p.eef_pos)
    s = st
    for _ in range(100):
        s = step(s, jnp.zeros((10, 7)))
    drift = np.linalg.norm(np.asarray(priv(s).eef_pos) - e0, axis=-1)
    assert drift.max() < 0.002
    # success dict is named per task when the task is concrete
    one = jax.tree_util.tree_map(lambda x: x[2], st)
    keys = set(sim.success(scene, one))
    assert "TurnOn(stove_knob)" in keys and "success" in keys


def test_determinism_and_batch_invariance(scene, fns):
    reset, step, priv = fns
    init = _row0_all_tasks(scene)
    key = jax.random.PRNGKey(3)
    acts = jax.random.uniform(key, (6, 10, 7), minval=-1, maxval=1)

    def run(idx):
        sub = jax.tree_util.tree_map(lambda x: x[idx], init)
        s = reset(jnp.asarray(idx), sub)
        for k in range(acts.shape[0]):
            s = step(s, acts[k][idx])
        return np.asarray(priv(s).slot_pos)

    full = run(np.arange(10))
    again = run(np.arange(10))
    np.testing.assert_array_equal(full, again)
    part = run(np.array([2, 5, 9]))
    # float32 contact dynamics under a different batch size (XLA vectorises differently) drift
    # by ~2e-5 m after 6 random steps (measured 1.8e-5); 0.1 mm still catches cross-env leaks
    np.testing.assert_allclose(part, full[[2, 5, 9]], atol=1e-4)


def test_bad_input_errors(scene):
    init = jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(scene, 0))
    bad = len(scene.tasks)  # one past the scene's task table (the study's, then the corpus's)
    with pytest.raises(UnknownTaskError, match=f"{bad}; the scene's task ids are 0..{bad - 1}"):
        sim.libero_init_states(scene, bad)
    with pytest.raises(UnknownTaskError, match="-1"):
        sim.reset(scene, -1, init)
    with pytest.raises(InputError, match="slot_pos"):
        sim.reset(scene, 0, sim.InitState(init.slot_pos[:3], init.slot_quat, init.fixture_q))
    with pytest.raises(InputError, match=r"\(6,\)"):
        sim.step(scene, None, jnp.zeros(6))


def test_sampler_is_keyed_and_differs_from_eval(scene):
    a = sim.sample_init_states(scene, jax.random.PRNGKey(0), 0, 4)
    b = sim.sample_init_states(scene, jax.random.PRNGKey(0), 0, 4)
    np.testing.assert_array_equal(a.slot_pos, b.slot_pos)
    ev = sim.libero_init_states(scene, 0)
    d = np.abs(np.asarray(a.slot_pos)[:, None] - np.asarray(ev.slot_pos)[None]).max(axis=(-1, -2))
    assert d.min() > 1e-4


def _random_rollout(scene, fns, steps):
    reset, step, priv = fns
    init = _row0_all_tasks(scene)
    s = reset(jnp.arange(10), init)
    key = jax.random.PRNGKey(0)
    tops = np.asarray(scene.task_params.table_top)
    worst = np.inf
    for k in range(steps):
        a = jax.random.uniform(jax.random.fold_in(key, k), (10, 7), minval=-1, maxval=1)
        s = step(s, a)
        p = priv(s)
        pos = np.asarray(p.slot_pos)
        assert np.all(np.isfinite(pos)) and np.all(np.isfinite(np.asarray(s.data.qpos)))
        # an object whose centre sinks below the table top while over the table went through it
        cz = np.asarray(p.slot_center)[..., 2]
        over = np.asarray(p.slot_in_use)
        worst = min(worst, float(np.min(np.where(over, cz - tops[:, None], np.inf))))
    return worst


def test_random_actions_short(scene, fns):
    assert _random_rollout(scene, fns, 30) > -0.005


@pytest.mark.slow
def test_random_actions_520(scene, fns):
    assert _random_rollout(scene, fns, 520) > -0.005


def test_grasp_assist_picks_and_lifts_a_can(scene, fns):
    """A scripted top-down pick of the alphabet soup (task 1) in 10 envs (init rows 0..9):
    hover, descend, close, lift 15 cm. The grasp assist must attach the can to the hand, and
    the can must rise with it; opening must release it (it then falls back)."""
    reset, step, priv = fns
    t, slot = 1, sim.TASKS[1].slot_of("alphabet_soup_1")
    init = jax.tree_util.tree_map(lambda x: x[:10], sim.libero_init_states(scene, t))
    s = reset(jnp.full(10, t), init)
    p = priv(s)
    obj0 = np.asarray(p.slot_center[:, slot])

    def go(s, target, grip, n):
        for _ in range(n):
            e = np.asarray(priv(s).eef_pos)
            a = np.zeros((10, 7), np.float32)
            a[:, :3] = np.clip((target - e) / 0.05, -1, 1)
            a[:, 6] = grip
            s = step(s, jnp.asarray(a))
        return s

    s = go(s, obj0 + [0, 0, 0.10], -1.0, 14)
    s = go(s, obj0, -1.0, 10)
    s = go(s, obj0, 1.0, 6)
    p = priv(s)
    assert np.all(np.asarray(p.attached) == slot), np.asarray(p.attached)
    s = go(s, obj0 + [0, 0, 0.15], 1.0, 8)
    p = priv(s)
    lift = np.asarray(p.slot_center[:, slot, 2]) - obj0[:, 2]
    assert np.all(lift > 0.10), lift
    s = go(s, obj0 + [0, 0, 0.15], -1.0, 12)
    p = priv(s)
    assert np.all(np.asarray(p.attached) == -1)
    assert np.all(np.asarray(p.slot_center[:, slot, 2]) - obj0[:, 2] < 0.03)  # fell back down
