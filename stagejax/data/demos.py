"""Scripted demonstrations: expert + env + cameras in one jit'd, batched scan per chunk.

`generate_demos(cfg, demos_dir)` writes, into `demos_dir` (the runner's `OUT/demos/`):
  task{N}.npz     uint8 images (T_total, C, H, W, 3), state (T, 8), action (T, 7), stage (T,)
                  (the expert's *fine* stage index, one-based, `stages.STAGE_PHRASES`, so
                  any annotation set can be derived from the file), episode_start,
                  episode_length, init_index (which sampled init state made each demo)
  manifest.json   config hash, versions, per-task counts, lengths, discards, timings
  summary.json    per task: task_id, task, expert_success_sampled, expert_success_libero_init,
                  mean_length, discarded
  annotations.json (the set `data.annotations` names, mapped from the fine stages),
  norm_stats.json (first `demos_per_task` demos of every task),
  videos/task{N}.mp4 (first demo, active stage phrase of that set overlaid)
and prints a table. Tasks whose file and manifest entry exist (same config hash) are skipped,
so a killed run resumes per task.

One compiled program serves every task and round: the batch (fixed size) holds sampled
training init states and LIBERO's fixed states side by side, with a traced task id. Time runs
in compiled chunks of `CHUNK` control steps; the host stops as soon as every env's expert is
done (success and the final retract), so short tasks do not pay for 505 steps.
Per-episode keys are `fold_in(task_key, index)`, so a demo never depends on the batch size.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax import config as config_mod
from stagejax import corpus_registry
from stagejax import sim as sim_lib
from stagejax._host import atomic_writer, fmt_seconds, library_versions, read_json
from stagejax._optional import available
from stagejax.data import annotations as ann_lib
from stagejax.data import experts as experts_lib
from stagejax.data.dataset import NormStats, atomic_write_data_json
# the experts' one control-step body, shared with `experts.rollout_fn`
from stagejax.data.experts.rollout import expert_params, expert_start, expert_step
from stagejax.data.stages import ANNOTATION_SETS, STAGE_PHRASES, annotation_set
from stagejax.errors import ConfigError, InputError, StagejaxError
from stagejax.sim import video as sim_video
from stagejax.task_registry import NUM_TASKS

CHUNK = 32  # control steps per compiled scan; the host checks for completion between chunks
# /2: LIBERO's region boxes (site rotation) and its success rule for keeping a demo
FORMAT = "stagejax-demos/2"
LIBERO_KEY_OFFSET = 1 << 20  # expert-variety keys of the LIBERO-state evaluation episodes


class Frame(NamedTuple):
    """What one control step records for one env."""

    images: jax.Array  # u8[C, H, W, 3]
    state: jax.Array  # f32[8]
    action: jax.Array  # f32[7]
    stage: jax.Array  # i32, canonical stage index of the expert's phase
    done: jax.Array  # bool, expert finished (after this step)
    success: jax.Array  # bool, env success after this step


@dataclass
class TaskRun:
    """Host result of one task: kept demos and the success counts."""

    task_id: int
    images: list  # per demo u8[T, C, H, W, 3]
    state: list
    action: list
    stage: list
    init_index: list
    attempted: int  # sampled episodes run until the last kept demo
    discarded: int  # of those, not kept (failed, too long, or bad stage sequence)
    success_sampled: float
    success_libero: float
    n_eval: int
    seconds: float


def demo_key(cfg) -> jax.Array:
    return jax.random.key(cfg.data.demo_seed)


def batch_size(cfg) -> int:
    """Envs per compiled batch: the demos plus the LIBERO-state evaluation, side by side."""
    return max(cfg.data.demos_generated, cfg.data.expert_eval_episodes) + cfg.data.expert_eval_episodes


def demo_config_hash(cfg) -> str:
    parts = {s: config_mod.config_hash(getattr(cfg, s)) for s in ("sim", "camera", "data")}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:12]


def versions() -> dict:
    """The manifests' record: `stagejax._host.library_versions()` plus the JAX backend."""
    return {**library_versions(), "backend": jax.default_backend()}


# ----------------------------------------------------------------------------- the recorder


