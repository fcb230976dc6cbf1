"""The closed loop of one episode as a `lax.scan` over chunk requests; `vmap` runs a batch.

Time line of an episode (t counts control steps after LIBERO's wait steps, which come first,
hold the arm still with the gripper open and do not count toward `max_steps`):

    for each request at t = 0, s, 2s, ...            (s = action_stride)
        o_t         = observe(state)                 # both images + robot state
        chunk       = act(o_t, task, k_t, key_t)     # pointer -> interface -> policy
        if t % progress_stride == 0:
            p_hat   = progress(o_t, task, k_t)       # task + active phrase c_{k_t}
            k_{t+s} = pointer.update(k_t, frames, p_hat, K_tau)
        execute chunk[0:s], checking the goal after every control step; the episode ends at
        the first step where it holds, or after max_steps; later steps are masked
        frames += control steps executed

A second pointer, the oracle's, runs beside it on every request: it advances by the same rule
when the simulator's stage predicate (`EnvFns.stage_holds`, `rollout.oracle`) holds instead of
when p_hat > threshold. With `LoopSpec.pointer = "learned"` it is only recorded (`true_stage`,
the pointer diagnostics) and never reaches the policy; with "oracle" it *is* the pointer the
interfaces see, and the progress model is not run.

The goal's terms (LIBERO's `In(...)`, `On(...)`, ...) are carried too: at the end of an
episode they are those of its success step, or of its last step for a failure; beside them,
whether each term held after some executed control step (`goal_terms_ever`: a subgoal done
and later undone still counts, as the source check's first-subgoal success needs).

Progress never reaches the policy: `act` sees only the pointer. The pointer used at t + s is
the one updated from o_t (the study's pipeline: progress runs while the chunk executes).

The loop is written against two small typed bundles of pure per-env functions, `EnvFns` and
`AgentFns`, so it can be driven by the MJX scene and the VLA (`rollout.evaluate`) or by toy
pieces in tests. Nothing here is jitted; `evaluate` jits once at its entry point.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from stagejax.errors import ConfigError
from stagejax.rollout import pointer


class EnvFns(NamedTuple):
    """Pure functions over ONE env state (the loop vmaps them)."""

    reset: Callable  # (task_id i32[], init) -> state
    step: Callable  # (state, action f32[7] in [-1, 1]) -> state
    observe: Callable  # state -> observation pytree (the MJX env's: `sim.Observation`)
    success: Callable  # state -> bool[]
    # state -> bool[G] goal terms (the goal is their conjunction). When given, the loop calls
    # it instead of `success` (one goal evaluation per step) and records the terms; without
    # it the one "term" recorded is success itself.
    goal_terms: Callable | None = None
    # (state, task_id, k, goal_terms bool[G]) -> bool[]: stage k's subgoal holds (privileged).
    # Drives the oracle pointer; without it no true stage is recorded (-1) and "oracle" fails.
    stage_holds: Callable | None = None


class AgentFns(NamedTuple):
    """Pure functions of ONE env's observation (the loop vmaps them)."""

    act: Callable  # (obs, task_id, k, key) -> f32[action_stride, 7], env-ready, in [-1, 1]
    progress: Callable  # (obs, task_id, k) -> f32[] completion of the active stage


