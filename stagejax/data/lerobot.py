"""LeRobot datasets from a run's demos, and demos from a LeRobot dataset.

`export(run_or_demos_dir, out_dir, fmt)` writes every demonstration of `OUT/demos` (one
episode each) as a LeRobot dataset:

  lerobot-v2.1  the layout GR00T's loader reads: data/chunk-000/episode_000000.parquet,
                videos/chunk-000/<key>/episode_000000.mp4, meta/{info.json, episodes.jsonl,
                tasks.jsonl, episodes_stats.jsonl, stats.json, modality.json}. Stage phrases
                follow GR00T's annotation convention: they are rows of tasks.jsonl after the
                instructions, and the column `annotation.human.action.stage_description`
                holds the row of each frame's stage (`annotation.human.action.task_description`
                the instruction's). modality.json names the state parts, and the ninth
                stage-state value z as the optional state key `stage_state` (its own column
                `observation.stage_state`, so an 8-dim GR00T config ignores it).
  lerobot-v3    current LeRobot (codebase v3.0): data/chunk-000/file-000.parquet (all
                episodes), videos/<key>/chunk-000/file-000.mp4, meta/{info.json, stats.json,
                tasks.parquet, subtasks.parquet, episodes/chunk-000/file-000.parquet}; per
                frame `subtask_index` into meta/subtasks.parquet (LeRobot's subtask layout).

Both carry per frame: `observation.images.image` (agentview) and
`observation.images.wrist_image` (eye-in-hand) as video, `observation.state` (8 named dims),
`action` (7), `task_index`, `stage_index` (the ordinal stage k, one-based),
`stage_progress` (the local progress target p_t) and `observation.stage_state` (z).
meta/stagejax.json keeps each task's canonical phrase order (which a demo's order of stages
need not show). Videos are H.264 through PyAV, by default yuv444p at crf 0 (pixels within 1-2
grey levels of the demos; yuv420p halves the colour resolution, which at 16-64 px costs
far more, but is what browsers play).

`import_lerobot(src_dir, demos_dir, cfg)` reads such a dataset (either version; also one
LeRobot wrote itself) back into a demos folder (`task{N}.npz`, `annotations.json` from the
stage phrase of every frame, `norm_stats.json`, `manifest.json`, `summary.json`), which
`data.dataset.load_dataset` and the runner's fine-tuning steps read. Instructions are matched
to LIBERO-10's tasks; images are resized to the config's camera resolution.

Needs pyarrow and PyAV: `pip install 'stagejax[lerobot]'`.
"""

from __future__ import annotations

import errno
import json
import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Sequence

import numpy as np

from stagejax._host import NUM_TASKS, building
from stagejax.data import annotations as ann_lib
from stagejax.data.dataset import (ACTION_DIM, STATE_DIM, NormStats, atomic_write_json,
                                   demo_path, read_task_file, z_value)
from stagejax.data.stages import K_MAX
from stagejax.errors import InputError, StagejaxError, UnknownTaskError

FORMATS = ("lerobot-v2.1", "lerobot-v3")
CODEBASE_VERSION = {"lerobot-v2.1": "v2.1", "lerobot-v3": "v3.0"}
IMAGE_KEYS = ("observation.images.image", "observation.images.wrist_image")
CAMERAS = ("agentview", "robot0_eye_in_hand")  # camera c of the demos -> IMAGE_KEYS[c]
STATE_NAMES = ("eef_pos_x", "eef_pos_y", "eef_pos_z", "eef_axis_angle_x", "eef_axis_angle_y",
               "eef_axis_angle_z", "gripper_qpos_0", "gripper_qpos_1")
ACTION_NAMES = ("delta_eef_pos_x", "delta_eef_pos_y", "delta_eef_pos_z", "delta_eef_rot_x",
                "delta_eef_rot_y", "delta_eef_rot_z", "gripper")
STAGE_STATE = "observation.stage_state"
STAGE_INDEX = "stage_index"
STAGE_PROGRESS = "stage_progress"
SUBTASK_INDEX = "subtask_index"  # v3
TASK_ANNOTATION = "annotation.human.action.task_description"  # v2.1 (GR00T)
STAGE_ANNOTATION = "annotation.human.action.stage_description"  # v2.1 (GR00T)
EXTRA_META = "meta/stagejax.json"
EXTRA_FORMAT = "stagejax-lerobot/1"
CHUNKS_SIZE = 1000
ROBOT_TYPE = "panda"
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
PIX_FMTS = ("yuv444p", "yuv420p")
EXTRA_HINT = "pip install 'stagejax[lerobot]'"


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise InputError(f"LeRobot datasets need pyarrow (the `lerobot` extra): {EXTRA_HINT}") from None
    return pa, pq


def _av():
    try:
        import av
    except ImportError:
        raise InputError(f"LeRobot dataset videos need PyAV (the `lerobot` extra): {EXTRA_HINT}") from None
    return av


# ----------------------------------------------------------------------------- demos on the host


@dataclass(frozen=True)
class DemoEpisode:
    """One demonstration with its stages (unnormalised, as in the demo files)."""

    task_id: int
    task: str
    demo: int
    images: np.ndarray  # u8[T, C, H, W, 3]
    state: np.ndarray  # f32[T, 8]
    action: np.ndarray  # f32[T, 7]
    stages: tuple  # annotations.StageSpan per stage

    @property
    def length(self) -> int:
        return int(self.state.shape[0])


def demos_folder(run_or_demos_dir) -> Path:
    """DIR itself when it holds annotations.json, else DIR/demos."""
    p = Path(run_or_demos_dir)
    for cand in (p, p / "demos"):
        if (cand / "annotations.json").is_file():
            return cand
    raise InputError(f"{p}: no demos here (neither {p}/annotations.json nor "
                     f"{p}/demos/annotations.json); run `python -m stagejax.run demos` first")


