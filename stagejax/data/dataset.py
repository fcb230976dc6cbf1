"""Training dataset on device: normalisation, the ordinal stage value z, batch sampling.

`Dataset` holds every frame of the training demos as device arrays; `sample_batch` is a pure
gather (no host work), so sampling never becomes the bottleneck of a jit'd train step.
Frame t of a batch carries the observation at t, the action chunk a_{t:t+H} (the tail past
the episode end repeats the last action and is masked out), the stage index k, its
canonical phrase index, p_t, the task id and the prompt id.

The ninth state value z is not stored here: the model's interfaces append it to the already
normalised eight values, and it is never normalised by K_tau.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from stagejax._host import atomic_write_text, read_json
from stagejax.data import annotations as ann_lib
from stagejax.data.stages import K_MAX
from stagejax.errors import AnnotationError, InputError
from stagejax.task_registry import NUM_TASKS  # the study's task count, from its records

STATE_DIM = 8
ACTION_DIM = 7


def z_value(k, k_max: int = K_MAX):
    """z = clip(2 (k - 1) / (K_max - 1) - 1, -1, 1); k one-based. Ints -> float, arrays -> f32.

    Deliberately takes no K_tau: the value of stage k is the same in every task.
    """
    if k_max < 2:
        raise InputError(f"z_value: k_max must be >= 2, got {k_max}")
    if isinstance(k, (int, np.integer)) and not isinstance(k, bool):
        return float(min(max(2.0 * (int(k) - 1) / (k_max - 1) - 1.0, -1.0), 1.0))
    k = jnp.asarray(k, jnp.float32)
    return jnp.clip(2.0 * (k - 1.0) / (k_max - 1) - 1.0, -1.0, 1.0)


# ----------------------------------------------------------------------------- normalisation


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class NormStats:
    """Per-dim min/max of state (8) and action (7) over the training demos."""

    state_min: jax.Array
    state_max: jax.Array
    action_min: jax.Array
    action_max: jax.Array

    @staticmethod
    def compute(states: np.ndarray, actions: np.ndarray) -> "NormStats":
        states = np.asarray(states, np.float64).reshape(-1, STATE_DIM)
        actions = np.asarray(actions, np.float64).reshape(-1, ACTION_DIM)
        if len(states) == 0 or len(actions) == 0:
            raise InputError("NormStats.compute: no frames")
        f = lambda x: np.asarray(x, np.float32)  # noqa: E731
        return NormStats(f(states.min(0)), f(states.max(0)), f(actions.min(0)), f(actions.max(0)))

    def to_dict(self) -> dict:
        return {"format": "stagejax-normstats/1", "mode": "min_max",
                **{f.name: np.asarray(getattr(self, f.name)).astype(float).tolist()
                   for f in dataclasses.fields(self)}}

    @staticmethod
    def from_dict(d: dict, where: str = "<dict>") -> "NormStats":
        dims = {"state_min": STATE_DIM, "state_max": STATE_DIM,
                "action_min": ACTION_DIM, "action_max": ACTION_DIM}
        if not isinstance(d, dict):
            raise InputError(f"{where}: norm stats must be a JSON object, got {type(d).__name__}")
        vals = {}
        for name, n in dims.items():
            if name not in d:
                raise InputError(f"{where}: norm stats field {name!r} missing")
            try:
                with np.errstate(over="ignore"):  # a huge number is caught as not finite
                    v = np.asarray(d[name], np.float32)
            except (TypeError, ValueError):
                v = np.zeros(0, np.float32)  # not numbers: reported below
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise InputError(f"{where}: norm stats field {name!r} must be {n} finite numbers, got {d[name]!r}")
            vals[name] = v
        for a in ("state", "action"):
            if np.any(vals[f"{a}_min"] > vals[f"{a}_max"]):
                raise InputError(f"{where}: norm stats {a}_min exceeds {a}_max")
        return NormStats(**vals)

    def save(self, path: str | os.PathLike) -> None:
        atomic_write_data_json(path, self.to_dict())

    @staticmethod
    def load(path: str | os.PathLike) -> "NormStats":
        path = os.fspath(path)
        return NormStats.from_dict(read_json(path, InputError, "the norm stats"), path)

    def normalize_state(self, x):
        return _norm(x, self.state_min, self.state_max)

    def denormalize_state(self, x):
        return _denorm(x, self.state_min, self.state_max)

    def normalize_action(self, x):
        return _norm(x, self.action_min, self.action_max)

    def denormalize_action(self, x):
        return _denorm(x, self.action_min, self.action_max)


def _norm(x, lo, hi):
    # GR00T min-max: 2 (x - min) / (max - min) - 1, clipped to [-1, 1]; constant dims -> 0.
    xp = jnp if isinstance(x, jax.Array) else np
    lo, hi = xp.asarray(lo), xp.asarray(hi)
    span = hi - lo
    safe = xp.where(span > 0, span, 1.0)
    y = xp.clip(2.0 * (x - lo) / safe - 1.0, -1.0, 1.0)
    return xp.where(span > 0, y, 0.0).astype(xp.float32)


def _denorm(y, lo, hi):
    xp = jnp if isinstance(y, jax.Array) else np
    lo, hi = xp.asarray(lo), xp.asarray(hi)
    return ((y + 1.0) * 0.5 * (hi - lo) + lo).astype(xp.float32)


def atomic_write_data_json(path: str | os.PathLike, obj) -> None:
    """The data files' JSON layout (indent 1, keys in insertion order, no final newline: the
    bytes these files have always had), written atomically by `stagejax._host`. Not
    `_host.atomic_write_json`'s layout (indent 2, sorted keys, final newline: markers)."""
    atomic_write_text(path, json.dumps(obj, indent=1))