class Recorder:
    """Compiled reset / chunk functions over a fixed batch of envs (one compile, all tasks)."""

    def __init__(self, cfg, scene=None, plans=None, render: bool = True, sim=None, experts=None):
        sim = sim_lib if sim is None else sim
        experts = experts_lib if experts is None else experts
        self.cfg, self.sim, self.experts = cfg, sim, experts
        self._expert_start, self._expert_step = expert_start, expert_step
        self._expert_params = expert_params(cfg.data)  # pace and swap_prob
        self.scene = scene if scene is not None else sim.build_scene(cfg.sim)
        self.plans = plans if plans is not None else experts.build_plans(self.scene)
        self.render = render
        self._start = jax.jit(self._start_impl)
        self._chunk = jax.jit(self._chunk_impl)

    # per env ------------------------------------------------------------------------
    def _start_one(self, task_id, init, key):
        return self._expert_start(self.sim, self.scene, self.plans, task_id, init, key,
                                  params=self._expert_params, init_fn=self.experts.init)

    def _step_one(self, task_id, carry):
        sim = self.sim
        if self.render:
            obs = sim.observe(self.scene, carry.env, self.cfg.camera)
            images, state8 = obs.images, obs.state
        else:
            state8 = sim.robot_state(self.scene, carry.env)
            res = self.cfg.camera.resolution
            images = jnp.zeros((len(self.cfg.camera.cameras), res, res, 3), jnp.uint8)
        carry, step = self._expert_step(sim, self.scene, self.plans, task_id, carry, state8,
                                        act_fn=self.experts.act)
        frame = Frame(images=images, state=jnp.asarray(state8, jnp.float32),
                      action=jnp.asarray(step.action, jnp.float32), stage=jnp.asarray(step.stage, jnp.int32),
                      done=jnp.asarray(step.done, bool), success=jnp.asarray(step.success, bool))
        return carry, frame

    # batched, jit'd ------------------------------------------------------------------
    def _start_impl(self, task_ids, inits, keys):
        return jax.vmap(self._start_one)(task_ids, inits, keys)

    def _chunk_impl(self, task_ids, carry):
        def body(c, _):
            return jax.vmap(self._step_one)(task_ids, c)

        return jax.lax.scan(body, carry, None, length=CHUNK)

    def run(self, task_ids: np.ndarray, inits, keys, max_steps: int, log=None) -> dict:
        """Run a batch until every expert is done or `max_steps`; host arrays (B, T, ...)."""
        carry = self._start(jnp.asarray(task_ids, jnp.int32), inits, keys)
        chunks, t0 = [], time.perf_counter()
        n_chunks = -(-max_steps // CHUNK)
        tid = jnp.asarray(task_ids, jnp.int32)
        for c in range(n_chunks):
            carry, frames = self._chunk(tid, carry)
            frames = jax.device_get(frames)  # (CHUNK, B, ...)
            chunks.append(frames)
            done = np.concatenate([f.done for f in chunks]).any(0)
            if log is not None and (c % 4 == 3 or done.all() or c == n_chunks - 1):
                steps = (c + 1) * CHUNK
                rate = steps * len(task_ids) / (time.perf_counter() - t0)
                log(steps, int(done.sum()), rate)
            if done.all():
                break
        out = {name: np.swapaxes(np.concatenate([getattr(f, name) for f in chunks]), 0, 1)
               for name in Frame._fields}
        return {k: v[:, :max_steps] for k, v in out.items()}


def episode_outcomes(done: np.ndarray, success: np.ndarray, max_steps: int):
    """(keep bool[B], length i[B], solved bool[B]). A demo ends at the first step its expert is
    done (after the retract) and is kept if the goal held at some step up to then: LIBERO ends
    an episode as a success at the first step the goal holds, and some goals hold only in
    passing (task 5's book is inside LIBERO's box while it is lowered, not at rest). `solved`
    is LIBERO's success (the goal holds at some step within `max_steps`), used for the rates."""
    done, success = done[:, :max_steps], success[:, :max_steps]
    any_done = done.any(1)
    first = np.where(any_done, done.argmax(1), done.shape[1] - 1)
    upto = np.arange(success.shape[1])[None, :] <= first[:, None]
    keep = any_done & (success & upto).any(1)
    return keep, first + 1, success.any(1)


def stage_sequence_ok(stage: np.ndarray, task_id: int) -> bool:
    """Each of the task's fine stages appears, as one contiguous run, and, for a study task,
    so does every stage of every annotation set (checked for all sets, so which demos are
    kept never depends on the set selected). A corpus sub-task (id >= NUM_TASKS,
    `corpus_registry.TASK_TABLE`) has fine stages only."""
    study = 0 <= task_id < NUM_TASKS
    labels = (STAGE_PHRASES[task_id] if study else
              tuple(s.phrase for s in corpus_registry.TASK_TABLE[task_id].fine_stages))
    try:
        spans = ann_lib.spans_from_sequence(stage, labels)
        for stage_set in ANNOTATION_SETS.values() if study else ():
            ann_lib.spans_from_sequence(stage_set.stage_sequence(task_id, stage),
                                        stage_set.phrases[task_id])
    except StagejaxError:
        return False
    return sorted(s.canonical_index for s in spans) == list(range(1, len(labels) + 1))


# ----------------------------------------------------------------------------- per task


def _task_key(base_key, task_id: int):
    return jax.random.fold_in(base_key, task_id)


def _expert_keys(task_key, indices):
    """Expert-variety key per global episode index."""
    base = jax.random.fold_in(task_key, 1)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))