def read_demos(demos_dir, annotations_path=None, k_max: int = K_MAX):
    """(annotations, [DemoEpisode]) of every annotated demo in `demos_dir`, task by task."""
    demos_dir = Path(demos_dir)
    annotations_path = Path(annotations_path or demos_dir / "annotations.json")
    ann = ann_lib.load(annotations_path, k_max=k_max)
    episodes = []
    for t in ann.tasks:
        path = demo_path(demos_dir, t.task_id)
        data = read_task_file(path)
        starts, lens = data["episode_start"], data["episode_length"]
        if data["images"].ndim != 5 or data["images"].shape[1] != len(IMAGE_KEYS):
            raise InputError(f"{path}: images must be (T, {len(IMAGE_KEYS)}, H, W, 3) "
                             f"({', '.join(CAMERAS)}), got {data['images'].shape}")
        for d in t.demos:
            if d.demo >= len(lens):
                raise InputError(f"{annotations_path}: task {t.task_id} demo {d.demo} is not in {path} "
                                 f"({len(lens)} demos)")
            s, n = int(starts[d.demo]), int(lens[d.demo])
            if n != d.length:
                raise InputError(f"{annotations_path}: task {t.task_id}, demo {d.demo}: field 'length': "
                                 f"annotation says {d.length} frames, {path} has {n}")
            sl = slice(s, s + n)
            episodes.append(DemoEpisode(t.task_id, t.task, d.demo, data["images"][sl],
                                        data["state"][sl].astype(np.float32),
                                        data["action"][sl].astype(np.float32), d.stages))
    if not episodes:
        raise InputError(f"{annotations_path}: no annotated demos")
    return ann, episodes


# ----------------------------------------------------------------------------- stats


def _vector_stats(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    x = x.reshape(len(x), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


def _image_stats(frames: np.ndarray) -> dict:
    """LeRobot's image stats: per channel, pixel values in [0, 1], shape (3, 1, 1)."""
    x = np.asarray(frames, np.float64).reshape(-1, 3) / 255.0
    nest = lambda v: [[[float(c)]] for c in v]  # noqa: E731
    return {"min": nest(x.min(0)), "max": nest(x.max(0)), "mean": nest(x.mean(0)),
            "std": nest(x.std(0)), "count": [int(len(frames))]}


def _frame_stats(cols: dict, images: Sequence[np.ndarray]) -> dict:
    out = {k: _vector_stats(v) for k, v in cols.items() if np.asarray(v).dtype.kind in "fiu"}
    for key, frames in zip(IMAGE_KEYS, images):
        out[key] = _image_stats(frames)
    return out


# ----------------------------------------------------------------------------- video


def encode_video(path, frames: np.ndarray, fps: int, pix_fmt: str = "yuv444p") -> dict:
    """Frames u8[T, H, W, 3] as an H.264 mp4 (frame i at i / fps); returns the video info
    fields LeRobot's info.json records."""
    av = _av()
    if pix_fmt not in PIX_FMTS:
        raise InputError(f"video pix_fmt {pix_fmt!r}: choose one of {PIX_FMTS}")
    frames = np.asarray(frames, np.uint8)
    T, H, W, _ = frames.shape
    if pix_fmt == "yuv420p" and (H % 2 or W % 2):
        raise InputError(f"{path}: yuv420p needs even image sizes, got {H}x{W}")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    container = av.open(os.fspath(path), mode="w", format="mp4", options={"movflags": "+faststart"})
    try:
        stream = container.add_stream("libx264", rate=fps)
    except Exception as e:  # a PyAV built without libx264
        container.close()
        raise InputError(f"this PyAV has no libx264 encoder ({e}); {EXTRA_HINT}") from None
    stream.width, stream.height, stream.pix_fmt = W, H, pix_fmt
    # crf 0 + yuv444p: only the RGB<->YUV rounding is lost. g=2 keeps seeking to any frame
    # cheap, as LeRobot's own encoder settings do.
    stream.options = {"crf": "0" if pix_fmt == "yuv444p" else "18", "g": "2", "preset": "medium"}
    tb = Fraction(1, fps)
    for i in range(T):
        fr = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[i]), format="rgb24")
        fr.pts, fr.time_base = i, tb
        for packet in stream.encode(fr):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)
    container.close()
    return {"video.height": H, "video.width": W, "video.codec": "h264", "video.pix_fmt": pix_fmt,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}


def decode_video(path) -> tuple[np.ndarray, np.ndarray]:
    """(frames u8[N, H, W, 3], timestamps f64[N] in seconds) of an mp4."""
    av = _av()
    try:
        container = av.open(os.fspath(path))
    except Exception as e:
        raise InputError(f"{path}: cannot open video ({e})") from None
    frames, times = [], []
    with container:
        if not container.streams.video:
            raise InputError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        try:
            for fr in container.decode(stream):
                frames.append(fr.to_ndarray(format="rgb24"))
                times.append(float(fr.pts * stream.time_base) if fr.pts is not None else np.nan)
        except av.error.FFmpegError as e:  # a damaged stream
            raise InputError(f"{path}: cannot decode the video ({e})") from None
    if not frames:
        raise InputError(f"{path}: no video frames")
    return np.stack(frames), np.asarray(times)