@dataclass(frozen=True)
class LoopSpec:
    """Static numbers of the loop (hashable: part of the jit cache key)."""

    action_stride: int = 8
    progress_stride: int = 8
    max_steps: int = 520
    wait_steps: int = 10
    threshold: float = 0.8
    min_frames: int = 15
    k_max: int = 6
    lanes: int = 0  # envs computed side by side; 0: the whole batch (see run_batch)
    record_frames: bool = False  # also return every control step's observation (videos)
    pointer: str = "learned"  # learned | oracle: which pointer conditions the interfaces

    def __post_init__(self):
        if self.pointer not in ("learned", "oracle"):
            raise ConfigError(f"rollout.pointer {self.pointer!r}: choose learned or oracle")
        if self.action_stride < 1 or self.max_steps < 1 or self.wait_steps < 0:
            raise ConfigError(
                f"rollout needs action_stride >= 1, max_steps >= 1, wait_steps >= 0; got "
                f"{self.action_stride}, {self.max_steps}, {self.wait_steps}")
        if self.lanes < 0:
            raise ConfigError(f"rollout.lanes must be >= 0, got {self.lanes}")
        if self.progress_stride < 1 or self.progress_stride % self.action_stride:
            raise ConfigError(
                f"rollout.progress_stride ({self.progress_stride}) must be a positive multiple "
                f"of rollout.action_stride ({self.action_stride})")

    @property
    def num_requests(self) -> int:
        return -(-self.max_steps // self.action_stride)

    @classmethod
    def from_config(cls, cfg, **overrides) -> "LoopSpec":
        r = cfg.rollout
        kw = dict(action_stride=r.action_stride, progress_stride=r.progress_stride,
                  max_steps=r.max_steps, wait_steps=cfg.sim.wait_steps,
                  threshold=r.progress_threshold, min_frames=r.min_stage_frames,
                  k_max=cfg.data.k_max, lanes=r.lanes, pointer=r.pointer)
        kw.update(overrides)
        return cls(**kw)


@jax.tree_util.register_dataclass
@dataclass
class EpisodeCarry:
    """Scan carry of one episode (batched by vmap)."""

    env: Any  # sim EnvState
    k: jax.Array  # i32[] one-based stage pointer
    frames_in_stage: jax.Array  # i32[] control steps since the pointer last changed
    t: jax.Array  # i32[] control steps executed (wait steps excluded)
    done: jax.Array  # bool[] goal reached or steps exhausted
    success: jax.Array  # bool[]
    steps: jax.Array  # i32[] control steps used (the success step, or t at the end)
    goal_terms: jax.Array  # bool[G] goal terms after the last executed step
    goal_terms_ever: jax.Array  # bool[G] each term held after some executed step
    advance_steps: jax.Array  # i32[k_max - 1] t of each pointer advance, -1 padded
    num_advances: jax.Array  # i32[]
    true_k: jax.Array  # i32[] the oracle's pointer (equals k when it is the pointer)
    true_frames: jax.Array  # i32[] control steps since the oracle's pointer last changed
    true_advance_steps: jax.Array  # i32[k_max - 1] t of each oracle advance, -1 padded
    true_num_advances: jax.Array  # i32[]
    key: jax.Array  # this episode's key; request j uses fold_in(key, j)


@jax.tree_util.register_dataclass
@dataclass
class EpisodeResult:
    """What one episode returns (stacked over the batch by vmap)."""

    success: jax.Array  # bool[]
    steps: jax.Array  # i32[]
    final_stage: jax.Array  # i32[]
    num_stages: jax.Array  # i32[] K_tau
    goal_terms: jax.Array  # bool[G] terms at the success step, or at the last step
    goal_terms_ever: jax.Array  # bool[G] each term held after some executed control step
    advance_steps: jax.Array  # i32[k_max - 1]
    progress: jax.Array  # f32[num_requests] p_hat per request (nan where not queried/done)
    stage: jax.Array  # i32[num_requests] pointer that conditioned each request
    # i32[num_requests] the oracle's pointer at each request (0 ended; -1 no stage predicate)
    true_stage: jax.Array
    true_advance_steps: jax.Array  # i32[k_max - 1] the oracle's advances, -1 padded
    frames: Any  # per-control-step observations [num_requests, stride, ...] or None


def _select(pred, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), new, old)


def _goal(env: EnvFns, state):
    """(success bool[], goal terms bool[G]) of one state, from one goal evaluation."""
    if env.goal_terms is None:
        ok = jnp.asarray(env.success(state), jnp.bool_)
        return ok, ok[None]
    terms = jnp.asarray(env.goal_terms(state), jnp.bool_)
    return jnp.all(terms), terms


