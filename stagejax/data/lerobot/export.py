"""Export: every demonstration of a run's demos folder (one episode each) as a LeRobot
dataset, v2.1 (GR00T's layout) or v3 (current LeRobot); `export` builds it in a temp folder
and moves it into place. The videos go through `sim.video.Mp4Writer` (`encode_video`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from stagejax._host import building
from stagejax.data import annotations as ann_lib
from stagejax.data.dataset import ACTION_DIM, STATE_DIM, demo_path, read_task_file, z_value
from stagejax.data.lerobot.schema import (ACTION_NAMES, CAMERAS, CHUNKS_SIZE, CODEBASE_VERSION,
                                          EXTRA_FORMAT, EXTRA_HINT, EXTRA_META, FORMATS,
                                          IMAGE_KEYS, LANGUAGE_EVENTS, LANGUAGE_PERSISTENT,
                                          LANGUAGE_ROLE, PIX_FMTS, QUANTILES, ROBOT_TYPE,
                                          STAGE_ANNOTATION, STAGE_CANONICAL, STAGE_INDEX,
                                          STAGE_PROGRESS, STAGE_STATE, STATE_NAMES, SUBTASK_STYLE,
                                          TASK_ANNOTATION, V3_DATA_PATH, V3_VIDEO_PATH,
                                          V21_DATA_PATH, V21_VIDEO_PATH, VIDEO_CRF, VIDEO_GOP,
                                          VIDEO_PRESET, pyarrow_modules, pyav)
from stagejax.data.stages import K_MAX
from stagejax.errors import InputError
from stagejax.sim import video as sim_video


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


def quantile_key(q: float) -> str:
    """LeRobot's name of a quantile stat: 0.01 -> "q01", 0.5 -> "q50"."""
    return f"q{int(round(q * 100)):02d}"


def _vector_stats(x: np.ndarray) -> dict:
    """min/max/mean/std and the quantiles of each dimension (numpy's linear quantiles)."""
    x = np.asarray(x, np.float64)
    x = x.reshape(len(x), -1)
    out = {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
           "std": x.std(0).tolist()}
    for q in QUANTILES:
        out[quantile_key(q)] = np.quantile(x, q, axis=0).tolist()
    out["count"] = [int(len(x))]
    return out


def image_histogram(frames: np.ndarray) -> np.ndarray:
    """i64[3, 256]: how many pixels of each channel have each value (u8[..., 3] frames).
    Exact stats of any set of frames follow from the sum of their histograms."""
    flat = np.asarray(frames, np.uint8).reshape(-1, 3)
    return np.stack([np.bincount(flat[:, c], minlength=256) for c in range(3)]).astype(np.int64)


def _sorted_value(cum: np.ndarray, i: np.ndarray) -> np.ndarray:
    """The i-th smallest pixel value (zero-based) of a channel with cumulative counts `cum`."""
    return np.searchsorted(cum, i, side="right").astype(np.float64)


def _image_stats(hist: np.ndarray, n_frames: int) -> dict:
    """LeRobot's image stats from a histogram: per channel, pixel values in [0, 1], shape
    (3, 1, 1); quantiles as numpy's linear method gives them on the pixels themselves."""
    levels = np.arange(256, dtype=np.float64)
    n = hist.sum(1).astype(np.float64)
    mean = (hist * levels).sum(1) / n
    std = np.sqrt((hist * (levels[None] - mean[:, None]) ** 2).sum(1) / n)
    stats = {"min": np.argmax(hist > 0, axis=1).astype(np.float64),
             "max": 255.0 - np.argmax(hist[:, ::-1] > 0, axis=1), "mean": mean, "std": std}
    for q in QUANTILES:
        vals = []
        for c in range(3):
            cum = np.cumsum(hist[c])
            h = (n[c] - 1) * q
            lo = np.floor(h)
            v_lo, v_hi = _sorted_value(cum, lo), _sorted_value(cum, min(lo + 1, n[c] - 1))
            vals.append(v_lo + (h - lo) * (v_hi - v_lo))
        stats[quantile_key(q)] = np.asarray(vals)
    nest = lambda v: [[[float(c) / 255.0]] for c in v]  # noqa: E731
    out = {k: nest(v) for k, v in stats.items()}
    out["count"] = [int(n_frames)]
    return out