def _frames_at(path, frames, times, timestamps, fps) -> np.ndarray:
    """The decoded frames nearest each timestamp (within half a frame, else an error)."""
    idx = np.searchsorted(times, timestamps)
    idx = np.clip(idx, 1, len(times) - 1) if len(times) > 1 else np.zeros_like(idx)
    left = np.maximum(idx - 1, 0)
    pick = np.where(np.abs(times[left] - timestamps) <= np.abs(times[idx] - timestamps), left, idx)
    off = np.abs(times[pick] - timestamps)
    if np.any(off > 0.5 / fps):
        bad = int(np.argmax(off))
        raise InputError(f"{path}: no frame near t = {timestamps[bad]:.4f} s (nearest at "
                         f"{times[pick[bad]]:.4f} s; {len(times)} frames)")
    return frames[pick]


# ----------------------------------------------------------------------------- export


def _features(fmt: str, height: int, width: int, video_info: dict) -> dict:
    vec = lambda n, names, dt="float32": {"dtype": dt, "shape": [n], "names": list(names)}  # noqa: E731
    scalar = lambda dt: {"dtype": dt, "shape": [1], "names": None}  # noqa: E731
    f = {key: {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
               "info": dict(video_info)} for key in IMAGE_KEYS}
    f["observation.state"] = vec(STATE_DIM, STATE_NAMES)
    f["action"] = vec(ACTION_DIM, ACTION_NAMES)
    # v2.1: a list of one value, which GR00T's loader needs for a state key (it stacks rows
    # into (T, D)); v3: LeRobot stores shape-(1,) features as scalars.
    f[STAGE_STATE] = vec(1, ["z"]) if fmt == "lerobot-v2.1" else scalar("float32")
    f[STAGE_INDEX] = scalar("int64")
    f[STAGE_PROGRESS] = scalar("float32")
    if fmt == "lerobot-v2.1":
        f[TASK_ANNOTATION] = scalar("int64")
        f[STAGE_ANNOTATION] = scalar("int64")
    else:
        f[SUBTASK_INDEX] = scalar("int64")
    for name, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                     ("index", "int64"), ("task_index", "int64")):
        f[name] = scalar(dt)
    return f


def _frame_columns(ep: DemoEpisode, episode_index: int, first_index: int, task_index: int,
                   fps: int, k_max: int) -> dict:
    n = ep.length
    k, _ = ann_lib.frame_stages(ep.stages, n)
    return {
        "observation.state": ep.state.astype(np.float32),
        "action": ep.action.astype(np.float32),
        STAGE_STATE: np.asarray(z_value(k, k_max), np.float32).reshape(n),
        STAGE_INDEX: k.astype(np.int64),
        STAGE_PROGRESS: ann_lib.progress_targets(ep.stages, n).astype(np.float32),
        "timestamp": (np.arange(n) / fps).astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, episode_index, np.int64),
        "index": np.arange(first_index, first_index + n, dtype=np.int64),
        "task_index": np.full(n, task_index, np.int64),
    }


def _arrow_table(cols: dict, features: dict):
    pa, _ = _pa()
    arrays, names = [], []
    for name, v in cols.items():
        v = np.asarray(v)
        ft = features[name]
        typ = pa.float32() if ft["dtype"] == "float32" else pa.int64()
        if v.ndim == 2 or (name == STAGE_STATE and ft["names"] is not None):  # v2.1 z: list of 1
            v = v.reshape(len(v), -1)
            flat = pa.array(v.reshape(-1), type=typ)
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, v.shape[1]))
        else:
            arrays.append(pa.array(v, type=typ))
        names.append(name)
    return pa.Table.from_arrays(arrays, names=names)


def _stage_rows(episodes) -> list[str]:
    """Every distinct stage phrase, in order of first appearance."""
    seen = {}
    for ep in episodes:
        for s in ep.stages:
            seen.setdefault(s.phrase, len(seen))
    return list(seen)


def _pandas_index_metadata(index_col: str, value_col: str) -> bytes:
    # What pandas writes for a DataFrame indexed by a string column, so that
    # `pd.read_parquet` (LeRobot's load_tasks) gives back the phrase as the index.
    meta = {"index_columns": [index_col],
            "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [{"name": value_col, "field_name": value_col, "pandas_type": "int64",
                         "numpy_type": "int64", "metadata": None},
                        {"name": index_col, "field_name": index_col, "pandas_type": "unicode",
                         "numpy_type": "object", "metadata": None}],
            "creator": {"library": "pyarrow", "version": _pa()[0].__version__},
            "pandas_version": "2.2.0"}
    return json.dumps(meta).encode()


def _write_index_table(path, index_col: str, value_col: str, names: Sequence[str]) -> None:
    pa, pq = _pa()
    table = pa.Table.from_arrays([pa.array(np.arange(len(names), dtype=np.int64)),
                                  pa.array(list(names), type=pa.string())],
                                 names=[value_col, index_col])
    table = table.replace_schema_metadata({b"pandas": _pandas_index_metadata(index_col, value_col)})
    os.makedirs(os.path.dirname(path), exist_ok=True)
    pq.write_table(table, path)


def _jsonl(path, rows) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def _json(path, obj) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=4)


def _modality() -> dict:
    """GR00T's meta/modality.json for these columns."""
    return {
        "state": {"eef_pos": {"start": 0, "end": 3},
                  "eef_axis_angle": {"start": 3, "end": 6, "rotation_type": "axis_angle"},
                  "gripper_qpos": {"start": 6, "end": 8},
                  # optional: the ordinal stage value z in [-1, 1] (the Stage-State interface's
                  # ninth state value); a config that leaves it out sees the plain 8-dim state
                  "stage_state": {"start": 0, "end": 1, "original_key": STAGE_STATE,
                                  "dtype": "float32", "range": [-1.0, 1.0]}},
        "action": {"eef_delta_pos": {"start": 0, "end": 3, "absolute": False},
                   "eef_delta_rot": {"start": 3, "end": 6, "absolute": False,
                                     "rotation_type": "axis_angle"},
                   "gripper": {"start": 6, "end": 7}},
        "video": {"image": {"original_key": IMAGE_KEYS[0]},
                  "wrist_image": {"original_key": IMAGE_KEYS[1]}},
        "annotation": {"human.action.task_description": {},
                       "human.action.stage_description": {}},
    }