def init_key(task_key):
    return jax.random.fold_in(task_key, 0)


def sampled_inits(sim, scene, task_key, task_id: int, start: int, stop: int):
    """Sampled init states of global episodes start..stop-1. `sample_init_states` draws row i
    from fold_in(key, i), so a row depends only on its index, never on how many are drawn."""
    states = sim.sample_init_states(scene, init_key(task_key), task_id, stop)
    return jax.tree.map(lambda a: a[start:stop], states)


def _take(tree, idx):
    return jax.tree.map(lambda a: a[np.asarray(idx)], tree)


def _concat(*trees):
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


@dataclass
class _TaskTally:
    """Host bookkeeping of one task across rounds."""

    task_id: int
    key: jax.Array
    kept: dict
    sampled_ok: list  # per sampled episode, in index order
    n_sampled: int = 0
    libero_ok: np.ndarray | None = None
    discarded: int = 0
    solved_all: int = 0
    seconds: float = 0.0

    def needs(self, n_keep: int, n_eval: int) -> bool:
        return len(self.kept["state"]) < n_keep or self.n_sampled < n_eval


def run_tasks(rec: Recorder, task_ids, n_keep: int, n_eval: int, base_key, *,
              libero_eval: bool = True, max_rounds: int = 4, log=print, label: str = "demos",
              slots_per_task: int | None = None, batch: int | None = None) -> list[TaskRun]:
    """Record `n_keep` successful demos per task from sampled init states (regenerating
    failures), and measure expert success on the first `n_eval` sampled and LIBERO states.

    All tasks step side by side in one batch of `len(task_ids) * batch_size(cfg)` envs (the
    scene's task id is traced), so ten tasks cost about one task's wall time on a GPU. Later
    rounds share the same slots among the tasks that still need demos, so the batch shape and
    its compile never change. Episode i of a task always has the same init state and expert
    key, and demos are kept in index order, so the kept demos are the first `n_keep` successes
    whatever the batch size. slots_per_task: envs per task (default `batch_size(cfg)`);
    batch: the batch's envs in all (instead), shared among the tasks (a round with more
    tasks than envs runs the first ones)."""
    cfg = rec.cfg
    B = slots_per_task or batch_size(cfg)
    slots = batch or B * len(task_ids)
    max_steps = cfg.data.max_demo_steps
    t0 = time.perf_counter()
    tallies = [_TaskTally(int(t), _task_key(base_key, int(t)),
                          {"images": [], "state": [], "action": [], "stage": [], "init_index": []},
                          []) for t in task_ids]
    lib_states = {t.task_id: rec.sim.libero_init_states(rec.scene, t.task_id)
                  for t in tallies} if libero_eval else {}
    n_lib = {t: min(n_eval, jax.tree.leaves(s)[0].shape[0]) for t, s in lib_states.items()}

    for rnd in range(max_rounds):
        active = [t for t in tallies if t.needs(n_keep, n_eval) or (libero_eval and t.libero_ok is None)]
        if not active:
            break
        active = active[:slots]
        share = [slots // len(active) + (j < slots % len(active)) for j in range(len(active))]
        parts, plan = [], []  # plan: (tally, first sampled index, n sampled, n libero)
        for t, n_slots in zip(active, share):
            need_lib = libero_eval and t.libero_ok is None
            nl = n_lib[t.task_id] if need_lib else 0
            n_new = n_slots - nl
            idx = np.arange(t.n_sampled, t.n_sampled + n_new)
            k_exp = _expert_keys(t.key, idx)
            inits = sampled_inits(rec.sim, rec.scene, t.key, t.task_id, t.n_sampled, t.n_sampled + n_new)
            if nl:
                k_exp = jnp.concatenate([k_exp, _expert_keys(t.key, LIBERO_KEY_OFFSET + np.arange(nl))])
                inits = _concat(inits, _take(lib_states[t.task_id], np.arange(nl)))
            parts.append((np.full(n_slots, t.task_id), inits, k_exp))
            plan.append((t, n_new, nl))
        tids = np.concatenate([p[0] for p in parts])
        inits = _concat(*[p[1] for p in parts])
        keys = jnp.concatenate([p[2] for p in parts])
        names = ",".join(str(t.task_id) for t in active)

        def progress(steps, n_done, rate, rnd=rnd, names=names):
            log(f"[{label}] tasks {names} round {rnd}: step {min(steps, max_steps)}/{max_steps}, "
                f"{n_done}/{len(tids)} experts done, {rate:.0f} env-steps/s")

        out = rec.run(tids, inits, keys, max_steps, log=progress)
        ok, length, solved = episode_outcomes(out["done"], out["success"], max_steps)
        lo = 0
        for t, n_new, nl in plan:
            sl = slice(lo, lo + n_new)
            if nl:
                t.libero_ok = solved[lo + n_new: lo + n_new + nl]
            for j in range(lo, lo + n_new):
                t.sampled_ok.append(bool(solved[j]))
                if len(t.kept["state"]) >= n_keep:
                    continue
                n = int(length[j])
                if ok[j] and stage_sequence_ok(out["stage"][j, :n], t.task_id):
                    for name in ("images", "state", "action", "stage"):
                        t.kept[name].append(out[name][j, :n])
                    t.kept["init_index"].append(t.n_sampled + j - lo)
                else:
                    t.discarded += 1
            t.n_sampled += n_new
            t.solved_all += int(solved[sl].sum())
            t.seconds = time.perf_counter() - t0
            log(f"[{label}] task {t.task_id} round {rnd}: {int(ok[sl].sum())}/{n_new} sampled "
                f"episodes kept-able, {int(solved[sl].sum())} solved (LIBERO); "
                f"{len(t.kept['state'])}/{n_keep} demos kept"
                + (f"; LIBERO states {int(t.libero_ok.sum())}/{len(t.libero_ok)} solved" if nl else ""))
            lo += n_new + nl

    runs = []
    for t in tallies:
        if len(t.kept["state"]) < n_keep:
            raise StagejaxError(
                f"[{label}] task {t.task_id}: only {len(t.kept['state'])} of {n_keep} demos "
                f"succeeded after {t.n_sampled} attempts ({max_rounds} rounds; {t.solved_all} "
                f"reached the goal at some step); raise data.max_attempts or fix the expert")
        n_ev = min(n_eval, len(t.sampled_ok))
        runs.append(TaskRun(
            task_id=t.task_id, **t.kept, attempted=len(t.kept["state"]) + t.discarded,
            discarded=t.discarded,
            success_sampled=float(np.mean(t.sampled_ok[:n_ev])) if n_ev else float("nan"),
            success_libero=(float(np.mean(t.libero_ok)) if t.libero_ok is not None
                            and len(t.libero_ok) else float("nan")),
            n_eval=n_ev, seconds=t.seconds))
    return runs


# ----------------------------------------------------------------------------- files


def atomic_savez(path: str, compress: bool = True, **arrays) -> None:
    with atomic_writer(path, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)


def task_arrays(run: TaskRun) -> dict[str, np.ndarray]:
    lengths = np.array([len(s) for s in run.state], np.int64)
    return dict(
        images=np.concatenate(run.images).astype(np.uint8),
        state=np.concatenate(run.state).astype(np.float32),
        action=np.concatenate(run.action).astype(np.float32),
        stage=np.concatenate(run.stage).astype(np.int32),
        episode_start=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        episode_length=lengths,
        init_index=np.asarray(run.init_index, np.int64),
        task_id=np.int32(run.task_id),
    )


def task_language(task_id: int, sim=None) -> str:
    return (sim_lib if sim is None else sim).TASKS[task_id].language


def write_video(path: str, task_id: int, images: np.ndarray, stage: np.ndarray, fps: float,
                task: str = "", phrases=None) -> str:
    """First demo of a task as mp4 (via sim.video): both cameras, active stage phrase overlaid.

    `stage` indexes `phrases` (one-based; default the fine phrases `STAGE_PHRASES[task_id]`)."""
    phrases = STAGE_PHRASES[task_id] if phrases is None else phrases
    lines = [f"{int(k)}/{len(phrases)} {phrases[int(k) - 1]}" for k in stage]
    done = np.arange(len(stage)) == len(stage) - 1  # a kept demo has succeeded by its last frame
    return sim_video.write_episode(path, np.asarray(images, np.uint8), task, success=done,
                               stages=lines, fps=int(round(fps)))


def print_table(summary: list[dict], log=print) -> None:
    log(f"{'id':>2}  {'task':<60} {'sampled':>8} {'libero':>7} {'mean len':>8} {'discarded':>9}")
    for r in summary:
        log(f"{r['task_id']:>2}  {r['task'][:60]:<60} {r['expert_success_sampled']:>8.2f} "
            f"{r['expert_success_libero_init']:>7.2f} {r['mean_length']:>8.1f} {r['discarded']:>9}")


# ----------------------------------------------------------------------------- entry point


def generate_demos(cfg, demos_dir, tasks=None, log=print, recorder: Recorder | None = None,
                   videos: bool = True) -> list[dict]:
    """Generate, store and summarise the demos of `tasks` (default every study task) in
    `demos_dir`."""
    demos_dir = os.fspath(demos_dir)
    annotation_set(cfg.data.annotations)  # an unknown set fails before any demo is recorded
    os.makedirs(demos_dir, exist_ok=True)
    tasks = list(range(NUM_TASKS)) if tasks is None else [int(t) for t in tasks]
    if cfg.data.demos_per_task > cfg.data.demos_generated:
        raise ConfigError(f"data.demos_per_task={cfg.data.demos_per_task} exceeds "
                          f"data.demos_generated={cfg.data.demos_generated}")
    chash = demo_config_hash(cfg)
    man_path = os.path.join(demos_dir, "manifest.json")
    try:
        manifest = read_json(man_path, InputError, default=None, kind=dict)
    except InputError as e:  # as before: an unfinished build's damaged record is started over
        log(f"[demos] {e}; starting the manifest over")  # (the demos are deterministic)
        manifest = None
    if manifest is not None and manifest.get("config_hash") != chash:
        raise ConfigError(f"{man_path} was made by another config (hash {manifest.get('config_hash')}, "
                          f"this one {chash}); use another --out or delete the folder")
    if manifest is None:
        manifest = {"format": FORMAT, "config_hash": chash,
                    "config": {s: config_mod.to_dict(getattr(cfg, s)) for s in ("sim", "camera", "data")},
                    "versions": versions(), "tasks": {}}
    todo = [t for t in tasks if not _task_complete(demos_dir, manifest, t, cfg)]
    sim_mod = recorder.sim if recorder is not None else None
    for t in tasks:
        if t not in todo:
            log(f"[demos] task {t}: complete, skipped")
    t_start = time.perf_counter()
    if todo:
        rec = recorder or Recorder(cfg)
        per = max(1, int(cfg.data.tasks_per_batch))
        for g in range(0, len(todo), per):
            group = todo[g:g + per]
            runs = run_tasks(rec, group, cfg.data.demos_generated, cfg.data.expert_eval_episodes,
                             demo_key(cfg), max_rounds=cfg.data.max_attempts, log=log)
            for run in runs:
                tid = run.task_id
                arrays = task_arrays(run)
                atomic_savez(os.path.join(demos_dir, f"task{tid}.npz"), **arrays)
                lengths = arrays["episode_length"].tolist()
                manifest["tasks"][str(tid)] = {
                    "task_id": tid, "task": task_language(tid, rec.sim), "file": f"task{tid}.npz",
                    "demos": len(lengths), "frames": int(sum(lengths)), "lengths": lengths,
                    "attempted": run.attempted, "discarded": run.discarded,
                    "expert_success_sampled": run.success_sampled,
                    "expert_success_libero_init": run.success_libero, "eval_episodes": run.n_eval,
                    "seconds": round(run.seconds, 2)}
                manifest["versions"] = versions()
                atomic_write_data_json(man_path, manifest)
                log(f"[demos] task {tid}: {len(lengths)} demos, mean length {np.mean(lengths):.0f}, "
                    f"{run.discarded} discarded, expert success {run.success_sampled:.2f} sampled / "
                    f"{run.success_libero:.2f} LIBERO")
            done, elapsed = g + len(group), time.perf_counter() - t_start
            log(f"[demos] {done}/{len(todo)} tasks in {fmt_seconds(elapsed)}, "
                f"ETA {fmt_seconds(elapsed / done * (len(todo) - done))}")
    return finalize(cfg, demos_dir, tasks, manifest, log=log, videos=videos, sim=sim_mod)


def _task_complete(demos_dir, manifest, tid, cfg) -> bool:
    entry = manifest["tasks"].get(str(tid))
    path = os.path.join(demos_dir, f"task{tid}.npz")
    return bool(entry) and os.path.exists(path) and entry.get("demos") == cfg.data.demos_generated


def finalize(cfg, demos_dir, tasks, manifest, log=print, videos: bool = True, sim=None) -> list[dict]:
    """Annotations, norm stats, videos, summary and the table from the task files."""
    fps = cfg.sim.control_hz
    stage_set = annotation_set(cfg.data.annotations)
    videos = videos and available("cv2", "demo videos")
    ann_in, states, actions, summary = {}, [], [], []
    for tid in tasks:
        with np.load(os.path.join(demos_dir, f"task{tid}.npz")) as f:
            starts, lens = f["episode_start"], f["episode_length"]
            stage, st, act = f["stage"], f["state"], f["action"]
            seqs = [stage[s:s + n] for s, n in zip(starts, lens)]
            ann_in[tid] = (task_language(tid, sim), seqs)  # fine stages; build_set maps them
            ntr = cfg.data.demos_per_task
            end = int(starts[ntr - 1] + lens[ntr - 1])
            states.append(st[:end])
            actions.append(act[:end])
            if videos:
                n0 = int(lens[0])
                write_video(os.path.join(demos_dir, "videos", f"task{tid}.mp4"), tid,
                            f["images"][:n0], stage_set.stage_sequence(tid, stage[:n0]), fps,
                            task_language(tid, sim), phrases=stage_set.phrases[tid])
        e = manifest["tasks"][str(tid)]
        summary.append({"task_id": tid, "task": e["task"],
                        "expert_success_sampled": e["expert_success_sampled"],
                        "expert_success_libero_init": e["expert_success_libero_init"],
                        "mean_length": float(np.mean(e["lengths"])), "discarded": e["discarded"]})
    ann_lib.save(os.path.join(demos_dir, "annotations.json"),
                 ann_lib.build_set(ann_in, stage_set, fps=fps, k_max=cfg.data.k_max))
    NormStats.compute(np.concatenate(states), np.concatenate(actions)).save(
        os.path.join(demos_dir, "norm_stats.json"))
    manifest["counts"] = {"tasks": len(tasks), "demos": sum(manifest["tasks"][str(t)]["demos"] for t in tasks),
                          "frames": sum(manifest["tasks"][str(t)]["frames"] for t in tasks),
                          "training_demos_per_task": cfg.data.demos_per_task}
    manifest["annotations"] = stage_set.name
    atomic_write_data_json(os.path.join(demos_dir, "manifest.json"), manifest)
    atomic_write_data_json(os.path.join(demos_dir, "summary.json"), summary)
    print_table(summary, log)
    return summary
