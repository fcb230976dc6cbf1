"""Batched closed-loop evaluation of checkpoints, each with its interface.

All (task, episode) pairs of a run form one flat list, sorted by (task, episode), cut into
batches of `n_envs` (the last one padded with copies of its final pair, dropped on the
host). The scene has one MJX structure for all ten tasks with the task id traced, so a batch
may mix tasks. Episode e of a task starts from LIBERO's fixed evaluation state e mod 50, and
its key is `fold_in(key(rollout_seed), task_id * EPISODE_STRIDE + e)`: every episode's result
depends only on (seed, task, episode), never on `n_envs`, on the batch it landed in, on the
device count or on which other tasks were run.

One jit serves every batch, interface and checkpoint of a process (per member count): what
is evaluated is one `Agent` (policy params, progress params, interface names, prompts, norm
stats); the jit's traced argument is its `AgentArrays` (the same with the interfaces as their
codes); the scene and the config pick the compiled program and are passed beside it.
With several devices the env batch is sharded along a 1-D `jax.sharding.Mesh`
(NamedSharding); the per-episode computation is unchanged.

What is evaluated is always a group of M checkpoints (an Agent whose policy params are
stacked on a leading member axis, `stack_params`, one interface name each) over the same
episode list; one checkpoint is the group of one. M > 1 runs as one program, the per-batch
function vmapped over members, so a batch steps M x n_envs envs (MJX on a GPU is
latency-bound: wider batches cost little more); member j's records equal the group of one of
checkpoint j up to float rounding (its matmuls run at another batch width). A group of one
runs the program without the member axis (a vmapped program of one member may round
differently), so one checkpoint's records do not depend on how groups are formed elsewhere.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from stagejax import interface_registry, sim
from stagejax._host import NUM_INIT_STATES, fmt_seconds, select_devices
from stagejax.task_registry import NUM_TASKS
from stagejax.data.stages import ANNOTATION_SETS, K_MAX
from stagejax.errors import ConfigError, InputError, UnknownTaskError
from stagejax.model import augment, interfaces, policy, progress
from stagejax.model.interfaces import interface_code
from stagejax.rollout import loop, oracle
from stagejax.sim.env import MAX_TERMS

EPISODE_STRIDE = 10_000  # global episode index = task_id * EPISODE_STRIDE + episode


class Views(NamedTuple):
    """What each model sees of the shared observation: the centre crop it was trained with
    (`model.augment.eval_view`; the recipe's crop_scale, 1: the whole image). Static: part of
    the compiled program's key. The policy and the progress model read the same cameras, but
    each is shown its own view."""

    policy_crop: float = 1.0
    progress_crop: float = 1.0


class Agent(NamedTuple):
    """What an evaluation runs: one checkpoint and the interface it is evaluated with.

    The scene and the config are not in it: they are static (they pick the compiled program
    and key its cache), while everything here may change between calls of one program
    (but `views`, static too). `policy_params` carry a leading member axis of M checkpoints
    (`stack_params`; one checkpoint: M = 1) and `interface` is a sequence of M names; the
    other fields are shared by the members (`MEMBER_AXES`)."""

    policy_params: Any  # the VLA's params (`model.policy.init`), stacked: [M, ...]
    progress_params: Any  # the progress model's params
    interface: Any  # M interface names (`interface_registry.names()`), one per member
    prompts: Any  # `model.interfaces.PromptTable`, one row per LIBERO-10 task
    norm_stats: Any  # `data.dataset.NormStats` of the policy's training data
    views: Views = Views()  # the crop each model was trained with (shared by members)


class AgentArrays(NamedTuple):
    """An `Agent` as the one jit (`_batch_fn`) takes it: its interface as the i32 code (M
    codes, with the member axis), everything else as is."""

    policy_params: Any
    progress_params: Any
    interface_code: Any  # i32[M] (i32[] for the group of one, run without the member axis)
    prompts: Any
    norm_stats: Any


# vmap axes of AgentArrays over members: one checkpoint and interface each, the rest shared
MEMBER_AXES = AgentArrays(policy_params=0, progress_params=None, interface_code=0, prompts=None,
                          norm_stats=None)


def agent_arrays(agent: Agent, codes) -> AgentArrays:
    """The jit's form of `agent`, with `codes` its interface's code(s) (`_interface_codes`)."""
    return AgentArrays(agent.policy_params, agent.progress_params, codes, agent.prompts,
                       agent.norm_stats)


@dataclass(frozen=True)
class EpisodeRecords:
    """Host numpy records of N episodes, sorted by (task_id, episode)."""

    task_id: np.ndarray  # i32[N]
    episode: np.ndarray  # i32[N]
    init_state: np.ndarray  # i32[N] row of LIBERO's 50 evaluation states
    success: np.ndarray  # bool[N]
    steps: np.ndarray  # i32[N] control steps used (wait steps excluded)
    final_stage: np.ndarray  # i32[N] one-based pointer at the end
    num_stages: np.ndarray  # i32[N] K_tau
    advance_steps: np.ndarray  # i32[N, K_MAX - 1] control step of each advance, -1 padded
    progress: np.ndarray  # f32[N, R] p_hat at each request (nan: not queried / ended)
    stage: np.ndarray  # i32[N, R] pointer that conditioned each request (0: ended)
    interface: int
    rollout_seed: int
    # bool[N, G] LIBERO goal terms at the end (success step, or last step), in
    # `sim.tasks.libero_goal_names(task)` order, padded with True to G = sim.MAX_TERMS;
    # None (records made without them) becomes bool[N, 0]: not recorded.
    goal_terms: np.ndarray | None = None
    # i32[N, R] the oracle's stage at each request (rollout/oracle.py; 0: ended; -1: not
    # recorded, e.g. an annotation without stage predicates or records made before it).
    # With pointer "oracle" it equals `stage`. Never an input of the policy.
    true_stage: np.ndarray | None = None
    true_advance_steps: np.ndarray | None = None  # i32[N, K_MAX - 1] the oracle's, -1 padded
    pointer: str = "learned"  # the pointer that conditioned the interfaces: learned | oracle
    # bool[N, G] each goal term held after some executed control step (the order and padding
    # of `goal_terms`); None (records made before it) becomes bool[N, 0]: not recorded.
    goal_terms_ever: np.ndarray | None = None

    def __post_init__(self):
        if self.goal_terms is None:
            object.__setattr__(self, "goal_terms", np.ones((len(self), 0), bool))
        if self.goal_terms_ever is None:
            object.__setattr__(self, "goal_terms_ever", np.ones((len(self), 0), bool))
        if self.true_stage is None:
            object.__setattr__(self, "true_stage", np.full(np.shape(self.stage), -1, np.int32))
        if self.true_advance_steps is None:
            object.__setattr__(self, "true_advance_steps",
                               np.full(np.shape(self.advance_steps), -1, np.int32))
        object.__setattr__(self, "pointer", str(self.pointer))  # records.npz: a 0-d array

    def __len__(self) -> int:
        return int(self.task_id.shape[0])

    def advances(self, i: int) -> list[int]:
        return [int(s) for s in self.advance_steps[i] if s >= 0]

    def select(self, idx) -> "EpisodeRecords":
        idx = np.asarray(idx)
        arrays = {f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray)}
        return dataclasses.replace(self, **arrays)


def episode_plan(tasks: Sequence[int], episodes) -> tuple[np.ndarray, np.ndarray]:
    """The flat, sorted list of (task_id, episode) pairs of a run.

    `episodes` is a count per task (0..n-1) or an explicit sequence of episode indices."""
    tasks = sorted({_check_task(t) for t in tasks})
    if not tasks:
        raise InputError("evaluate: no tasks given")
    if isinstance(episodes, (int, np.integer)):
        if episodes < 1:
            raise InputError(f"evaluate: episodes must be >= 1, got {episodes}")
        eps = list(range(int(episodes)))
    else:
        eps = sorted({int(e) for e in episodes})
        if not eps or eps[0] < 0:
            raise InputError(f"evaluate: episode indices must be >= 0 and non-empty, got {episodes}")
    if eps[-1] >= EPISODE_STRIDE:
        raise InputError(f"evaluate: at most {EPISODE_STRIDE} episodes per task, got index {eps[-1]}")
    t = np.repeat(np.asarray(tasks, np.int32), len(eps))
    e = np.tile(np.asarray(eps, np.int32), len(tasks))
    return t, e


def episode_keys(rollout_seed: int, task_ids, episodes):
    """Per-episode keys fold_in(key(seed), task_id * EPISODE_STRIDE + episode)."""
    base = jax.random.key(int(rollout_seed))
    idx = jnp.asarray(np.asarray(task_ids, np.int64) * EPISODE_STRIDE + np.asarray(episodes),
                      jnp.int32)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(idx)


def _check_task(t) -> int:
    try:
        t = int(t)
    except (TypeError, ValueError):
        raise UnknownTaskError(f"task id {t!r} is not an integer 0..{NUM_TASKS - 1}") from None
    if not 0 <= t < NUM_TASKS:
        raise UnknownTaskError(f"task id {t} is not one of LIBERO-10's tasks 0..{NUM_TASKS - 1}")
    return t


# ----------------------------------------------------------------------------- the agent


def binarize_gripper(actions):
    """Env-ready actions: translation/rotation clipped to [-1, 1], gripper -1 (open) unless
    the policy's value is > 0 (close), as LIBERO evaluators binarise by sign."""
    arm = jnp.clip(actions[..., :6], -1.0, 1.0)
    grip = jnp.where(actions[..., 6:7] > 0, 1.0, -1.0)
    return jnp.concatenate([arm, grip], axis=-1).astype(jnp.float32)


def make_agent(cfg, agent: AgentArrays, views: Views = Views()) -> loop.AgentFns:
    """Per-env policy and progress functions (over one `sim.Observation`) of an Agent: the VLA
    and the progress model, each shown its own view of the cameras (`views`).

    The agent's fields are traced values (the caller passes them through jit). The policy sees
    the pointer only through `interfaces.policy_inputs`; the progress estimate is never an
    input.
    """
    mcfg, stride, k_max = cfg.model, cfg.rollout.action_stride, cfg.data.k_max
    prompts, norm_stats = agent.prompts, agent.norm_stats

    def _one(obs, task_id, crop):
        images = augment.eval_view(obs.images[None], crop)  # (1, C, H, W, 3)
        state8 = norm_stats.normalize_state(obs.state[None].astype(jnp.float32))
        return images, state8, jnp.asarray(task_id, jnp.int32)[None]

    def act(obs, task_id, k, key):
        images, state8, pid = _one(obs, task_id, views.policy_crop)
        tokens, state64 = interfaces.policy_inputs(agent.interface_code, prompts, prompt_id=pid,
                                                   k=jnp.asarray(k)[None], state8=state8,
                                                   k_max=k_max, max_state_dim=mcfg.max_state_dim)
        chunk = policy.sample_actions(agent.policy_params, mcfg, images, tokens, state64, key[None])
        actions = norm_stats.denormalize_action(chunk[0, :stride])  # (stride, 7)
        return binarize_gripper(actions)

    def progress_fn(obs, task_id, k):
        images, state8, pid = _one(obs, task_id, views.progress_crop)
        tokens, state64 = interfaces.progress_inputs(prompts, pid, jnp.asarray(k)[None], state8,
                                                     mcfg.max_state_dim)
        return progress.predict(agent.progress_params, mcfg, images, tokens, state64)[0]

    return loop.AgentFns(act=act, progress=progress_fn)


def make_env(scene, cfg, oracle_set: str | None = None) -> loop.EnvFns:
    """The MJX env's loop functions; with `oracle_set` (an annotation set with stage
    predicates, `rollout.oracle.STAGE_CONDITIONS`) also the oracle's `stage_holds`."""
    stage_holds = None
    if oracle_set is not None:
        kind, arg = oracle.condition_table(oracle_set)

        def stage_holds(state, task_id, k, goal_terms):
            return oracle.stage_holds(kind, arg, task_id, k, goal_terms,
                                      sim.privileged(scene, state))

    return loop.EnvFns(
        reset=lambda task_id, init: sim.reset(scene, task_id, init),
        step=lambda state, action: sim.step(scene, state, action),
        observe=lambda state: sim.observe(scene, state, cfg.camera),
        success=lambda state: sim.success(scene, state)["success"],
        goal_terms=lambda state: _goal_vector(sim.success(scene, state)),
        stage_holds=stage_holds,
    )


def oracle_set_for(cfg, prompts, task_ids) -> str | None:
    """Host: the annotation set whose stage predicates give the true stage, or None.

    The set is `data.annotations`; its stage counts must match the prompt table's for the
    evaluated tasks (a user's annotation file may split tasks differently: then there is no
    oracle). `rollout.pointer = "oracle"` without one is a ConfigError."""
    name = getattr(cfg.data, "annotations", None)
    why = None
    if name not in oracle.STAGE_CONDITIONS:
        why = f"annotation set {name!r} has no stage predicates ({', '.join(oracle.STAGE_CONDITIONS)} do)"
    else:
        want = ANNOTATION_SETS[name].stages_per_task
        num = np.asarray(prompts.num_stages)
        bad = [int(t) for t in np.unique(task_ids) if int(num[t]) != want[int(t)]]
        if bad:
            why = (f"the prompt table's stage counts differ from annotation set {name!r}'s for "
                   f"tasks {bad} (a user's annotation file?)")
    if why is None:
        return name
    if cfg.rollout.pointer == "oracle":
        raise ConfigError(f"rollout.pointer='oracle': {why}")
    return None


def _goal_vector(terms: dict):
    """bool[MAX_TERMS] of `sim.success`'s traced-task form (goal_0.., padded with True)."""
    names = [f"goal_{k}" for k in range(MAX_TERMS)]
    if not all(n in terms for n in names):  # a concrete task id: run under jit / vmap
        raise ConfigError(f"rollout needs sim.success with a traced task id (goal_0..goal_"
                          f"{MAX_TERMS - 1}); got terms {sorted(terms)}")
    return jnp.stack([terms[n] for n in names])


# ----------------------------------------------------------------------------- batches

_JIT_CACHE: dict = {}


def _batch_fn(scene, cfg, spec: loop.LoopSpec, mesh, members: bool = False,
              oracle_set: str | None = None, views: Views = Views()):
    """The one jit'd entry point, cached per (scene, sim/camera/model config, spec, mesh,
    members, oracle set): what the traced program closes over. The scene is a key by identity
    (`sim.scene.Scene` is frozen, so the program built on it stays valid). Its arguments are
    (AgentArrays, task_ids, inits, keys). With `members` the agent's policy params and
    interface code carry a leading member axis (`MEMBER_AXES`) and the results come back env-major,
    [B, M, ...], so that the env axis stays the sharded one and the host driver cuts batches
    along it as before."""
    key = (scene, cfg.sim, cfg.camera, cfg.model, cfg.data.k_max, cfg.rollout.action_stride,
           spec, None if mesh is None else tuple(d.id for d in mesh.devices.flat), members,
           oracle_set, tuple(views))
    hit = _JIT_CACHE.get(key)
    if hit is not None:
        return hit

    def run(agent: AgentArrays, task_ids, inits, keys):
        return loop.run_batch(make_env(scene, cfg, oracle_set), make_agent(cfg, agent, views), spec,
                              agent.prompts.num_stages, task_ids, inits, keys)

    if members:
        run = _over_members(run)
    fn = jax.jit(shard_batch(run, mesh, n_consts=1))
    _JIT_CACHE[key] = fn
    return fn


def _over_members(run):
    """`run(agent, task_ids, inits, keys)` vmapped over a leading member axis of the agent's
    policy params and interface code (`MEMBER_AXES`), with the results moved to env-major
    [B, M, ...]."""
    many = jax.vmap(run, in_axes=(MEMBER_AXES, None, None, None))

    def wrapped(*args):
        out = many(*args)
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), out)

    return wrapped