# ----------------------------------------------------------------------------- dataset


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Dataset:
    """All training frames, flat over episodes (N frames). Device arrays."""

    images: jax.Array  # u8[N, C, H, W, 3]
    state: jax.Array  # f32[N, 8], normalised
    actions: jax.Array  # f32[N, 7], normalised
    stage: jax.Array  # i32[N], ordinal stage k (one-based position in its demo)
    phrase_stage: jax.Array  # i32[N], canonical index of the active phrase (one-based)
    progress: jax.Array  # f32[N], p_t
    task_id: jax.Array  # i32[N]
    prompt_id: jax.Array  # i32[N]
    episode_end: jax.Array  # i32[N], exclusive flat index where this frame's episode ends
    horizon: int = dataclasses.field(default=16, metadata=dict(static=True))

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])


class Batch(NamedTuple):
    images: jax.Array  # u8[B, C, H, W, 3]
    state: jax.Array  # f32[B, 8] normalised
    actions: jax.Array  # f32[B, H, 7] normalised
    action_mask: jax.Array  # f32[B, H]; 0 past the episode end
    task_id: jax.Array  # i32[B]
    stage: jax.Array  # i32[B], ordinal k (drives z)
    progress: jax.Array  # f32[B], p_t
    prompt_id: jax.Array  # i32[B]
    phrase_stage: jax.Array  # i32[B], canonical index of the active phrase (drives TaskCtx text)


def sample_batch(dataset: Dataset, key: jax.Array, batch_size: int) -> Batch:
    """Uniform frames with their action chunks. Pure; jit with `batch_size` static.

    Sample i depends only on fold_in(key, i), so a larger batch extends a smaller one.
    """
    n = dataset.state.shape[0]
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(batch_size))
    idx = jax.vmap(lambda k: jax.random.randint(k, (), 0, n))(keys)  # (B,)
    return gather_batch(dataset, idx)


def gather_batch(dataset: Dataset, idx: jax.Array) -> Batch:
    """The batch at flat frame indices `idx` (i32[B])."""
    h = dataset.horizon
    chunk = idx[:, None] + jnp.arange(h)[None, :]  # (B, H)
    end = dataset.episode_end[idx][:, None]
    mask = chunk < end
    chunk = jnp.minimum(chunk, end - 1)  # repeat the episode's last action past its end
    return Batch(
        images=dataset.images[idx],
        state=dataset.state[idx],
        actions=dataset.actions[chunk],
        action_mask=mask.astype(jnp.float32),
        task_id=dataset.task_id[idx],
        stage=dataset.stage[idx],
        progress=dataset.progress[idx],
        prompt_id=dataset.prompt_id[idx],
        phrase_stage=dataset.phrase_stage[idx],
    )


@dataclass(frozen=True)
class Episode:
    """One episode on the host, unnormalised, before it joins a Dataset."""

    images: np.ndarray  # u8[T, C, H, W, 3]
    state: np.ndarray  # f32[T, 8]
    actions: np.ndarray  # f32[T, 7]
    stage: np.ndarray  # i32[T]
    phrase_stage: np.ndarray  # i32[T]
    progress: np.ndarray  # f32[T]
    task_id: int
    prompt_id: int


def from_episodes(episodes: Sequence[Episode], norm: NormStats, horizon: int = 16,
                  device_put: bool = True) -> Dataset:
    """Concatenate host episodes into one device Dataset (state/actions normalised)."""
    if not episodes:
        raise InputError("from_episodes: no episodes")
    lengths = np.array([len(e.state) for e in episodes])
    ends = np.repeat(np.cumsum(lengths), lengths).astype(np.int32)
    cat = lambda name: np.concatenate([getattr(e, name) for e in episodes])  # noqa: E731
    full = lambda name, dt: np.concatenate(  # noqa: E731
        [np.full(len(e.state), getattr(e, name), dt) for e in episodes])
    host = dict(
        images=cat("images").astype(np.uint8),
        state=norm.normalize_state(cat("state").astype(np.float32)),
        actions=norm.normalize_action(cat("actions").astype(np.float32)),
        stage=cat("stage").astype(np.int32),
        phrase_stage=cat("phrase_stage").astype(np.int32),
        progress=cat("progress").astype(np.float32),
        task_id=full("task_id", np.int32),
        prompt_id=full("prompt_id", np.int32),
        episode_end=ends,
    )
    arrays = {k: (jnp.asarray(v) if device_put else v) for k, v in host.items()}
    return Dataset(**arrays, horizon=horizon)