def export(run_or_demos_dir, out_dir, fmt: str, *, annotations_path=None, k_max: int = K_MAX,
           pix_fmt: str = "yuv444p", log=print) -> dict:
    """Write the demos of a run (or demos) folder as a LeRobot dataset in `out_dir`.

    The dataset is built in a temp folder beside `out_dir` and moved into place at the end
    (replacing an earlier export there). Returns a summary dict."""
    if fmt not in FORMATS:
        raise InputError(f"export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    _pa(), _av()  # fail before any work
    demos_dir = demos_folder(run_or_demos_dir)
    ann, episodes = read_demos(demos_dir, annotations_path, k_max)
    fps = float(ann.fps)
    if not fps.is_integer() or fps <= 0:
        raise InputError(f"{demos_dir}/annotations.json: fps {ann.fps} is not a positive integer, "
                         "which LeRobot's info.json needs")
    fps = int(fps)
    _, _, H, W, _ = episodes[0].images.shape
    out_dir = Path(out_dir)
    with building(out_dir) as tmp:  # the dataset appears whole, or the old one stays
        info = (_export_v21 if fmt == "lerobot-v2.1" else _export_v3)(
            tmp, ann, episodes, fps, H, W, k_max, pix_fmt, log)
        _json(tmp / EXTRA_META, {
            "format": EXTRA_FORMAT, "source": str(Path(demos_dir).resolve()), "k_max": k_max,
            "annotation_set": ann.set_name, "cameras": list(CAMERAS),
            "tasks": [{"task_id": t.task_id, "task": t.task, "phrases": list(t.phrases)}
                      for t in ann.tasks]})
    summary = {"format": fmt, "path": str(out_dir), "episodes": len(episodes),
               "frames": int(sum(e.length for e in episodes)), "tasks": len(ann.tasks),
               "fps": fps, "image_size": [H, W]}
    log(f"[export] {fmt}: {summary['episodes']} episodes, {summary['frames']} frames of "
        f"{summary['tasks']} tasks ({H}x{W} px, {fps} fps) -> {out_dir}")
    return summary


def _info(fmt, episodes, n_tasks, fps, features) -> dict:
    n_frames = int(sum(e.length for e in episodes))
    base = {"codebase_version": CODEBASE_VERSION[fmt], "robot_type": ROBOT_TYPE,
            "total_episodes": len(episodes), "total_frames": n_frames, "total_tasks": n_tasks}
    if fmt == "lerobot-v2.1":
        base.update(total_videos=len(episodes) * len(IMAGE_KEYS),
                    total_chunks=(len(episodes) - 1) // CHUNKS_SIZE + 1, chunks_size=CHUNKS_SIZE,
                    fps=fps, splits={"train": f"0:{len(episodes)}"},
                    data_path=V21_DATA_PATH, video_path=V21_VIDEO_PATH)
    else:
        base.update(chunks_size=CHUNKS_SIZE, data_files_size_in_mb=100,
                    video_files_size_in_mb=200, fps=fps, splits={"train": f"0:{len(episodes)}"},
                    data_path=V3_DATA_PATH, video_path=V3_VIDEO_PATH)
    base["features"] = features
    return base


def _task_table(ann) -> tuple[list[str], dict[int, int]]:
    tasks = [t.task for t in ann.tasks]
    return tasks, {t.task_id: i for i, t in enumerate(ann.tasks)}


def _export_v21(root: Path, ann, episodes, fps, H, W, k_max, pix_fmt, log) -> dict:
    _, pq = _pa()
    tasks, task_row = _task_table(ann)
    phrases = _stage_rows(episodes)
    # GR00T: language lives in tasks.jsonl; annotation columns hold its row index
    rows = tasks + [p for p in phrases if p not in tasks]
    row_of = {p: i for i, p in enumerate(rows)}
    video_info, eps_meta, eps_stats, all_cols, all_frames = None, [], [], [], [[], []]
    first = 0
    for e, ep in enumerate(episodes):
        chunk = e // CHUNKS_SIZE
        for c, key in enumerate(IMAGE_KEYS):
            vpath = root / V21_VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=e)
            video_info = encode_video(vpath, ep.images[:, c], fps, pix_fmt)
        cols = _frame_columns(ep, e, first, task_row[ep.task_id], fps, k_max)
        n = ep.length
        cols[TASK_ANNOTATION] = cols["task_index"].copy()
        stage_phrase = np.empty(n, np.int64)
        for s in ep.stages:
            stage_phrase[s.begin:s.end] = row_of[s.phrase]
        cols[STAGE_ANNOTATION] = stage_phrase
        features = _features("lerobot-v2.1", H, W, video_info)
        table = _arrow_table(cols, features)
        dpath = root / V21_DATA_PATH.format(episode_chunk=chunk, episode_index=e)
        dpath.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, dpath)
        eps_meta.append({"episode_index": e, "tasks": [ep.task], "length": n})
        eps_stats.append({"episode_index": e,
                          "stats": _frame_stats(cols, [ep.images[:, 0], ep.images[:, 1]])})
        all_cols.append(cols)
        for c in range(2):
            all_frames[c].append(ep.images[:, c])
        first += n
    features = _features("lerobot-v2.1", H, W, video_info)
    _json(root / "meta/info.json", _info("lerobot-v2.1", episodes, len(rows), fps, features))
    _jsonl(root / "meta/tasks.jsonl", [{"task_index": i, "task": t} for i, t in enumerate(rows)])
    _jsonl(root / "meta/episodes.jsonl", eps_meta)
    _jsonl(root / "meta/episodes_stats.jsonl", eps_stats)
    cat = {k: np.concatenate([c[k] for c in all_cols]) for k in all_cols[0]}
    _json(root / "meta/stats.json", _frame_stats(cat, [np.concatenate(f) for f in all_frames]))
    _json(root / "meta/modality.json", _modality())
    return {}


