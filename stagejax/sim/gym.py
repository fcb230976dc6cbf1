"""Gymnasium API over the batched MJX LIBERO-10 env.

`LiberoVectorEnv` is a `gymnasium.vector.VectorEnv` (one jit'd step / reset for the whole
batch, NEXT_STEP autoreset), `LiberoEnv` the single-env `gymnasium.Env` view. Importing this
module registers the ten tasks: ``gymnasium.make_vec("stagejax/LIBERO10-Task0-v0",
num_envs=8)`` or, by LIBERO's task name, ``gymnasium.make("stagejax/<LIBERO name>-v0")``.

Observations: {"images": u8[C,H,W,3] (agentview, robot0_eye_in_hand), "state": f32[8]}, or
with `image_keys="libero"` LIBERO's own names, {"agentview_image": u8[H,W,3],
"robot0_eye_in_hand_image": u8[H,W,3], "state": f32[8]}. The action is Box(-1, 1, (7,)).
Gymnasium's Dict spaces want dicts, so this is where the sim's `Observation` (images, state)
becomes one: the backend and `self._obs` keep the typed observation, `_observation()` converts.
`reset(seed=..., options={"init_state": i})` picks one of LIBERO's 50 fixed evaluation states
(i may be an int or one per env); `info["task"]` is the task's instruction.
`terminated` is LIBERO's success, and the reward is 1.0 on the success step, else 0.0
(LIBERO's sparse reward).

One horizon: the registered specs carry `max_episode_steps=520` (libero_10's evaluation
horizon). `gymnasium.make` applies it as gymnasium's `TimeLimit` (the single env never
truncates by itself); `gymnasium.make_vec` passes it to `LiberoVectorEnv`, which truncates
there itself (a vector entry point takes no wrappers). Override it with
`make(..., max_episode_steps=N)` / `make_vec(..., max_episode_steps=N)`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from stagejax import config as _config
from stagejax import sim
from stagejax.errors import InputError, UnknownTaskError
from stagejax.sim import camera, env, video
from stagejax.sim.tasks import NUM_INIT_STATES, TASKS

ENV_ID = "stagejax/LIBERO10-Task{}-v0"
MAX_EPISODE_STEPS = _config.SimConfig().max_episode_steps  # 520: libero_10's horizon
IMAGE_KEYS = ("stacked", "libero")  # observation layouts (see the module docstring)


# ----------------------------------------------------------------------------- shared, cached


@functools.lru_cache(maxsize=4)
def get_scene(sim_cfg):
    """One scene per SimConfig for the whole process (building it costs seconds)."""
    return sim.build_scene(sim_cfg)


@functools.lru_cache(maxsize=16)
def _libero_inits(scene, task_id: int):
    return jax.tree.map(np.asarray, sim.libero_init_states(scene, task_id))


@functools.lru_cache(maxsize=16)
def _programs(scene, resolution: int):
    """jit'd batched reset / step / select for one scene and image size (compiled per batch
    size by jit's own cache). Task ids are traced, so one program serves all ten tasks."""
    geom_type = np.asarray(scene.mj_model.geom_type, np.int32)  # static: specialises the caster

    def observe(s):
        inputs = env.render_inputs(scene, s)._replace(geom_type=geom_type)
        return env.Observation(images=camera.render(inputs, resolution),
                               state=env.robot_state(scene, s).astype(jnp.float32))

    def reset_one(task_id, init):
        s = env.reset(scene, task_id, init)
        return s, observe(s)

    def step_one(s, action):
        s = env.step(scene, s, action)
        return s, observe(s), env.success(scene, s, None)["success"]

    def select(mask, a, b):
        def pick(x, y):
            m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
            return jnp.where(m, x, y)

        return jax.tree.map(pick, a, b)

    return (jax.jit(jax.vmap(reset_one)), jax.jit(jax.vmap(step_one)), jax.jit(select))


class Backend(NamedTuple):
    """What the gym wrappers need from the simulator (tests may substitute a toy one)."""

    scene: object
    reset: object  # jit(vmap): (task_ids i32[N], InitState[N]) -> (EnvState[N], Observation[N])
    # jit(vmap): (EnvState[N], actions f32[N,7]) -> (EnvState[N], Observation[N], bool[N])
    step: object
    select: object  # jit: (mask bool[N], a, b) -> where(mask, a, b) leaf by leaf
    inits: object  # task_id -> LIBERO's 50 InitStates (host arrays, leading axis 50)


def backend(sim_cfg, resolution: int) -> Backend:
    scene = get_scene(sim_cfg)
    reset, step, select = _programs(scene, resolution)
    return Backend(scene, reset, step, select, functools.partial(_libero_inits, scene))


def resolve_task(task) -> int:
    """Task id from an int 0..len(TASKS) - 1, a LIBERO task name or its instruction."""
    if isinstance(task, (int, np.integer)) and not isinstance(task, bool):
        if 0 <= int(task) < len(TASKS):
            return int(task)
    elif isinstance(task, str):
        for t in TASKS:
            if task in (t.name, t.language):
                return t.index
    raise UnknownTaskError(f"unknown LIBERO-10 task {task!r}; use 0..{len(TASKS) - 1}, a "
                           f"LIBERO task name (e.g. {TASKS[0].name!r}) or its instruction")