# ----------------------------------------------------------------------------- demo files


def demo_path(demos_dir: str | os.PathLike, task_id: int) -> str:
    return os.path.join(os.fspath(demos_dir), f"task{task_id}.npz")


def read_task_file(path: str) -> dict[str, np.ndarray]:
    """A task's demo file as numpy arrays (checked for the contract's fields)."""
    need = ("images", "state", "action", "stage", "episode_start", "episode_length")
    try:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read demo file ({e})") from None
    missing = [k for k in need if k not in data]
    if missing:
        raise InputError(f"{path}: demo file lacks field(s) {missing}")
    return data


def episodes_for_task(demos_dir, task_ann: ann_lib.TaskAnnotation, demos_per_task: int,
                      annotations_path: str = "annotations.json", prompt_id: int | None = None
                      ) -> list[Episode]:
    """The first `demos_per_task` demos of a task, with stage/progress from the annotation."""
    tid = task_ann.task_id
    path = demo_path(demos_dir, tid)
    data = read_task_file(path)
    starts, lens = data["episode_start"], data["episode_length"]
    if len(lens) < demos_per_task:
        raise InputError(f"{path}: task {tid} has {len(lens)} demos, {demos_per_task} requested")
    eps = []
    for d in range(demos_per_task):
        try:
            a = task_ann.demo(d)
        except AnnotationError:
            raise AnnotationError(f"{annotations_path}: task {tid}, demo {d}: field 'demos': "
                                  f"no annotation for this demo of {path}") from None
        s, n = int(starts[d]), int(lens[d])
        if a.length != n:
            raise AnnotationError(f"{annotations_path}: task {tid}, demo {d}: field 'length': "
                                  f"annotation says {a.length} frames, {path} has {n}")
        k, c = ann_lib.frame_stages(a.stages, n)
        sl = slice(s, s + n)
        eps.append(Episode(
            images=data["images"][sl], state=data["state"][sl], actions=data["action"][sl],
            stage=k, phrase_stage=c, progress=ann_lib.progress_targets(a.stages, n),
            task_id=tid, prompt_id=tid if prompt_id is None else prompt_id))
    return eps


def demo_tasks(cfg) -> tuple[int, ...]:
    """Tasks with demonstrations (and corpus episodes) under a StudyConfig: all ten unless its
    data section names fewer (`data.tasks`, for tiny presets)."""
    return tuple(getattr(cfg.data, "tasks", None) or range(NUM_TASKS))


def finetune_dataset(cfg, demos_dir, annotations_path) -> tuple[Dataset, NormStats]:
    """The fine-tuning Dataset of a run's demos under a StudyConfig: the first
    `data.demos_per_task` demos of each of its tasks (`demo_tasks`), stages from the annotation
    file in use, the data section's k_max and horizon."""
    return load_dataset(demos_dir, annotations_path=annotations_path,
                        demos_per_task=cfg.data.demos_per_task, tasks=list(demo_tasks(cfg)),
                        k_max=cfg.data.k_max, horizon=cfg.data.horizon)


def load_dataset(demos_dir, annotations_path=None, demos_per_task: int = 30,
                 norm_stats: NormStats | None = None, tasks: Sequence[int] | None = None,
                 k_max: int = K_MAX, horizon: int = 16, device_put: bool = True
                 ) -> tuple[Dataset, NormStats]:
    """Fine-tuning Dataset from DIR/demos (first `demos_per_task` demos of each task).

    Stages and p_t come from the annotation file (default DIR/annotations.json), which may be
    a user's replacement. Norm stats default to DIR/norm_stats.json if present, else are
    computed over the selected demos. prompt_id == task_id.
    """
    demos_dir = os.fspath(demos_dir)
    annotations_path = annotations_path or os.path.join(demos_dir, "annotations.json")
    ann = ann_lib.load(annotations_path, k_max=k_max)
    task_ids = list(ann.task_ids) if tasks is None else list(tasks)
    eps = []
    for tid in task_ids:
        eps += episodes_for_task(demos_dir, ann.task(tid), demos_per_task, annotations_path)
    if norm_stats is None:
        stats_path = os.path.join(demos_dir, "norm_stats.json")
        if os.path.exists(stats_path):
            norm_stats = NormStats.load(stats_path)
        else:
            norm_stats = NormStats.compute(np.concatenate([e.state for e in eps]),
                                           np.concatenate([e.actions for e in eps]))
    return from_episodes(eps, norm_stats, horizon=horizon, device_put=device_put), norm_stats