def _frame_stats(cols: dict, hists: Sequence[np.ndarray], n_frames: int) -> dict:
    out = {k: _vector_stats(v) for k, v in cols.items() if np.asarray(v).dtype.kind in "fiu"}
    for key, hist in zip(IMAGE_KEYS, hists):
        out[key] = _image_stats(hist, n_frames)
    return out


def encode_video(path, frames: np.ndarray, fps: int, pix_fmt: str = "yuv444p",
                 keyframes: Sequence[int] = (0,)) -> dict:
    """Frames u8[T, H, W, 3] as an H.264 mp4 (frame i at i / fps), with a keyframe at each
    of `keyframes` (episode starts: LeRobot's edit tools then cut there by copying packets,
    losslessly); returns the video info fields LeRobot's info.json records, the encoder
    settings included (video.g, video.crf, ...: what its tools re-encode with)."""
    pyav()  # the lerobot extra's message
    if pix_fmt not in PIX_FMTS:
        raise InputError(f"video pix_fmt {pix_fmt!r}: choose one of {PIX_FMTS}")
    frames = np.asarray(frames, np.uint8)
    T, H, W, _ = frames.shape
    if pix_fmt == "yuv420p" and (H % 2 or W % 2):
        raise InputError(f"{path}: yuv420p needs even image sizes, got {H}x{W}")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    # crf 0 + yuv444p: only the RGB<->YUV rounding is lost. A short GOP keeps seeking to any
    # frame cheap, as LeRobot's own encoder settings do.
    crf = VIDEO_CRF[pix_fmt]
    writer = sim_video.Mp4Writer(path, fps, W, H, "libx264", pix_fmt=pix_fmt, hint=EXTRA_HINT,
                                 options={"crf": str(crf), "g": str(VIDEO_GOP),
                                          "preset": VIDEO_PRESET})
    starts = set(int(k) for k in keyframes)
    for i in range(T):
        writer.write(frames[i], keyframe=i in starts)
    writer.close()
    return {"video.height": H, "video.width": W, "video.codec": "h264", "video.pix_fmt": pix_fmt,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False,
            "video.g": VIDEO_GOP, "video.crf": crf, "video.preset": VIDEO_PRESET,
            "video.fast_decode": 0, "video.extra_options": {}, "video.video_backend": "pyav"}


def _features(fmt: str, height: int, width: int, video_info: dict) -> dict:
    vec = lambda n, names, dt="float32": {"dtype": dt, "shape": [n], "names": list(names)}  # noqa: E731
    scalar = lambda dt: {"dtype": dt, "shape": [1], "names": None}  # noqa: E731
    f = {key: {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
               "info": dict(video_info)} for key in IMAGE_KEYS}
    f["observation.state"] = vec(STATE_DIM, STATE_NAMES)
    f["action"] = vec(ACTION_DIM, ACTION_NAMES)
    # z is one value per frame: a shape-(1,) feature, which LeRobot stores (and its v2.1 -> v3
    # converter casts) as a scalar; GR00T N1.6's loader stacks scalar cells into (T, 1)
    f[STAGE_STATE] = scalar("float32")
    f[STAGE_INDEX] = scalar("int64")
    f[STAGE_PROGRESS] = scalar("float32")
    f[STAGE_CANONICAL] = scalar("int64")
    if fmt == "lerobot-v2.1":
        f[TASK_ANNOTATION] = scalar("int64")
        f[STAGE_ANNOTATION] = scalar("int64")
    for name, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                     ("index", "int64"), ("task_index", "int64")):
        f[name] = scalar(dt)
    if fmt == "lerobot-v3":  # LeRobot's language_feature_info()
        f[LANGUAGE_PERSISTENT] = {"dtype": "language", "shape": [1], "names": None}
        f[LANGUAGE_EVENTS] = {"dtype": "language", "shape": [1], "names": None}
    return f


def _frame_columns(ep: DemoEpisode, episode_index: int, first_index: int, task_index: int,
                   fps: int, k_max: int) -> dict:
    n = ep.length
    k, _ = ann_lib.frame_stages(ep.stages, n)
    canonical = np.zeros(n, np.int64)
    for s in ep.stages:
        canonical[s.begin:s.end] = s.canonical_index
    return {
        "observation.state": ep.state.astype(np.float32),
        "action": ep.action.astype(np.float32),
        STAGE_STATE: np.asarray(z_value(k, k_max), np.float32).reshape(n),
        STAGE_INDEX: k.astype(np.int64),
        STAGE_PROGRESS: ann_lib.progress_targets(ep.stages, n).astype(np.float32),
        STAGE_CANONICAL: canonical,
        "timestamp": frame_timestamps(n, fps),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, episode_index, np.int64),
        "index": np.arange(first_index, first_index + n, dtype=np.int64),
        "task_index": np.full(n, task_index, np.int64),
    }