def _spaces(cameras, resolution: int, image_keys: str):
    state = spaces.Box(-np.inf, np.inf, (8,), np.float32)
    if image_keys == "libero":
        image = spaces.Box(0, 255, (resolution, resolution, 3), np.uint8)
        obs = spaces.Dict({**{f"{cam}_image": image for cam in cameras}, "state": state})
    else:
        obs = spaces.Dict({
            "images": spaces.Box(0, 255, (len(cameras), resolution, resolution, 3), np.uint8),
            "state": state,
        })
    return obs, spaces.Box(-1.0, 1.0, (7,), np.float32)


def _resolve_cfg(preset, resolution, max_episode_steps):
    cfg = _config.get_preset(preset) if isinstance(preset, str) else preset
    res = cfg.camera.resolution if resolution is None else resolution
    if isinstance(res, bool) or not isinstance(res, (int, np.integer)) or res < 1:
        raise InputError(f"resolution must be a positive int, got {res!r}")
    steps = cfg.sim.max_episode_steps if max_episode_steps is None else max_episode_steps
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise InputError(f"max_episode_steps must be a positive int, got {steps!r}")
    return cfg, int(res), int(steps)


def _to_host(tree):
    return jax.tree.map(np.asarray, tree)


# ----------------------------------------------------------------------------- vector env