def shard_batch(fn, mesh, n_consts: int):
    """`fn(*consts, *batch)` split along the env axis over `mesh` with `shard_map`: each
    device runs the same per-device program on its slice (consts replicated), so with fixed
    lanes the records are bitwise those of one device. Identity when mesh is None."""
    if mesh is None:
        return fn
    rep, env = PartitionSpec(), PartitionSpec("env")

    def wrapped(*args):
        specs = (rep,) * n_consts + (env,) * (len(args) - n_consts)
        return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=env,
                             check_vma=False)(*args)

    return wrapped


def _mesh(devices):
    if devices is None:
        return None
    devices = select_devices(devices) if isinstance(devices, int) else list(devices)
    return None if len(devices) == 1 else Mesh(np.asarray(devices), ("env",))


def _init_rows(scene, task_ids, init_idx):
    per_task = {}
    for t in sorted(set(task_ids.tolist())):
        states = sim.libero_init_states(scene, int(t))
        n = jax.tree_util.tree_leaves(states)[0].shape[0]
        if n < NUM_INIT_STATES:
            raise InputError(f"task {t}: sim.libero_init_states gave {n} states, expected "
                             f"{NUM_INIT_STATES}")
        per_task[t] = jax.tree_util.tree_map(np.asarray, states)
    rows = [jax.tree_util.tree_map(lambda a: a[i], per_task[int(t)])
            for t, i in zip(task_ids, init_idx)]
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *rows)