def frame_timestamps(n: int, fps: int) -> np.ndarray:
    """f32[n]: frame i at i / fps, as the parquet's `timestamp` column stores it."""
    return (np.arange(n) / fps).astype(np.float32)


def _arrow_table(cols: dict, features: dict):
    pa, _ = pyarrow_modules()
    arrays, names = [], []
    for name, v in cols.items():
        v = np.asarray(v)
        typ = pa.float32() if features[name]["dtype"] == "float32" else pa.int64()
        if v.ndim == 2:
            flat = pa.array(v.reshape(-1), type=typ)
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, v.shape[1]))
        else:
            arrays.append(pa.array(v, type=typ))
        names.append(name)
    return pa.Table.from_arrays(arrays, names=names)


def _language_fields(pa, with_timestamp: bool) -> list:
    """The row fields of LeRobot's language columns (lerobot.datasets.language): {role,
    content, style, timestamp (persistent rows only), camera, tool_calls}."""
    json_t = pa.json_() if hasattr(pa, "json_") else pa.string()
    fields = [pa.field("role", pa.string(), nullable=False), pa.field("content", pa.string()),
              pa.field("style", pa.string()), pa.field("timestamp", pa.float32(), nullable=False),
              pa.field("camera", pa.string()), pa.field("tool_calls", pa.list_(json_t))]
    return [f for f in fields if with_timestamp or f.name != "timestamp"]


def stage_language_rows(stages, fps: int) -> list[dict]:
    """An episode's `language_persistent` rows: one `subtask` row per stage, stamped with the
    time of its first frame, so that LeRobot's active_at(t, style="subtask") is the stage
    phrase of the frame at t. (LeRobot's annotator writes the same, role "assistant".)"""
    return [{"role": LANGUAGE_ROLE, "content": s.phrase, "style": SUBTASK_STYLE,
             "timestamp": float(np.float32(s.begin / fps)), "camera": None, "tool_calls": None}
            for s in stages]


def _with_language(table, rows: list[dict]):
    """`table` plus the two language columns: the episode's persistent rows on every frame
    (LeRobot broadcasts them so), no events. Built from arrays: pyarrow cannot convert
    Python values to its JSON type (tool_calls, always null here)."""
    pa, _ = pyarrow_modules()
    n, k = table.num_rows, len(rows)
    fields = _language_fields(pa, with_timestamp=True)
    values = []
    for f in fields:
        if f.name == "tool_calls":
            values.append(pa.nulls(n * k, type=f.type))
        else:
            values.append(pa.array([r[f.name] for r in rows] * n, type=f.type))
    persistent = pa.ListArray.from_arrays(pa.array(np.arange(n + 1) * k, pa.int32()),
                                          pa.StructArray.from_arrays(values, fields=fields))
    event_fields = _language_fields(pa, with_timestamp=False)
    no_events = pa.StructArray.from_arrays([pa.nulls(0, type=f.type) for f in event_fields],
                                           fields=event_fields)
    events = pa.ListArray.from_arrays(pa.array(np.zeros(n + 1), pa.int32()), no_events)
    return table.append_column(LANGUAGE_PERSISTENT, persistent).append_column(LANGUAGE_EVENTS, events)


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
            "creator": {"library": "pyarrow", "version": pyarrow_modules()[0].__version__},
            "pandas_version": "2.2.0"}
    return json.dumps(meta).encode()


def _write_index_table(path, index_col: str, value_col: str, names: Sequence[str]) -> None:
    pa, pq = pyarrow_modules()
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
    pyarrow_modules(), pyav()  # fail before any work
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
        (_export_v21 if fmt == "lerobot-v2.1" else _export_v3)(
            tmp, ann, episodes, fps, H, W, k_max, pix_fmt, log)
        # no absolute path of this machine in a dataset meant to be shared: the demos are
        # named by the config hash their manifest records
        _json(tmp / EXTRA_META, {
            "format": EXTRA_FORMAT, "demos_config_hash": _demos_config_hash(demos_dir),
            "k_max": k_max, "annotation_set": ann.set_name, "cameras": list(CAMERAS),
            "tasks": [{"task_id": t.task_id, "task": t.task, "phrases": list(t.phrases)}
                      for t in ann.tasks]})
    summary = {"format": fmt, "path": str(out_dir), "episodes": len(episodes),
               "frames": int(sum(e.length for e in episodes)), "tasks": len(ann.tasks),
               "fps": fps, "image_size": [H, W]}
    log(f"[export] {fmt}: {summary['episodes']} episodes, {summary['frames']} frames of "
        f"{summary['tasks']} tasks ({H}x{W} px, {fps} fps) -> {out_dir}")
    return summary