class LiberoVectorEnv(VectorEnv):
    """`num_envs` LIBERO-10 envs stepped together by one compiled program.

    task: one task (id, LIBERO name or instruction) or one per env. preset: a preset name or
    a `StudyConfig` (sim physics and default camera resolution). max_episode_steps: the
    horizon (`make_vec` passes the spec's 520; default the preset's `sim.max_episode_steps`).
    image_keys: "stacked" (one `images` array) or "libero" (`agentview_image`, ...).
    Autoreset is NEXT_STEP
    (gymnasium's default): the step after an episode ends resets that env, ignoring its
    action, and returns the new episode's first observation with reward 0.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"],
                "render_fps": 20}

    def __init__(self, num_envs: int = 1, task=0, preset="auto", resolution: int | None = None,
                 max_episode_steps: int | None = None, render_mode: str | None = None,
                 image_keys: str = "stacked"):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise InputError(f"num_envs must be a positive int, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise InputError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if image_keys not in IMAGE_KEYS:
            raise InputError(f"image_keys must be one of {IMAGE_KEYS}, got {image_keys!r}")
        self.image_keys = image_keys
        self.cfg, self.resolution, self.max_episode_steps = _resolve_cfg(
            preset, resolution, max_episode_steps)
        tasks = [task] * num_envs if np.ndim(task) == 0 else list(task)
        if len(tasks) != num_envs:
            raise InputError(f"task: got {len(tasks)} tasks for num_envs={num_envs}")
        self.task_ids = np.array([resolve_task(t) for t in tasks], np.int32)
        self.tasks = np.array([TASKS[t].language for t in self.task_ids], object)
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self._backend = backend(self.cfg.sim, self.resolution)
        self.scene = self._backend.scene
        self._reset_fn, self._step_fn, self._select = (
            self._backend.reset, self._backend.step, self._backend.select)
        self.cameras = tuple(self.cfg.camera.cameras)
        self.single_observation_space, self.single_action_space = _spaces(
            self.cameras, self.resolution, image_keys)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._states = None
        self._obs = None
        self._t = np.zeros(self.num_envs, np.int64)
        self._done = np.zeros(self.num_envs, bool)
        self._init_idx = np.zeros(self.num_envs, np.int64)

    # --- helpers
    def _init_rows(self, idx):
        rows = [jax.tree.map(lambda x: x[i], self._backend.inits(int(t)))
                for t, i in zip(self.task_ids, idx)]
        return jax.tree.map(lambda *x: jnp.asarray(np.stack(x)), *rows)

    def _draw_init(self, n):
        return self.np_random.integers(0, NUM_INIT_STATES, size=n)

    def _parse_init(self, options):
        if options is None or "init_state" not in options:
            return self._draw_init(self.num_envs)
        idx = np.asarray(options["init_state"])
        if idx.ndim == 0:
            idx = np.full(self.num_envs, idx)
        if idx.shape != (self.num_envs,) or not np.issubdtype(idx.dtype, np.integer) \
                or np.any((idx < 0) | (idx >= NUM_INIT_STATES)):
            raise InputError(f"options['init_state'] must be an int in 0..{NUM_INIT_STATES - 1} or "
                             f"{self.num_envs} of them, got {options['init_state']!r}")
        return idx.astype(np.int64)

    def _info(self, success):
        return {"success": success.copy(), "init_state": self._init_idx.copy(),
                "task_id": self.task_ids.copy(), "task": self.tasks.copy(),
                "step": self._t.copy()}

    def _observation(self):
        """The host observation as the Dict space's dict, in the chosen layout (`self._obs`
        keeps the typed `Observation`)."""
        images, state = self._obs.images, self._obs.state
        if self.image_keys == "stacked":
            return {"images": images, "state": state}
        return {**{f"{cam}_image": images[:, c] for c, cam in enumerate(self.cameras)},
                "state": state}

    # --- gymnasium API
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        idx = self._parse_init(options)
        self._init_idx = idx
        self._states, obs = self._reset_fn(jnp.asarray(self.task_ids), self._init_rows(idx))
        self._obs = _to_host(obs)
        self._t[:] = 0
        self._done[:] = False
        return self._observation(), self._info(np.zeros(self.num_envs, bool))

    def step(self, actions):
        if self._states is None:
            raise InputError("call reset() before step()")
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.num_envs, 7):
            raise InputError(f"actions must have shape ({self.num_envs}, 7), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise InputError("actions contain NaN/inf")
        states, obs, success = self._step_fn(self._states, jnp.asarray(np.clip(actions, -1, 1)))
        success = np.asarray(success, bool)
        restart = self._done.copy()
        self._t += 1
        if restart.any():  # NEXT_STEP autoreset: these envs start a new episode instead
            new_idx = self._init_idx.copy()
            new_idx[restart] = self._draw_init(int(restart.sum()))
            r_states, r_obs = self._reset_fn(jnp.asarray(self.task_ids), self._init_rows(new_idx))
            mask = jnp.asarray(restart)
            states = self._select(mask, r_states, states)
            obs = self._select(mask, r_obs, obs)
            self._init_idx = new_idx
            self._t[restart] = 0
            success = success & ~restart
        self._states = states
        self._obs = _to_host(obs)
        terminated = success
        if self.max_episode_steps is None:  # the single env: gymnasium's TimeLimit truncates
            truncated = np.zeros(self.num_envs, bool)
        else:
            truncated = (self._t >= self.max_episode_steps) & ~terminated & ~restart
        self._done = terminated | truncated
        rewards = terminated.astype(np.float64)
        return self._observation(), rewards, terminated, truncated, self._info(success)

    def render(self):
        if self.render_mode != "rgb_array" or self._obs is None:
            return None
        return tuple(video.compose_frame(im) for im in self._obs.images)

    def close_extras(self, **kwargs):
        self._states = None


# ----------------------------------------------------------------------------- single env


class LiberoEnv(gymnasium.Env):
    """One LIBERO-10 env (the batch-1 program of `LiberoVectorEnv`, without autoreset).

    It has no horizon of its own: `gymnasium.make` wraps it in `TimeLimit` with the spec's
    `max_episode_steps` (520), so that is the one place an episode is truncated.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task=0, preset="auto", resolution: int | None = None,
                 render_mode: str | None = None, image_keys: str = "stacked"):
        self._vec = LiberoVectorEnv(1, task, preset, resolution, None, render_mode, image_keys)
        self._vec.max_episode_steps = None  # never truncate here: TimeLimit does
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.render_mode = render_mode
        self.task_id = int(self._vec.task_ids[0])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options is not None and "init_state" in options:
            idx = options["init_state"]
        else:
            idx = int(self.np_random.integers(0, NUM_INIT_STATES))
        if isinstance(idx, bool) or not isinstance(idx, (int, np.integer)):
            raise InputError(f"options['init_state'] must be an int in 0..{NUM_INIT_STATES - 1}, "
                             f"got {idx!r}")
        obs, info = self._vec.reset(options={"init_state": int(idx)})
        return _unbatch(obs), _unbatch(info)

    def step(self, action):
        action = np.asarray(action, np.float32)
        if action.shape != (7,):
            raise InputError(f"action must have shape (7,), got {action.shape}")
        self._vec._done[:] = False  # a single env never autoresets
        obs, reward, terminated, truncated, info = self._vec.step(action[None])
        return (_unbatch(obs), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                _unbatch(info))

    def render(self):
        frames = self._vec.render()
        return None if frames is None else frames[0]


def _unbatch(tree):
    return {k: (_unbatch(v) if isinstance(v, dict) else v[0]) for k, v in tree.items()}


# ----------------------------------------------------------------------------- registry


def register_all() -> list[str]:
    """Register the study's tasks (by index and by LIBERO name); returns the ids."""
    ids = []
    for t in TASKS:
        for env_id in (ENV_ID.format(t.index), f"stagejax/{t.name}-v0"):
            if env_id not in gymnasium.registry:
                gymnasium.register(id=env_id, entry_point="stagejax.sim.gym:LiberoEnv",
                                   vector_entry_point="stagejax.sim.gym:LiberoVectorEnv",
                                   max_episode_steps=MAX_EPISODE_STEPS,
                                   kwargs={"task": t.index})
            ids.append(env_id)
    return ids


ENV_IDS = register_all()
