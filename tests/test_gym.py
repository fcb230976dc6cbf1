"""Contract: gymnasium API (stagejax/sim/gym.py).

Fast tests run the wrappers on a toy backend (a 1-D "reach x >= 1" task with LIBERO's
shapes) so that gymnasium's rules — spaces, NEXT_STEP autoreset, truncation at the horizon,
LIBERO success as `terminated`, seeding — are checked in seconds. The slow test runs
gymnasium's own checker on the real MJX scene.
"""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from stagejax.errors import InputError, UnknownTaskError
from stagejax.sim import Observation
from stagejax.sim import gym as sgym

RES = 8


def _toy_backend(sim_cfg, resolution):
    """x moves by 0.25 * action[0] per step; success when x >= 1; init i starts at x = i/100."""

    def obs(x):
        level = jnp.clip(x * 100, 0, 255).astype(jnp.uint8)
        return Observation(images=jnp.broadcast_to(level, (2, resolution, resolution, 3)),
                           state=jnp.full((8,), x, jnp.float32))

    def reset_one(task_id, init):
        x = init["x"] + 0.0 * task_id
        return {"x": x}, obs(x)

    def step_one(s, a):
        x = s["x"] + 0.25 * a[0]
        return {"x": x}, obs(x), x >= 1.0

    def select(mask, a, b):
        return jax.tree.map(lambda u, v: jnp.where(mask.reshape(mask.shape + (1,) * (u.ndim - 1)), u, v), a, b)

    inits = {"x": np.arange(50, dtype=np.float32) / 100.0}
    return sgym.Backend(None, jax.jit(jax.vmap(reset_one)), jax.jit(jax.vmap(step_one)),
                        jax.jit(select), lambda task_id: inits)


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setattr(sgym, "backend", _toy_backend)


def test_registered_ids_make_the_right_classes(toy):
    for i in range(10):
        assert sgym.ENV_ID.format(i) in gymnasium.registry
    from stagejax.sim.tasks import TASKS

    env = gymnasium.make(f"stagejax/{TASKS[3].name}-v0", preset="smoke", resolution=RES)
    assert isinstance(env.unwrapped, sgym.LiberoEnv) and env.unwrapped.task_id == 3
    venv = gymnasium.make_vec("stagejax/LIBERO10-Task7-v0", num_envs=3, preset="smoke", resolution=RES)
    assert isinstance(venv, sgym.LiberoVectorEnv)
    assert venv.num_envs == 3 and list(venv.task_ids) == [7, 7, 7]


def test_vector_spaces_shapes_and_dtypes(toy):
    env = sgym.LiberoVectorEnv(4, task=2, preset="smoke", resolution=RES)
    assert env.single_action_space == gymnasium.spaces.Box(-1, 1, (7,), np.float32)
    assert env.observation_space["images"].shape == (4, 2, RES, RES, 3)
    assert env.observation_space["images"].dtype == np.uint8
    assert env.observation_space["state"].shape == (4, 8)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    obs, rew, term, trunc, info = env.step(env.action_space.sample())
    assert obs in env.observation_space
    assert rew.shape == term.shape == trunc.shape == (4,)
    assert term.dtype == trunc.dtype == np.bool_
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP


def test_init_state_option_and_seed_determinism(toy):
    env = sgym.LiberoVectorEnv(3, preset="smoke", resolution=RES)
    obs, info = env.reset(options={"init_state": [5, 0, 49]})
    np.testing.assert_allclose(obs["state"][:, 0], [0.05, 0.0, 0.49], atol=1e-6)
    np.testing.assert_array_equal(info["init_state"], [5, 0, 49])
    a, _ = env.reset(seed=123)
    b, _ = env.reset(seed=123)
    c, _ = env.reset(seed=124)
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.array_equal(a["state"], c["state"])
    with pytest.raises(InputError, match="init_state"):
        env.reset(options={"init_state": 50})
    with pytest.raises(InputError, match="shape"):
        env.step(np.zeros((2, 7)))
    with pytest.raises(UnknownTaskError):
        sgym.LiberoVectorEnv(1, task=10, preset="smoke")


def test_success_terminates_and_next_step_autoresets(toy):
    env = sgym.LiberoVectorEnv(2, preset="smoke", resolution=RES)
    env.reset(options={"init_state": [40, 0]})  # x = 0.4 and 0.0
    push = np.zeros((2, 7), np.float32)
    push[:, 0] = 1.0
    terms = []
    for _ in range(3):  # env 0 reaches x = 1.15 >= 1 on its third step
        obs, rew, term, trunc, info = env.step(push)
        terms.append(term.copy())
    assert [t[0] for t in terms] == [False, False, True] and not any(t[1] for t in terms)
    assert rew[0] == 1.0 and rew[1] == 0.0
    # NEXT_STEP: the following step resets env 0 (its action is ignored), reward 0
    obs, rew, term, trunc, info = env.step(push)
    assert info["step"][0] == 0 and info["step"][1] == 4
    assert obs["state"][0, 0] == pytest.approx(info["init_state"][0] / 100.0)
    assert rew[0] == 0.0 and not term[0] and not trunc[0]