def _demos_config_hash(demos_dir: Path):
    """The demos' config hash from their manifest.json, or None (no readable manifest)."""
    try:
        value = json.loads((Path(demos_dir) / "manifest.json").read_text()).get("config_hash")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) else None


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
    _, pq = pyarrow_modules()
    tasks, task_row = _task_table(ann)
    phrases = _stage_rows(episodes)
    # GR00T: language lives in tasks.jsonl; annotation columns hold its row index
    rows = tasks + [p for p in phrases if p not in tasks]
    row_of = {p: i for i, p in enumerate(rows)}
    video_info, eps_meta, eps_stats, all_cols = None, [], [], []
    hists = np.zeros((len(IMAGE_KEYS), 3, 256), np.int64)
    first = 0
    for e, ep in enumerate(episodes):
        chunk = e // CHUNKS_SIZE
        ep_hists = [image_histogram(ep.images[:, c]) for c in range(len(IMAGE_KEYS))]
        for c, key in enumerate(IMAGE_KEYS):
            vpath = root / V21_VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=e)
            video_info = encode_video(vpath, ep.images[:, c], fps, pix_fmt)
            hists[c] += ep_hists[c]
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
        eps_stats.append({"episode_index": e, "stats": _frame_stats(cols, ep_hists, n)})
        all_cols.append(cols)
        first += n
    features = _features("lerobot-v2.1", H, W, video_info)
    _json(root / "meta/info.json", _info("lerobot-v2.1", episodes, len(rows), fps, features))
    _jsonl(root / "meta/tasks.jsonl", [{"task_index": i, "task": t} for i, t in enumerate(rows)])
    _jsonl(root / "meta/episodes.jsonl", eps_meta)
    _jsonl(root / "meta/episodes_stats.jsonl", eps_stats)
    cat = {k: np.concatenate([c[k] for c in all_cols]) for k in all_cols[0]}
    _json(root / "meta/stats.json", _frame_stats(cat, hists, first))
    _json(root / "meta/modality.json", _modality())
    return {}


def _export_v3(root: Path, ann, episodes, fps, H, W, k_max, pix_fmt, log) -> dict:
    pa, pq = pyarrow_modules()
    tasks, task_row = _task_table(ann)
    starts = np.concatenate([[0], np.cumsum([ep.length for ep in episodes])[:-1]])
    video_info = None
    for c, key in enumerate(IMAGE_KEYS):  # all episodes, one after another, in one file
        frames = np.concatenate([ep.images[:, c] for ep in episodes])
        video_info = encode_video(root / V3_VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0),
                                  frames, fps, pix_fmt, keyframes=starts)
    features = _features("lerobot-v3", H, W, video_info)
    dpath = root / V3_DATA_PATH.format(chunk_index=0, file_index=0)
    dpath.parent.mkdir(parents=True, exist_ok=True)
    writer, first, t0, ep_rows, all_cols = None, 0, 0.0, [], []
    hists = np.zeros((len(IMAGE_KEYS), 3, 256), np.int64)
    try:
        for e, ep in enumerate(episodes):
            n = ep.length
            cols = _frame_columns(ep, e, first, task_row[ep.task_id], fps, k_max)
            table = _with_language(_arrow_table(cols, features), stage_language_rows(ep.stages, fps))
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
            ep_hists = [image_histogram(ep.images[:, c]) for c in range(len(IMAGE_KEYS))]
            hists += np.stack(ep_hists)
            for feat, st in _frame_stats(cols, ep_hists, n).items():
                for name, v in st.items():  # image stats stay (3, 1, 1), as LeRobot writes them
                    row[f"stats/{feat}/{name}"] = v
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
    _json(root / "meta/info.json", _info("lerobot-v3", episodes, len(tasks), fps, features))
    cat = {k: np.concatenate([c[k] for c in all_cols]) for k in all_cols[0]}
    _json(root / "meta/stats.json", _frame_stats(cat, hists, first))
    return {}
