"""LIBERO-10 on MJX. Public API: `build_scene(cfg, tasks=None)`, `reset`, `step`,
`robot_state`, `privileged`, `success`, `render_inputs`, `observe`, `libero_init_states`,
`layout_init_states`, `sample_init_states`, `TASKS` (the study's, ids 0..NUM_TASKS - 1,
`task_registry.NUM_TASKS`), `ALL_TASKS` (those, then the pretraining corpus's sub-tasks: the
default scene's task table), `SCENE_ROWS` (one per LIBERO-10 scene: objects, slots, fixtures), `EnvState`,
`InitState`, `Privileged`, `Observation` (what `observe` returns: images, state),
`write_scene_images(out_dir, cfg)` (host: writes out_dir/scenes/taskN.png). A task id
indexes the scene's task table (`scene.tasks`), which names the task's scene row and goal.
Besides `build_scene` and `write_scene_images` they are pure and jit/vmap-able: their input
checks run on the host and skip traced values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.errors import InputError
from stagejax.sim import env as _env
from stagejax.sim import initstates as _init
from stagejax.sim.env import EnvState, InitState, Observation, Privileged
from stagejax.sim.images import write_scene_images  # noqa: F401 (public API)
from stagejax.sim.scene import Scene, build_scene
from stagejax.sim.tasks import (ALL_TASKS, FIXTURE_JOINTS, FIXTURES, N_SLOTS, REGIONS,  # noqa: F401
                                SCENE_ROWS, TASKS, Task, check_task_id)


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


def _check_task(scene, task_id):
    if _concrete(task_id) and np.ndim(task_id) == 0:
        check_task_id(task_id if not hasattr(task_id, "item") else task_id.item(), len(scene.tasks))


def _check_init(init):
    if not isinstance(init, InitState):
        raise InputError(f"init must be an InitState, got {type(init).__name__}")
    want = {"slot_pos": (N_SLOTS, 3), "slot_quat": (N_SLOTS, 4), "fixture_q": (len(FIXTURE_JOINTS),)}
    for k, shp in want.items():
        v = getattr(init, k)
        if tuple(np.shape(v)) != shp:
            raise InputError(f"InitState.{k} has shape {tuple(np.shape(v))}; expected {shp} (one row)")
        if _concrete(v) and not np.all(np.isfinite(np.asarray(v))):
            raise InputError(f"InitState.{k} contains NaN/inf")


def reset(scene: Scene, task_id, init: InitState) -> EnvState:
    """Pure. Robot at home, objects/fixtures from `init`, then cfg.settle_steps zero-action steps."""
    _check_task(scene, task_id)
    _check_init(init)
    return _env.reset(scene, task_id, init)


def step(scene: Scene, state: EnvState, action) -> EnvState:
    """One 20 Hz control step; action f32[7] in [-1, 1] (dpos, daxis-angle, gripper)."""
    if np.shape(action) != (7,):
        raise InputError(f"action must have shape (7,), got {np.shape(action)}")
    return _env.step(scene, state, jnp.asarray(action))


def robot_state(scene: Scene, state: EnvState):
    return _env.robot_state(scene, state)


def privileged(scene: Scene, state: EnvState) -> Privileged:
    return _env.privileged(scene, state)


def success(scene: Scene, state: EnvState) -> dict:
    """Named goal terms + "success". With a concrete task id the keys are the task's terms
    (e.g. "In(slot0,basket_contain)"); with a traced one "goal_0".."goal_2" + "success"."""
    tid = state.task_id
    if _concrete(tid) and np.ndim(tid) == 0:
        return _env.success(scene, state, int(tid))
    return _env.success(scene, state, None)


def render_inputs(scene: Scene, state: EnvState):
    return _env.render_inputs(scene, state)


def libero_init_states(scene: Scene, task_id) -> InitState:
    """LIBERO's 50 fixed states of the task's scene row."""
    return _init.libero_init_states(scene, check_task_id(task_id, len(scene.tasks)))


def layout_init_states(scene: Scene, layout) -> InitState:
    """LIBERO's 50 fixed states of scene row `layout` (0..9)."""
    return _init.layout_init_states(scene, check_task_id(layout, len(SCENE_ROWS)))


def sample_init_states(scene: Scene, key, task_id, n) -> InitState:
    if int(n) != n or n < 1:
        raise InputError(f"n must be a positive int, got {n!r}")
    return _init.sample_init_states(scene, key, check_task_id(task_id, len(scene.tasks)), int(n))


def observe(scene, state, cam_cfg) -> Observation:
    """Observation(images u8[C,H,W,3] in cfg.camera.cameras order, state f32[8])."""
    return _env.observe(scene, state, cam_cfg)


def _avoid_cpu_async_dispatch_hang() -> None:
    # MJX's solver while-loops can hang jaxlib's CPU backend under asynchronous dispatch
    # (jax-ml/jax#25861; seen here as every XLA thread idle in Execute). Synchronous
    # dispatch costs little on CPU and nothing on GPU, where this flag does not apply.
    try:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    except (AttributeError, KeyError):  # a JAX without the flag has no such hang to avoid
        pass


_avoid_cpu_async_dispatch_hang()