def _export_v3(root: Path, ann, episodes, fps, H, W, k_max, pix_fmt, log) -> dict:
    pa, pq = _pa()
    tasks, task_row = _task_table(ann)
    phrases = _stage_rows(episodes)
    sub_of = {p: i for i, p in enumerate(phrases)}
    video_info = None
    for c, key in enumerate(IMAGE_KEYS):  # all episodes, one after another, in one file
        frames = np.concatenate([ep.images[:, c] for ep in episodes])
        video_info = encode_video(root / V3_VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0),
                                  frames, fps, pix_fmt)
    features = _features("lerobot-v3", H, W, video_info)
    dpath = root / V3_DATA_PATH.format(chunk_index=0, file_index=0)
    dpath.parent.mkdir(parents=True, exist_ok=True)
    writer, first, t0, ep_rows, all_cols = None, 0, 0.0, [], []
    try:
        for e, ep in enumerate(episodes):
            n = ep.length
            cols = _frame_columns(ep, e, first, task_row[ep.task_id], fps, k_max)
            sub = np.empty(n, np.int64)
            for s in ep.stages:
                sub[s.begin:s.end] = sub_of[s.phrase]
            cols[SUBTASK_INDEX] = sub
            table = _arrow_table(cols, features)
            if writer is None:
                writer = pq.ParquetWriter(dpath, table.schema)
            writer.write_table(table)  # one row group per episode, as LeRobot writes them
            row = {"episode_index": e, "tasks": [ep.task], "length": n,
                   "data/chunk_index": 0, "data/file_index": 0,
                   "dataset_from_index": first, "dataset_to_index": first + n}
            for key in IMAGE_KEYS:
                row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                            f"videos/{key}/from_timestamp": t0, f"videos/{key}/to_timestamp": t0 + n / fps})
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            stats = _frame_stats(cols, [ep.images[:, 0], ep.images[:, 1]])
            for feat, st in stats.items():
                for name, v in st.items():
                    row[f"stats/{feat}/{name}"] = np.asarray(v, np.float64).reshape(-1).tolist()
            ep_rows.append(row)
            all_cols.append(cols)
            first += n
            t0 += n / fps
    finally:
        if writer is not None:
            writer.close()
    epath = root / "meta/episodes/chunk-000/file-000.parquet"
    epath.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(ep_rows), epath)
    _write_index_table(str(root / "meta/tasks.parquet"), "task", "task_index", tasks)
    _write_index_table(str(root / "meta/subtasks.parquet"), "subtask", SUBTASK_INDEX, phrases)
    _json(root / "meta/info.json", _info("lerobot-v3", episodes, len(tasks), fps, features))
    cat = {k: np.concatenate([c[k] for c in all_cols]) for k in all_cols[0]}
    frames = [np.concatenate([ep.images[:, c] for ep in episodes]) for c in range(2)]
    _json(root / "meta/stats.json", _frame_stats(cat, frames))
    return {}


# ----------------------------------------------------------------------------- import


@dataclass(frozen=True)
class _Source:
    """One LeRobot dataset on disk, as the importer sees it."""

    root: Path
    version: str  # "v2.1" | "v3.0"
    info: dict
    tasks: list  # task_index -> instruction
    episodes: list  # dicts: episode_index, length, (+ v3 file/timestamp columns)