def run_episode(env: EnvFns, agent: AgentFns, spec: LoopSpec, num_stages, task_id, init, key):
    """One closed-loop episode (pure; vmap it over envs). `num_stages` is i32[T] of K_tau."""
    oracle = spec.pointer == "oracle"
    if oracle and env.stage_holds is None:
        raise ConfigError("rollout.pointer='oracle' needs EnvFns.stage_holds (stage predicates)")
    k_tau = jnp.asarray(num_stages, jnp.int32)[task_id]
    state = env.reset(task_id, init)
    # LIBERO's wait steps: zero motion, gripper open (-1); the goal is not checked.
    wait_action = jnp.zeros((7,), jnp.float32).at[6].set(-1.0)
    if spec.wait_steps:
        state, _ = jax.lax.scan(lambda s, _: (env.step(s, wait_action), None), state, None,
                                length=spec.wait_steps)
    first_terms = _goal(env, state)[1]  # replaced at the first step (max_steps >= 1)
    carry = EpisodeCarry(
        env=state, k=jnp.int32(1), frames_in_stage=jnp.int32(0), t=jnp.int32(0),
        done=jnp.bool_(False), success=jnp.bool_(False), steps=jnp.int32(0),
        goal_terms=first_terms, goal_terms_ever=jnp.zeros_like(first_terms),
        advance_steps=jnp.full((spec.k_max - 1,), -1, jnp.int32), num_advances=jnp.int32(0),
        true_k=jnp.int32(1), true_frames=jnp.int32(0),
        true_advance_steps=jnp.full((spec.k_max - 1,), -1, jnp.int32),
        true_num_advances=jnp.int32(0), key=key)

    def control_step(c: EpisodeCarry, action):
        active = ~c.done & (c.t < spec.max_steps)
        stepped = env.step(c.env, action)
        holds, terms = _goal(env, stepped)
        reached = active & holds
        new = EpisodeCarry(
            env=_select(active, stepped, c.env),
            k=c.k,
            frames_in_stage=c.frames_in_stage + active.astype(jnp.int32),
            t=c.t + active.astype(jnp.int32),
            done=c.done | reached,
            success=c.success | reached,
            steps=jnp.where(active, c.t + 1, c.steps),
            goal_terms=jnp.where(active, terms, c.goal_terms),
            goal_terms_ever=c.goal_terms_ever | (active & terms),
            advance_steps=c.advance_steps, num_advances=c.num_advances,
            true_k=c.true_k, true_frames=c.true_frames + active.astype(jnp.int32),
            true_advance_steps=c.true_advance_steps, true_num_advances=c.true_num_advances,
            key=c.key)
        frame = env.observe(new.env) if spec.record_frames else None
        return new, frame

    def request(c: EpisodeCarry, j):
        # j (the request index) is the same for every env, so `query` stays unbatched and
        # lax.cond really skips the progress model between queries.
        obs = env.observe(c.env)
        live = ~c.done & (c.t < spec.max_steps)
        actions = agent.act(obs, task_id, c.k, jax.random.fold_in(c.key, j))
        query = (j * spec.action_stride) % spec.progress_stride == 0
        # The oracle reads the state of o_t (its goal terms are those of the last step).
        if env.stage_holds is None:
            holds = jnp.bool_(False)
        else:
            holds = jax.lax.cond(
                query, lambda: jnp.asarray(env.stage_holds(c.env, task_id, c.true_k, c.goal_terms),
                                           jnp.bool_),
                lambda: jnp.bool_(False))
        new_tk, new_tf = pointer.update_when(c.true_k, c.true_frames, holds, k_tau, spec.min_frames)
        true_advanced = live & query & (new_tk > c.true_k)
        if oracle:  # the oracle is the pointer: no progress model
            p_hat = jnp.float32(jnp.nan)
            new_k, new_frames = new_tk, new_tf
        else:
            p_hat = jax.lax.cond(query,
                                 lambda: agent.progress(obs, task_id, c.k).astype(jnp.float32),
                                 lambda: jnp.float32(jnp.nan))
            new_k, new_frames = pointer.update(c.k, c.frames_in_stage, p_hat, k_tau,
                                               spec.threshold, spec.min_frames)
        advanced = live & query & (new_k > c.k)
        c2 = EpisodeCarry(
            env=c.env,
            k=jnp.where(advanced, new_k, c.k),
            frames_in_stage=jnp.where(advanced, new_frames, c.frames_in_stage),
            t=c.t, done=c.done, success=c.success, steps=c.steps, goal_terms=c.goal_terms,
            goal_terms_ever=c.goal_terms_ever,
            advance_steps=jnp.where(
                advanced, c.advance_steps.at[c.num_advances].set(c.t, mode="drop"),
                c.advance_steps),
            num_advances=c.num_advances + advanced.astype(jnp.int32),
            true_k=jnp.where(true_advanced, new_tk, c.true_k),
            true_frames=jnp.where(true_advanced, new_tf, c.true_frames),
            true_advance_steps=jnp.where(
                true_advanced,
                c.true_advance_steps.at[c.true_num_advances].set(c.t, mode="drop"),
                c.true_advance_steps),
            true_num_advances=c.true_num_advances + true_advanced.astype(jnp.int32),
            key=c.key)
        c3, frames = jax.lax.scan(control_step, c2, actions[: spec.action_stride])
        done = c3.done | (c3.t >= spec.max_steps)
        c3 = dataclasses.replace(c3, done=done)
        p_out = jnp.where(live & query, p_hat, jnp.nan)
        true_out = (jnp.int32(-1) if env.stage_holds is None
                    else jnp.where(live, c.true_k, 0).astype(jnp.int32))
        return c3, (p_out, jnp.where(live, c.k, 0), true_out, frames)

    final, (p_trace, k_trace, true_trace, frames) = jax.lax.scan(
        request, carry, jnp.arange(spec.num_requests, dtype=jnp.int32))
    return EpisodeResult(
        success=final.success, steps=final.steps, final_stage=final.k, num_stages=k_tau,
        goal_terms=final.goal_terms, goal_terms_ever=final.goal_terms_ever,
        advance_steps=final.advance_steps, progress=p_trace,
        stage=k_trace, true_stage=true_trace, true_advance_steps=final.true_advance_steps,
        frames=frames)


