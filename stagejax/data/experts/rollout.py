"""The expert in the simulator: `init`/`act` on `sim.privileged(...)`, the one control-step
body (`expert_step`) that both `rollout_fn` and the demo `Recorder` scan, and the success
report `evaluate_experts`."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax import sim as sim_lib
from stagejax._host import NUM_INIT_STATES
from stagejax.data.experts.machine import (EXPERT, ExpertParams, ExpertState, PlanTable, init_state,
                                           step_expert)
from stagejax.data.experts.plans import pack_checked, task_plans
from stagejax.data.experts.view import make_view
from stagejax.task_registry import NUM_TASKS


def expert_params(data_cfg) -> ExpertParams:
    """The experts' pace and variety from a config's `data` section: `swap_prob` and the
    `expert_*` fields (speed range, rotation speed, grasp/release dwell)."""
    return dataclasses.replace(EXPERT, swap_prob=float(data_cfg.swap_prob),
                               speed_range=tuple(float(v) for v in data_cfg.expert_speed_range),
                               rot_speed=float(data_cfg.expert_rot_speed),
                               dwell_scale=float(data_cfg.expert_dwell_scale))


def init(plans: PlanTable, task_id, key, priv, params: ExpertParams = EXPERT) -> ExpertState:
    """Expert state for one episode (pure; vmap over envs). `priv` = sim.privileged(...).

    params: pace and variety (static; `expert_params(cfg.data)`), e.g. `swap_prob`, the
    chance that a task with two independent subgoals does them in the other order. The
    state carries what `act` needs of them."""
    return init_state(plans, task_id, key, make_view(priv), params)


def act(plans: PlanTable, task_id, state: ExpertState, priv, robot_state=None):
    """(action f32[7], new ExpertState, stage_k i32 one-based canonical, done bool).

    `robot_state` is accepted for API symmetry with the policy; the expert reads `priv`."""
    return step_expert(plans, task_id, state, make_view(priv))


# ----------------------------------------------------------------------------- one step in the sim


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ExpertCarry:
    """What an expert episode carries from one control step to the next."""

    env: Any  # sim.EnvState
    expert: Any  # ExpertState (or an injected expert's state)


class ExpertStep(NamedTuple):
    """What one control step of an expert episode yields (one env)."""

    action: jax.Array  # f32[7]
    stage: jax.Array  # i32, canonical stage index of the phase that chose the action
    done: jax.Array  # bool, expert finished after this step
    success: jax.Array  # bool, env success after this step


def expert_start(sim, scene, plans, task_id, init_state_, key, params: ExpertParams = EXPERT,
                 init_fn: Callable = init) -> ExpertCarry:
    """Reset the env from `init_state_` and start the expert on it (one env; vmap over envs).

    `sim` is the sim API (`stagejax.sim` or a stand-in with the same functions); `init_fn`
    an expert's `init` (the scripted one by default)."""
    env = sim.reset(scene, task_id, init_state_)
    return ExpertCarry(env=env, expert=init_fn(plans, task_id, key, sim.privileged(scene, env),
                                               params=params))


def expert_step(sim, scene, plans, task_id, carry: ExpertCarry, robot_state=None,
                act_fn: Callable = act) -> tuple[ExpertCarry, ExpertStep]:
    """One control step: the expert acts on the env's privileged state, the env steps.

    `robot_state` is what the caller observed this step (`sim.robot_state` when None)."""
    if robot_state is None:
        robot_state = sim.robot_state(scene, carry.env)
    action, expert, stage, done = act_fn(plans, task_id, carry.expert, sim.privileged(scene, carry.env),
                                         robot_state)
    env = sim.step(scene, carry.env, action)
    success = sim.success(scene, env)["success"]
    return ExpertCarry(env=env, expert=expert), ExpertStep(action, stage, done, success)


# ----------------------------------------------------------------------------- rollout and report


class ExpertRollout(NamedTuple):
    """Per-step records stacked over time (leading axes: env, step)."""

    action: jax.Array  # f32[B,T,7]
    state: jax.Array  # f32[B,T,8] robot state before the action
    stage: jax.Array  # i32[B,T]
    done: jax.Array  # bool[B,T] expert finished after this step
    success: jax.Array  # bool[B,T] task success after this step
    phase: jax.Array  # i32[B,T]
    variant: jax.Array  # i32[B]
    length: jax.Array  # i32[B] steps until done (T if never)
    ever_success: jax.Array  # bool[B]


def rollout_fn(scene, plans: PlanTable, steps: int, params: ExpertParams = EXPERT):
    """A function (task_ids i32[B], init InitState[B], keys[B]) -> ExpertRollout, to be jit'd.

    params: the experts' pace (`expert_params(cfg.data)`; default the fast tuned pace)."""

    def one(task_id, init_state_, key):
        c0 = expert_start(sim_lib, scene, plans, task_id, init_state_, key, params)

        def body(carry: ExpertCarry, _):
            rs = sim_lib.robot_state(scene, carry.env)
            nxt, out = expert_step(sim_lib, scene, plans, task_id, carry, rs)
            return nxt, (out.action, rs, out.stage, out.done, out.success, carry.expert.phase)

        _, (a, rs, k, d, ok, ph) = jax.lax.scan(body, c0, None, length=steps)
        length = jnp.where(jnp.any(d), jnp.argmax(d) + 1, steps)
        return ExpertRollout(a, rs, k, d, ok, ph, c0.expert.variant, length.astype(jnp.int32), jnp.any(ok))

    return jax.vmap(one)


def evaluate_experts(scene, cfg, task_ids=range(NUM_TASKS), n: int = NUM_INIT_STATES, key=None,
                     steps: int | None = None,
                     verbose: bool = True) -> dict:
    """Expert success and mean length per task on n sampled training states and on LIBERO's
    first n fixed evaluation states. Success = LIBERO's (goal holds at some step)."""
    key = jax.random.PRNGKey(cfg.data.demo_seed) if key is None else key
    steps = steps or cfg.data.max_demo_steps
    plans = pack_checked(*task_plans(scene), scene.tasks)
    run = jax.jit(rollout_fn(scene, plans, steps, expert_params(cfg.data)))
    out = {}
    for t in task_ids:
        row = {}
        for name in ("sampled", "libero"):
            if name == "sampled":
                inits = sim_lib.sample_init_states(scene, jax.random.fold_in(key, 1000 + t), t, n)
            else:
                inits = jax.tree.map(lambda x: x[:n], sim_lib.libero_init_states(scene, t))
            m = jax.tree.leaves(inits)[0].shape[0]
            keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, t), i))(jnp.arange(m))
            r = run(jnp.full((m,), t, jnp.int32), inits, keys)
            ok = np.asarray(r.ever_success)
            row[name] = {"success": float(ok.mean()), "n": int(m),
                         "mean_length": float(np.asarray(r.length).mean()),
                         "done": float(np.asarray(r.length < steps).mean())}
        out[t] = row
        if verbose:
            print(f"task {t}: sampled {row['sampled']['success']:.2f} (len {row['sampled']['mean_length']:.0f})  "
                  f"libero {row['libero']['success']:.2f} (len {row['libero']['mean_length']:.0f})", flush=True)
    return out