def _interface_codes(agent, where: str) -> np.ndarray:
    """Host: `agent` checked (M interface names, policy params with a leading axis of M);
    its interfaces' codes, i32[M]."""
    if not isinstance(agent, Agent):
        raise InputError(f"{where}: pass the evaluated checkpoints as a rollout.evaluation.Agent("
                         f"policy_params, progress_params, interface, prompts, norm_stats), got "
                         f"{type(agent).__name__}")
    if isinstance(agent.interface, str) or np.ndim(agent.interface) != 1:
        raise InputError(f"{where}: Agent.interface must be a sequence of M interface names "
                         f"(one per stacked checkpoint; one checkpoint: [name]), got "
                         f"{agent.interface!r}")
    names = list(agent.interface)
    bad = [n for n in names if not isinstance(n, str)]
    if bad:
        raise InputError(f"{where}: Agent.interface takes interface names "
                         f"({', '.join(interface_registry.names())}), got {bad[0]!r}")
    lead = {np.shape(x)[0] if np.ndim(x) else None
            for x in jax.tree_util.tree_leaves(agent.policy_params)}
    if not names or lead != {len(names)}:
        raise InputError(f"{where}: {len(names)} interface(s) but policy params with leading "
                         f"axes {sorted(map(str, lead))}; stack one checkpoint per interface "
                         "(stack_params)")
    return np.asarray([interface_code(n) for n in names], np.int32)