def run_batch(env: EnvFns, agent: AgentFns, spec: LoopSpec, num_stages, task_ids, inits, keys):
    """A batch of episodes: `vmap(run_episode)` over (task_ids, inits, keys).

    With `spec.lanes = L > 0` the batch (a multiple of L) runs as a `lax.map` over groups of
    L envs, each group vmapped. XLA's matmul kernels round differently for different batch
    widths (a row's result depends on M, on CPU and GPU alike), so only a fixed compiled width
    makes every episode bitwise independent of the batch size and device count; L = 0 vmaps
    the whole batch (fastest; identical only up to float rounding across batch sizes)."""
    one = jax.vmap(lambda t, i, k: run_episode(env, agent, spec, num_stages, t, i, k))
    n = task_ids.shape[0]
    lanes = spec.lanes
    if lanes == 0 or lanes >= n:
        if lanes and lanes != n:
            raise ConfigError(f"batch of {n} envs is not a multiple of rollout.lanes={lanes}")
        return one(task_ids, inits, keys)
    if n % lanes:
        raise ConfigError(f"batch of {n} envs is not a multiple of rollout.lanes={lanes}")
    group = lambda x: x.reshape((n // lanes, lanes) + x.shape[1:])  # noqa: E731
    out = jax.lax.map(lambda a: one(*a), jax.tree_util.tree_map(group, (task_ids, inits, keys)))
    return jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), out)