def _read_json(path) -> dict:
    try:
        with open(path) as f:
            d = json.load(f)
    except FileNotFoundError:
        raise InputError(f"{path}: missing (not a LeRobot dataset?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: malformed JSON ({e})") from None
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def _read_jsonl(path, need: dict) -> list[dict]:
    """The rows of a .jsonl file; `need`: field -> type every row must have."""
    try:
        with open(path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    except FileNotFoundError:
        raise InputError(f"{path}: missing (not a LeRobot v2.1 dataset?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: malformed JSON line ({e})") from None
    for i, row in enumerate(rows):
        for name, typ in need.items():
            if not isinstance(row, dict) or not _is(row.get(name), typ):
                raise InputError(f"{path}: line {i + 1}: field {name!r} missing or not "
                                 f"{typ.__name__}")
    return rows


def _is(value, typ) -> bool:
    if typ is int:  # (JSON has no int / bool distinction we could rely on otherwise)
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0
    return isinstance(value, typ)


# The fields of meta/info.json the reader uses, and their types (optional ones may be absent).
_INFO_FIELDS = {"codebase_version": (str, True), "fps": ((int, float), True),
                "features": (dict, True), "data_path": (str, False), "video_path": (str, False),
                "chunks_size": (int, False)}


def _check_info(info: dict, path) -> None:
    for name, (typ, required) in _INFO_FIELDS.items():
        if name not in info:
            if required:
                raise InputError(f"{path}: field {name!r} missing")
            continue
        value = info[name]
        if isinstance(value, bool) or not isinstance(value, typ) or \
                (name == "chunks_size" and value < 1):
            raise InputError(f"{path}: field {name!r} is {value!r}, not a valid "
                             f"{getattr(typ, '__name__', 'number')}")
    for key, ft in info["features"].items():
        if not isinstance(ft, dict) or not isinstance(ft.get("dtype"), str):
            raise InputError(f"{path}: features.{key} must be an object with a 'dtype' string")
        shape = ft.get("shape")
        if shape is not None and not (isinstance(shape, list) and all(_is(s, int) for s in shape)):
            raise InputError(f"{path}: features.{key}.shape {shape!r} is not a list of sizes")
    for name in ("data_path", "video_path"):  # the placeholders the reader fills in
        if name in info:
            try:
                info[name].format(episode_chunk=0, episode_index=0, video_key="k",
                                  chunk_index=0, file_index=0)
            except (KeyError, IndexError, ValueError) as e:
                raise InputError(f"{path}: field {name!r} {info[name]!r} is not a path "
                                 f"template ({e})") from None


def _read_index_table(path, index_col: str, value_col: str) -> list[str]:
    """Rows of tasks.parquet / subtasks.parquet as a list: value -> string."""
    _, pq = _pa()
    try:
        t = pq.read_table(path)
    except (OSError, FileNotFoundError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    cols = t.column_names
    name_col = index_col if index_col in cols else "__index_level_0__"
    if value_col not in cols or name_col not in cols:
        raise InputError(f"{path}: expected columns {value_col!r} and {index_col!r} "
                         f"(the index), found {cols}")
    names, idx = t.column(name_col).to_pylist(), t.column(value_col).to_pylist()
    out = [None] * (max(idx) + 1 if idx else 0)
    for i, n in zip(idx, names):
        out[int(i)] = n
    return out


def _open_source(src) -> _Source:
    root = Path(src)
    if not root.is_dir():
        raise InputError(f"--from-lerobot {root}: no such folder")
    info = _read_json(root / "meta/info.json")
    _check_info(info, root / "meta/info.json")
    version = str(info.get("codebase_version", ""))
    if version.startswith("v2"):
        tasks_rows = _read_jsonl(root / "meta/tasks.jsonl", {"task_index": int, "task": str})
        tasks = [None] * (max((int(r["task_index"]) for r in tasks_rows), default=-1) + 1)
        for r in tasks_rows:
            tasks[int(r["task_index"])] = r["task"]
        episodes = _read_jsonl(root / "meta/episodes.jsonl", {"episode_index": int})
    elif version.startswith("v3"):
        _, pq = _pa()
        tasks = _read_index_table(root / "meta/tasks.parquet", "task", "task_index")
        files = sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise InputError(f"{root}/meta/episodes: no episode parquet files")
        episodes = []
        for f in files:
            t = pq.read_table(f, columns=[c for c in pq.read_schema(f).names if not c.startswith("stats/")])
            episodes += t.to_pylist()
    else:
        raise InputError(f"{root}/meta/info.json: codebase_version {version!r} is neither v2.x "
                         "nor v3.x")
    episodes.sort(key=lambda r: int(r["episode_index"]))
    return _Source(root, version, info, tasks, episodes)


def _column(table, name, where):
    if name not in table.column_names:
        raise InputError(f"{where}: no column {name!r} (columns: {table.column_names})")
    col = table.column(name).combine_chunks()
    try:
        return np.asarray(col.to_numpy(zero_copy_only=False))
    except Exception:
        return np.asarray(col.to_pylist())


def _vectors(table, name, dim, where) -> np.ndarray:
    v = _column(table, name, where)
    try:
        if v.dtype == object:
            v = np.stack([np.asarray(x, np.float32) for x in v]) if len(v) else np.zeros((0, dim))
        v = np.asarray(v, np.float32).reshape(len(v), -1)
    except (TypeError, ValueError) as e:  # ragged rows, nulls, text
        raise InputError(f"{where}: column {name!r} is not {dim} numbers per frame ({e})") from None
    if v.shape[1] != dim:
        raise InputError(f"{where}: column {name!r} has {v.shape[1]} values per frame, the study "
                         f"needs {dim}")
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:  # one NaN would poison the norm stats and every loss
        raise InputError(f"{where}: column {name!r} is not finite at {bad.size} frame(s), first "
                         f"frame {int(bad[0])}")
    return v


def _episode_tables(srcs: _Source):
    """Yield (episode row, frame table sorted by frame_index) per episode."""
    _, pq = _pa()
    info, root = srcs.info, srcs.root
    cache = {}
    for ep in srcs.episodes:
        e = int(ep["episode_index"])
        if srcs.version.startswith("v2"):
            rel = info.get("data_path", V21_DATA_PATH).format(
                episode_chunk=e // int(info.get("chunks_size", CHUNKS_SIZE)), episode_index=e)
            path = root / rel
            try:
                table = pq.read_table(path)
            except (OSError, FileNotFoundError) as err:
                raise InputError(f"{path}: cannot read episode {e} ({err})") from None
        else:
            rel = info.get("data_path", V3_DATA_PATH).format(
                chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))
            path = root / rel
            if path not in cache:
                try:
                    cache.clear()
                    cache[path] = pq.read_table(path)
                except (OSError, FileNotFoundError) as err:
                    raise InputError(f"{path}: cannot read ({err})") from None
            full = cache[path]
            mask = _column(full, "episode_index", str(path)) == e
            table = full.filter(mask)
        order = np.argsort(_column(table, "frame_index", str(path)), kind="stable")
        yield ep, table.take(order), path


def _video_keys(info, image_keys) -> tuple[str, str]:
    feats = info.get("features", {})
    keys = tuple(image_keys) if image_keys else IMAGE_KEYS
    if len(keys) != 2:
        raise InputError(f"image keys: give two (agentview, wrist), got {list(keys)}")
    for k in keys:
        if k not in feats or feats[k].get("dtype") not in ("video", "image"):
            have = [n for n, f in feats.items() if f.get("dtype") in ("video", "image")]
            raise InputError(f"meta/info.json: no image feature {k!r} (image features: {have}); "
                             "name the agentview and wrist keys with image_keys=")
    return keys


def _episode_images(src: _Source, ep, table, key, fps, videos, where) -> np.ndarray:
    ft = src.info["features"][key]
    n = table.num_rows
    if ft["dtype"] == "image":  # PNG/JPEG bytes in the parquet (e.g. LeRobot's image datasets)
        try:
            from PIL import Image
        except ImportError:
            raise InputError(f"{where}: {key} holds encoded images; reading them needs Pillow") from None
        import io

        cells = table.column(key).to_pylist()
        return np.stack([np.asarray(Image.open(io.BytesIO(c["bytes"])).convert("RGB")) for c in cells])
    e = int(ep["episode_index"])
    if src.version.startswith("v2"):
        rel = src.info.get("video_path", V21_VIDEO_PATH).format(
            episode_chunk=e // int(src.info.get("chunks_size", CHUNKS_SIZE)), video_key=key,
            episode_index=e)
        start = 0.0
    else:
        rel = src.info.get("video_path", V3_VIDEO_PATH).format(
            video_key=key, chunk_index=int(ep[f"videos/{key}/chunk_index"]),
            file_index=int(ep[f"videos/{key}/file_index"]))
        start = float(ep[f"videos/{key}/from_timestamp"])
    path = src.root / rel
    if path not in videos:
        videos.clear()  # one file per key at a time keeps memory bounded
        videos[path] = decode_video(path)
    frames, times = videos[path]
    ts = _column(table, "timestamp", where).astype(np.float64) if "timestamp" in table.column_names \
        else np.arange(n) / fps
    return _frames_at(path, frames, times, start + ts, fps)


def _resize(images: np.ndarray, size: int) -> np.ndarray:
    """u8[T, H, W, 3] -> u8[T, size, size, 3] (antialiased bilinear)."""
    if images.shape[1:3] == (size, size):
        return images
    import jax

    out = jax.image.resize(np.asarray(images, np.float32), (len(images), size, size, 3),
                           "linear", antialias=True)
    return np.clip(np.rint(np.asarray(out)), 0, 255).astype(np.uint8)


def _stage_phrases_per_frame(src: _Source, table, where) -> list[str]:
    cols = table.column_names
    if SUBTASK_INDEX in cols and (src.root / "meta/subtasks.parquet").is_file():
        names = _read_index_table(src.root / "meta/subtasks.parquet", "subtask", SUBTASK_INDEX)
        idx, what = _column(table, SUBTASK_INDEX, where), "meta/subtasks.parquet"
    elif STAGE_ANNOTATION in cols:
        names, idx, what = src.tasks, _column(table, STAGE_ANNOTATION, where), "meta/tasks.jsonl"
    else:
        raise InputError(f"{where}: no stage annotation: the study needs a per-frame stage phrase, "
                         f"as a {SUBTASK_INDEX!r} column with meta/subtasks.parquet (LeRobot v3) "
                         f"or a {STAGE_ANNOTATION!r} column into meta/tasks.jsonl (GR00T v2.1)")
    idx = np.asarray(idx, np.int64)
    if idx.min() < 0 or idx.max() >= len(names) or any(names[i] is None for i in set(idx.tolist())):
        raise InputError(f"{where}: stage index {int(idx.max())} has no phrase in {what} "
                         f"({len(names)} rows)")
    return [names[i] for i in idx]


def _libero_task_ids() -> dict[str, int]:
    from stagejax.sim import TASKS

    return {_norm_text(t.language): i for i, t in enumerate(TASKS)}


def _norm_text(s: str) -> str:
    return " ".join(str(s).lower().replace("_", " ").split()).rstrip(".")


def import_lerobot(src_dir, demos_dir, cfg, *, image_keys=None, log=print) -> dict:
    """Read a LeRobot dataset (v2.1 or v3) as the fine-tuning demos of `cfg`'s tasks
    (`_import`). What the checks above do not foresee in a damaged dataset (a field of
    another type deep in a parquet row, ...) is still an error naming the dataset, not a
    traceback."""
    try:
        return _import(src_dir, demos_dir, cfg, image_keys=image_keys, log=log)
    except StagejaxError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OSError) as e:
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            raise  # the CLI's disk-full message
        raise InputError(f"--from-lerobot {src_dir}: malformed dataset ({type(e).__name__}: "
                         f"{e})") from None
    except Exception as e:  # noqa: BLE001 - pyarrow's and PyAV's own error classes
        if type(e).__module__.split(".")[0] not in ("pyarrow", "av"):
            raise
        raise InputError(f"--from-lerobot {src_dir}: unreadable dataset ({e})") from None


def _import(src_dir, demos_dir, cfg, *, image_keys=None, log=print) -> dict:
    """Read a LeRobot dataset (v2.1 or v3) as the fine-tuning demos of `cfg`'s tasks.

    Writes into `demos_dir`: task{N}.npz (the contract's fields; `stage` is the canonical
    index of each frame's phrase, `init_index` -1), annotations.json (stages from the
    per-frame phrases), norm_stats.json (first `data.demos_per_task` demos of each task),
    manifest.json and summary.json. Episodes of tasks outside `cfg.data.tasks` are skipped.
    Returns the manifest."""
    from stagejax.data import demos as demos_mod

    src = _open_source(src_dir)
    fps = src.info.get("fps")
    if fps is None or abs(float(fps) - cfg.sim.control_hz) > 1e-6:
        raise InputError(f"{src.root}/meta/info.json: fps {fps}; the study's control rate is "
                         f"{cfg.sim.control_hz:g} Hz (sim.control_hz): actions at another rate "
                         "would not mean the same motion")
    fps = int(round(float(fps)))
    keys = _video_keys(src.info, image_keys)
    libero = _libero_task_ids()
    wanted = tuple(getattr(cfg.data, "tasks", None) or range(NUM_TASKS))
    res = cfg.camera.resolution
    extra = {}
    if (src.root / EXTRA_META).is_file():
        extra = {t["task"]: t["phrases"] for t in _read_json(src.root / EXTRA_META).get("tasks", [])}
    per_task: dict[int, dict] = {}
    unknown, videos = set(), [{}, {}]
    for ep, table, path in _episode_tables(src):
        where = f"{path} (episode {ep['episode_index']})"
        ti = _column(table, "task_index", where).astype(np.int64)
        if len(ti) == 0:
            continue
        if len(set(ti.tolist())) != 1 or not 0 <= ti[0] < len(src.tasks):
            raise InputError(f"{where}: task_index must be one task of meta/tasks per episode, got "
                             f"{sorted(set(ti.tolist()))}")
        instruction = src.tasks[int(ti[0])]
        tid = libero.get(_norm_text(instruction))
        if tid is None:
            unknown.add(instruction)
            continue
        if tid not in wanted:
            continue
        imgs = [_resize(_episode_images(src, ep, table, k, fps, videos[c], where), res)
                for c, k in enumerate(keys)]
        rec = per_task.setdefault(tid, {"task": instruction, "images": [], "state": [],
                                        "action": [], "phrases": []})
        rec["images"].append(np.stack(imgs, axis=1))
        rec["state"].append(_vectors(table, "observation.state", STATE_DIM, where))
        rec["action"].append(_vectors(table, "action", ACTION_DIM, where))
        rec["phrases"].append(_stage_phrases_per_frame(src, table, where))
    if unknown:
        log(f"[demos] skipped episodes of {len(unknown)} instruction(s) that are not LIBERO-10 "
            f"tasks: {sorted(unknown)[:3]}")
    missing = [t for t in wanted if t not in per_task]
    if missing:
        raise UnknownTaskError(f"{src.root}: no episodes of task(s) {missing} (data.tasks = "
                               f"{list(wanted)}); choose the tasks it has with --set data.tasks=...")
    short = {t: len(per_task[t]["state"]) for t in wanted
             if len(per_task[t]["state"]) < cfg.data.demos_per_task}
    if short:
        raise InputError(f"{src.root}: episodes per task {short} are fewer than "
                         f"data.demos_per_task = {cfg.data.demos_per_task}; lower it with "
                         f"--set data.demos_per_task=N")

    demos_dir = Path(demos_dir)
    demos_dir.mkdir(parents=True, exist_ok=True)
    ann_in, states, actions, manifest_tasks, summary = {}, [], [], {}, []
    for tid in wanted:
        rec = per_task[tid]
        phrases = list(extra.get(rec["task"], []))
        for seq in rec["phrases"]:  # canonical order: meta/stagejax.json, else first appearance
            for p in seq:
                if p not in phrases:
                    phrases.append(p)
        canon = [np.asarray([phrases.index(p) + 1 for p in seq], np.int32) for seq in rec["phrases"]]
        lengths = np.array([len(s) for s in rec["state"]], np.int64)
        demos_mod.atomic_savez(demo_path(demos_dir, tid),
                               images=np.concatenate(rec["images"]).astype(np.uint8),
                               state=np.concatenate(rec["state"]).astype(np.float32),
                               action=np.concatenate(rec["action"]).astype(np.float32),
                               stage=np.concatenate(canon).astype(np.int32),
                               episode_start=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
                               episode_length=lengths,
                               init_index=np.full(len(lengths), -1, np.int64),
                               task_id=np.int32(tid))
        ann_in[tid] = (demos_mod.task_language(tid), phrases, canon)
        n = cfg.data.demos_per_task
        states.append(np.concatenate(rec["state"][:n]))
        actions.append(np.concatenate(rec["action"][:n]))
        manifest_tasks[str(tid)] = {"task_id": tid, "task": demos_mod.task_language(tid),
                                    "file": f"task{tid}.npz", "demos": len(lengths),
                                    "frames": int(lengths.sum()), "lengths": lengths.tolist()}
        summary.append({"task_id": tid, "task": demos_mod.task_language(tid),
                        "expert_success_sampled": float("nan"),
                        "expert_success_libero_init": float("nan"),
                        "mean_length": float(lengths.mean()), "discarded": 0})
    ann = ann_lib.build(ann_in, fps=fps, k_max=cfg.data.k_max)
    ann_lib.save(demos_dir / "annotations.json", ann)
    NormStats.compute(np.concatenate(states), np.concatenate(actions)).save(demos_dir / "norm_stats.json")
    manifest = {"format": demos_mod.FORMAT, "config_hash": demos_mod.demo_config_hash(cfg),
                "source": {"lerobot": str(src.root.resolve()), "codebase_version": src.version,
                           "episodes": len(src.episodes)},
                "tasks": manifest_tasks,
                "counts": {"tasks": len(wanted), "demos": sum(m["demos"] for m in manifest_tasks.values()),
                           "frames": sum(m["frames"] for m in manifest_tasks.values()),
                           "training_demos_per_task": cfg.data.demos_per_task},
                "annotations": None}
    atomic_write_json(demos_dir / "manifest.json", manifest)
    atomic_write_json(demos_dir / "summary.json", summary)
    log(f"[demos] imported {manifest['counts']['demos']} demos ({manifest['counts']['frames']} "
        f"frames) of tasks {list(wanted)} from {src.root} (LeRobot {src.version}); stages per "
        f"task: {', '.join(f'{t}: {len(ann.task(t).phrases)}' for t in wanted)}")
    return manifest