def test_truncation_at_max_episode_steps(toy):
    env = sgym.LiberoVectorEnv(1, preset="smoke", resolution=RES, max_episode_steps=5)
    env.reset(options={"init_state": 0})
    still = np.zeros((1, 7), np.float32)
    flags = [env.step(still)[3][0] for _ in range(6)]
    assert flags == [False, False, False, False, True, False]  # 6th step: the autoreset


def test_default_horizon_is_libero_520(toy):
    env = sgym.LiberoVectorEnv(1, preset="paper", resolution=RES)
    assert env.max_episode_steps == 520


def test_single_env_passes_gymnasium_checker_toy(toy):
    check_env(sgym.LiberoEnv(preset="smoke", resolution=RES), skip_render_check=True)
    check_env(sgym.LiberoEnv(preset="smoke", resolution=RES, image_keys="libero"),
              skip_render_check=True)


LIBERO10_HORIZON = 520  # LIBERO's libero_10 evaluation: at most 520 control steps


def test_specs_carry_libero_horizon_and_it_is_the_only_one(toy):
    from stagejax.sim.tasks import TASKS

    for t in TASKS:
        for env_id in (sgym.ENV_ID.format(t.index), f"stagejax/{t.name}-v0"):
            assert gymnasium.spec(env_id).max_episode_steps == LIBERO10_HORIZON
    # The smoke preset's own horizon is 48 steps; through the spec the one horizon is 520,
    # applied by gymnasium's TimeLimit (the env itself never truncates).
    env = gymnasium.make("stagejax/LIBERO10-Task1-v0", preset="smoke", resolution=RES)
    assert isinstance(env, gymnasium.wrappers.TimeLimit) or any(
        isinstance(w, gymnasium.wrappers.TimeLimit) for w in _wrappers(env))
    env.reset(options={"init_state": 0})
    still = np.zeros(7, np.float32)
    truncs = [env.step(still)[3] for _ in range(LIBERO10_HORIZON)]
    assert truncs[-1] and not any(truncs[:-1])
    short = gymnasium.make("stagejax/LIBERO10-Task1-v0", preset="smoke", resolution=RES,
                           max_episode_steps=5)
    short.reset(options={"init_state": 0})
    assert [short.step(still)[3] for _ in range(5)] == [False] * 4 + [True]
    venv = gymnasium.make_vec("stagejax/LIBERO10-Task1-v0", num_envs=2, preset="smoke",
                              resolution=RES)
    assert venv.max_episode_steps == LIBERO10_HORIZON


def _wrappers(env):
    while isinstance(env, gymnasium.Wrapper):
        yield env
        env = env.env


def test_info_task_is_the_instruction(toy):
    from stagejax.sim.tasks import TASKS

    env = sgym.LiberoEnv(task=4, preset="smoke", resolution=RES)
    _, info = env.reset(seed=0)
    assert info["task"] == TASKS[4].language and isinstance(info["task"], str)
    assert env.step(np.zeros(7, np.float32))[4]["task"] == TASKS[4].language
    venv = sgym.LiberoVectorEnv(2, task=[0, 9], preset="smoke", resolution=RES)
    _, info = venv.reset(seed=0)
    assert list(info["task"]) == [TASKS[0].language, TASKS[9].language]


def test_libero_camera_names_option(toy):
    stacked = sgym.LiberoVectorEnv(2, preset="smoke", resolution=RES)
    named = sgym.LiberoVectorEnv(2, preset="smoke", resolution=RES, image_keys="libero")
    assert set(named.single_observation_space.spaces) == {
        "agentview_image", "robot0_eye_in_hand_image", "state"}
    assert named.single_observation_space["agentview_image"].shape == (RES, RES, 3)
    a, _ = stacked.reset(options={"init_state": [3, 7]})
    b, _ = named.reset(options={"init_state": [3, 7]})
    assert b in named.observation_space
    np.testing.assert_array_equal(b["agentview_image"], a["images"][:, 0])
    np.testing.assert_array_equal(b["robot0_eye_in_hand_image"], a["images"][:, 1])
    with pytest.raises(InputError, match="image_keys"):
        sgym.LiberoVectorEnv(1, preset="smoke", resolution=RES, image_keys="robosuite")


@pytest.mark.slow
def test_real_scene_check_env_and_vector_env():
    env = sgym.LiberoEnv(task=0, preset="smoke", resolution=16)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"init_state": 0})
    assert obs in env.observation_space and np.all(np.isfinite(obs["state"]))
    venv = sgym.LiberoVectorEnv(1, task=0, preset="smoke", resolution=16)  # same programs
    o1, _ = venv.reset(options={"init_state": 0})
    np.testing.assert_array_equal(o1["images"][0], obs["images"])
    o, r, te, tr, i = venv.step(np.zeros((1, 7), np.float32))
    assert o in venv.observation_space and not te[0] and not tr[0]