def run_episodes(scene, agent: Agent, cfg, task_ids, episodes, *, n_envs=None, devices=None,
                 record_frames=False, log=None, label="", inits=None):
    """Run explicit (task_ids[i], episodes[i]) pairs of the agent's M checkpoints; returns
    ([EpisodeResult as numpy] per member, wall s).

    The episodes, their keys and init states, the progress params, prompts and norm stats are
    shared by the members; a batch holds `n_envs` episodes of the list for every member
    (M x n_envs envs). M = 1 runs without the member axis (module doc). Used by `evaluate`
    and by the video pass (`record_frames=True`). inits: an InitState with one row per pair
    (e.g. the demos' sampled training states) instead of LIBERO's state episodes[i] mod 50;
    the episode key is unchanged."""
    codes = _interface_codes(agent, "run_episodes")
    m = len(codes)
    task_ids = np.asarray(task_ids, np.int32)
    episodes = np.asarray(episodes, np.int32)
    mesh = _mesh(devices)
    spec = loop.LoopSpec.from_config(cfg, record_frames=record_frames)
    fn = _batch_fn(scene, cfg, spec, mesh, members=m > 1,
                   oracle_set=oracle_set_for(cfg, agent.prompts, task_ids), views=agent.views)
    if inits is None:
        inits = _init_rows(scene, task_ids, episodes % NUM_INIT_STATES)
    else:
        rows = {np.shape(a)[0] if np.ndim(a) else None for a in jax.tree_util.tree_leaves(inits)}
        if rows != {len(task_ids)}:
            raise InputError(f"run_episodes: inits must have one row per episode "
                             f"({len(task_ids)}), got leading axes {sorted(map(str, rows))}")
        inits = jax.tree_util.tree_map(np.asarray, inits)
    keys = episode_keys(cfg.rollout.rollout_seed, task_ids, episodes)  # the same for every member
    if m > 1:
        arrays = agent_arrays(agent, jnp.asarray(codes))
    else:  # the group of one, without the member axis
        one = jax.tree_util.tree_map(lambda x: x[0], agent.policy_params)
        arrays = agent_arrays(agent._replace(policy_params=one), jnp.int32(codes[0]))
    res, wall = drive(fn, (arrays,), task_ids, inits, keys,
                      n_envs=int(n_envs or cfg.rollout.n_envs), lanes=spec.lanes, mesh=mesh,
                      log=log, label=label, members=m)
    if m == 1:
        return [res], wall
    return [jax.tree_util.tree_map(lambda a: a[:, j], res) for j in range(m)], wall


def stack_params(params_list):
    """Checkpoints' params (same tree) stacked on a new leading member axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params_list)


def drive(fn, consts, task_ids, inits, keys, *, n_envs: int, lanes: int = 0, mesh=None, log=None,
          label="", members: int = 1):
    """Host driver: cut the flat episode list into batches of `n_envs` (rounded up to whole
    groups of `lanes` on every device; the last batch padded with
    its final episode, dropped again here), shard each batch along `mesh` (if any), dispatch
    batch b+1 before reading batch b, print progress lines. `fn(*consts, task_ids, inits,
    keys)` is the jitted batch function. With `members` > 1 its results are env-major
    [B, members, ...] and the progress lines count every member's episodes. Returns (results
    as numpy, wall seconds)."""
    n = len(task_ids)
    if n_envs < 1:
        raise ConfigError(f"rollout.n_envs must be >= 1, got {n_envs}")
    shard = None
    unit = max(1, lanes) * (mesh.size if mesh is not None else 1)
    n_envs = -(-n_envs // unit) * unit  # whole lane groups on every device
    if mesh is not None:
        shard = NamedSharding(mesh, PartitionSpec("env"))
        consts = jax.device_put(consts, NamedSharding(mesh, PartitionSpec()))

    def batch_inputs(lo):
        idx = np.minimum(np.arange(lo, lo + n_envs), n - 1)
        args = (jnp.asarray(np.asarray(task_ids)[idx]),
                jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], inits), keys[idx])
        return jax.device_put(args, shard) if shard is not None else args

    outs, t0 = [], time.perf_counter()
    starts = list(range(0, n, n_envs))
    pending = fn(*consts, *batch_inputs(starts[0]))
    done = succ = 0
    for b, lo in enumerate(starts):
        nxt = fn(*consts, *batch_inputs(starts[b + 1])) if b + 1 < len(starts) else None
        m = min(n_envs, n - lo)
        res = jax.tree_util.tree_map(lambda a: np.asarray(a)[:m], pending)
        outs.append(res)
        done += m * members
        succ += int(res.success.sum())  # over all members
        el = time.perf_counter() - t0
        if b == 0:  # the first batch carries the compile: rate and ETA start after it
            first_done, first_el = done, el
        if log is not None:
            if done > first_done and el > first_el:
                rate = (done - first_done) / (el - first_el)
                speed = f"{rate:.2f} ep/s, ETA {fmt_seconds((n * members - done) / rate)}"
            else:
                speed = f"first batch (incl. compile) {fmt_seconds(el)}"
            log(f"[eval{(' ' + label) if label else ''}] {done}/{n * members} episodes | {speed} | "
                f"{fmt_seconds(el)} elapsed | success {succ}/{done}")
        pending = nxt
    result = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
    return result, time.perf_counter() - t0


def evaluate(scene, agent: Agent, cfg, tasks=None, episodes=None, *, n_envs=None, devices=None,
             log=None, label="") -> list[EpisodeRecords]:
    """Closed-loop evaluation of the agent's M checkpoints on tasks x episodes -> one
    EpisodeRecords per member, in order (host numpy, sorted).

    agent: an `Agent` whose policy_params are the members' params stacked on a leading axis
    (`stack_params`; one checkpoint: a stack of one) and whose interface is M names (member j
    runs checkpoint j with interface[j]); the rest is shared by all members (same episodes,
    init states and keys). M > 1 is one program (module doc).
    tasks: task ids (default cfg.rollout.tasks); episodes: count per task (default
    cfg.rollout.episodes_per_task) or explicit indices;
    n_envs: episodes per member in a batch (default cfg.rollout.n_envs; results do not depend
    on it), so a batch steps M x n_envs envs;
    devices: None (default device), an int N (the first N of jax.devices()) or a device list;
    log: callable for progress lines (e.g. print).
    """
    tasks = cfg.rollout.tasks if tasks is None else tasks
    episodes = cfg.rollout.episodes_per_task if episodes is None else episodes
    codes = [int(c) for c in _interface_codes(agent, "evaluate")]
    task_ids, eps = episode_plan(tasks, episodes)
    _check_prompts(agent.prompts, task_ids)
    default = interface_registry.names()[codes[0]] if len(codes) == 1 else f"x{len(codes)}"
    res, _ = run_episodes(scene, agent, cfg, task_ids, eps, n_envs=n_envs, devices=devices,
                          log=log, label=label or default)
    return [_records(task_ids, eps, r, c, cfg) for r, c in zip(res, codes)]


def _records(task_ids, eps, res, code: int, cfg) -> EpisodeRecords:
    return EpisodeRecords(
        task_id=task_ids, episode=eps, init_state=eps % NUM_INIT_STATES,
        success=res.success.astype(bool), steps=res.steps.astype(np.int32),
        final_stage=res.final_stage.astype(np.int32), num_stages=res.num_stages.astype(np.int32),
        advance_steps=res.advance_steps.astype(np.int32), progress=res.progress,
        stage=res.stage.astype(np.int32), interface=code,
        rollout_seed=int(cfg.rollout.rollout_seed), goal_terms=res.goal_terms.astype(bool),
        goal_terms_ever=res.goal_terms_ever.astype(bool),
        true_stage=res.true_stage.astype(np.int32),
        true_advance_steps=res.true_advance_steps.astype(np.int32),
        pointer=cfg.rollout.pointer)


def _check_prompts(prompts, task_ids):
    num = np.asarray(prompts.num_stages)
    if num.ndim != 1 or num.shape[0] <= int(task_ids.max()):
        raise InputError(f"prompts.num_stages has shape {num.shape}; the prompt table must have "
                         f"one row per LIBERO-10 task (prompt_id == task_id at evaluation)")
    bad = [int(t) for t in np.unique(task_ids) if not 1 <= num[t] <= K_MAX]
    if bad:
        raise InputError(f"prompts.num_stages must be in 1..{K_MAX} for evaluated tasks; bad tasks {bad}")
