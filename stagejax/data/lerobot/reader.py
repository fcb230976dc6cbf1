"""Import: a LeRobot dataset (v2.1 or v3, ours or one LeRobot wrote itself) read back into a
demos folder (`import_lerobot`): instructions matched to LIBERO-10's tasks, per-frame stage
phrases made into annotations, images decoded (`decode_video`) and resized to the config's
camera resolution."""

from __future__ import annotations

import errno
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from stagejax._host import read_json
from stagejax.data import annotations as ann_lib
from stagejax.data import demos as demos_mod
from stagejax.data.dataset import (ACTION_DIM, STATE_DIM, NormStats, atomic_write_data_json,
                                   demo_path)
from stagejax.data.lerobot.schema import (CHUNKS_SIZE, EXTRA_META, IMAGE_KEYS,
                                          LANGUAGE_PERSISTENT, STAGE_ANNOTATION, STAGE_CANONICAL,
                                          SUBTASK_INDEX, SUBTASK_STYLE, SUBTASKS_PATH,
                                          V3_DATA_PATH, V3_VIDEO_PATH, V21_DATA_PATH,
                                          V21_VIDEO_PATH, pyarrow_modules, pyav)
from stagejax.errors import InputError, StagejaxError, UnknownTaskError
from stagejax.sim import TASKS
from stagejax.task_registry import NUM_TASKS


def decode_video(path) -> tuple[np.ndarray, np.ndarray]:
    """(frames u8[N, H, W, 3], timestamps f64[N] in seconds) of an mp4."""
    av = pyav()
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


@dataclass(frozen=True)
class _Source:
    """One LeRobot dataset on disk, as the importer sees it."""

    root: Path
    version: str  # "v2.1" | "v3.0"
    info: dict
    tasks: list  # task_index -> instruction
    episodes: list  # dicts: episode_index, length, (+ v3 file/timestamp columns)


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


def _read_parquet(path, what: str = "", keep=None, rows: bool = False):
    """The table in `path` (the columns whose name passes `keep`, all without it; its rows as
    dicts with `rows`); a damaged file (pyarrow's errors, bad UTF-8 in a name or a value, a
    length field that asks for more memory than there is) is an InputError naming it, not a
    traceback."""
    pa, pq = pyarrow_modules()
    try:
        columns = None if keep is None else [c for c in pq.read_schema(path).names if keep(c)]
        table = pq.read_table(path, columns=columns)
        table.column_names  # noqa: B018 (decoded here, so that bad UTF-8 in one fails here)
        return table.to_pylist() if rows else table
    except (OSError, ValueError, MemoryError, pa.lib.ArrowException) as e:
        raise InputError(f"{path}: cannot read{what} ({type(e).__name__}: {e})") from None


def _numbered(pairs, path, field: str) -> list:
    """[(index, name)] -> the list `names[index]`. The index must number the rows (an int in
    0..rows - 1, as LeRobot writes it): one flipped byte can make it 2**56, and a list that
    long is a MemoryError, not a message."""
    pairs = list(pairs)
    out = [None] * len(pairs)
    for i, name in pairs:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(pairs):
            raise InputError(f"{path}: {field} {i!r} does not number one of its {len(pairs)} "
                             f"rows (0..{len(pairs) - 1}); the file is damaged")
        out[i] = name
    return out


def _read_index_table(path, index_col: str, value_col: str) -> list[str]:
    """Rows of tasks.parquet / subtasks.parquet as a list: value -> string."""
    pa, _ = pyarrow_modules()
    t = _read_parquet(path)
    cols = t.column_names
    name_col = index_col if index_col in cols else "__index_level_0__"
    if value_col not in cols or name_col not in cols:
        raise InputError(f"{path}: expected columns {value_col!r} and {index_col!r} "
                         f"(the index), found {cols}")
    try:  # a flipped byte in a string column is bad UTF-8 here, not at the read
        names, idx = t.column(name_col).to_pylist(), t.column(value_col).to_pylist()
    except (ValueError, pa.lib.ArrowException) as e:
        raise InputError(f"{path}: cannot read ({type(e).__name__}: {e})") from None
    return _numbered(zip(idx, names), path, value_col)


def _open_source(src) -> _Source:
    root = Path(src)
    if not root.is_dir():
        raise InputError(f"--from-lerobot {root}: no such folder")
    info = read_json(root / "meta/info.json", InputError, "not a LeRobot dataset?", kind=dict)
    _check_info(info, root / "meta/info.json")
    version = str(info.get("codebase_version", ""))
    if version.startswith("v2"):
        tasks_rows = _read_jsonl(root / "meta/tasks.jsonl", {"task_index": int, "task": str})
        tasks = _numbered(((r["task_index"], r["task"]) for r in tasks_rows),
                          root / "meta/tasks.jsonl", "task_index")
        episodes = _read_jsonl(root / "meta/episodes.jsonl", {"episode_index": int})
    elif version.startswith("v3"):
        tasks = _read_index_table(root / "meta/tasks.parquet", "task", "task_index")
        files = sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise InputError(f"{root}/meta/episodes: no episode parquet files")
        episodes = []
        for f in files:
            episodes += _read_parquet(f, keep=lambda c: not c.startswith("stats/"), rows=True)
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
    info, root = srcs.info, srcs.root
    cache = {}
    for ep in srcs.episodes:
        e = int(ep["episode_index"])
        if srcs.version.startswith("v2"):
            rel = info.get("data_path", V21_DATA_PATH).format(
                episode_chunk=e // int(info.get("chunks_size", CHUNKS_SIZE)), episode_index=e)
            path = root / rel
            table = _read_parquet(path, f" episode {e}")
        else:
            rel = info.get("data_path", V3_DATA_PATH).format(
                chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))
            path = root / rel
            if path not in cache:
                cache.clear()
                cache[path] = _read_parquet(path)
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
            from PIL import Image  # optional extra: Pillow (LeRobot's image datasets)
        except ImportError:
            raise InputError(f"{where}: {key} holds encoded images; reading them needs Pillow") from None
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
    out = jax.image.resize(np.asarray(images, np.float32), (len(images), size, size, 3),
                           "linear", antialias=True)
    return np.clip(np.rint(np.asarray(out)), 0, 255).astype(np.uint8)


def _frame_times(table, fps, where) -> np.ndarray:
    """f32[n]: each frame's `timestamp` (frame_index / fps where the column is missing)."""
    if "timestamp" in table.column_names:
        return _column(table, "timestamp", where).astype(np.float32)
    return (np.arange(table.num_rows) / fps).astype(np.float32)


def _active_subtasks(table, fps, where) -> list[str] | None:
    """Each frame's active `subtask` phrase from LeRobot's `language_persistent` column (the
    row of style "subtask" with the latest timestamp <= the frame's, as LeRobot's
    active_at(t, style="subtask") picks it), or None when the episode has no subtask rows."""
    cells = table.column(LANGUAGE_PERSISTENT).to_pylist()
    times = _frame_times(table, fps, where)
    resolved: dict[tuple, tuple[np.ndarray, list[str]]] = {}
    out = []
    for i, cell in enumerate(cells):
        rows = tuple((float(r["timestamp"]), str(r["content"])) for r in (cell or [])
                     if isinstance(r, dict) and r.get("style") == SUBTASK_STYLE
                     and r.get("timestamp") is not None and r.get("content") is not None)
        if not rows:
            if out:
                raise InputError(f"{where}: frame {i} has no {SUBTASK_STYLE!r} rows in "
                                 f"{LANGUAGE_PERSISTENT!r}, earlier frames have")
            continue
        if rows not in resolved:
            order = sorted(rows)
            stamps = np.asarray([t for t, _ in order], np.float32)
            if len(set(stamps.tolist())) != len(stamps):
                raise InputError(f"{where}: {LANGUAGE_PERSISTENT!r} has two {SUBTASK_STYLE!r} "
                                 f"rows at one timestamp (which is active is ambiguous)")
            resolved[rows] = (stamps, [p for _, p in order])
        stamps, phrases = resolved[rows]
        j = int(np.searchsorted(stamps, times[i], side="right")) - 1
        if j < 0:
            raise InputError(f"{where}: frame {i} (t = {float(times[i]):.4f} s) is before the first "
                             f"{SUBTASK_STYLE!r} row of {LANGUAGE_PERSISTENT!r} "
                             f"(t = {float(stamps[0]):.4f} s): it has no stage")
        out.append(phrases[j])
    if not out:
        return None
    if len(out) != len(cells):
        raise InputError(f"{where}: only {len(out)} of {len(cells)} frames have {SUBTASK_STYLE!r} "
                         f"rows in {LANGUAGE_PERSISTENT!r}")
    return out


def _stage_phrases_per_frame(src: _Source, table, fps, where) -> list[str]:
    """The stage phrase of every frame, from (in this order) LeRobot's language columns,
    the older `subtask_index` + meta/subtasks.parquet, or GR00T's stage annotation column."""
    cols = table.column_names
    if LANGUAGE_PERSISTENT in cols:
        phrases = _active_subtasks(table, fps, where)
        if phrases is not None:
            return phrases
    if SUBTASK_INDEX in cols and (src.root / SUBTASKS_PATH).is_file():
        names = _read_index_table(src.root / SUBTASKS_PATH, "subtask", SUBTASK_INDEX)
        idx, what = _column(table, SUBTASK_INDEX, where), SUBTASKS_PATH
    elif STAGE_ANNOTATION in cols:
        what = "meta/tasks.jsonl" if src.version.startswith("v2") else "meta/tasks.parquet"
        names, idx = src.tasks, _column(table, STAGE_ANNOTATION, where)
    else:
        raise InputError(f"{where}: no stage annotation: the study needs a per-frame stage phrase, "
                         f"as {SUBTASK_STYLE!r} rows of a {LANGUAGE_PERSISTENT!r} column (LeRobot "
                         f"v3), a {SUBTASK_INDEX!r} column with {SUBTASKS_PATH} (older LeRobot v3) "
                         f"or a {STAGE_ANNOTATION!r} column into meta/tasks (GR00T v2.1)")
    idx = np.asarray(idx, np.int64)
    if idx.min() < 0 or idx.max() >= len(names) or any(names[i] is None for i in set(idx.tolist())):
        raise InputError(f"{where}: stage index {int(idx.max())} has no phrase in {what} "
                         f"({len(names)} rows)")
    return [names[i] for i in idx]


def _canonical_order(extra_phrases, sequences, canonical, where) -> list[str]:
    """A task's canonical phrases: meta/stagejax.json's when given; else ordered by the
    `stage_canonical_index` column (which survives LeRobot's edits); phrases neither names
    follow in order of first appearance."""
    phrases = list(extra_phrases)
    if not phrases and canonical:
        index_of: dict[str, int] = {}
        for seq, idx in zip(sequences, canonical):
            for p, c in zip(seq, idx.tolist()):
                if index_of.setdefault(p, c) != c:
                    raise InputError(f"{where}: column {STAGE_CANONICAL!r} gives the phrase {p!r} "
                                     f"two indices ({index_of[p]} and {c})")
        by_index: dict[int, str] = {}
        for p, c in index_of.items():
            if by_index.setdefault(c, p) != p:
                raise InputError(f"{where}: column {STAGE_CANONICAL!r} gives index {c} to two "
                                 f"phrases ({by_index[c]!r} and {p!r})")
        phrases = [by_index[c] for c in sorted(by_index)]
    for seq in sequences:
        for p in seq:
            if p not in phrases:
                phrases.append(p)
    return phrases


def _libero_task_ids() -> dict[str, int]:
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
        meta = read_json(src.root / EXTRA_META, InputError, kind=dict)
        extra = {t["task"]: t["phrases"] for t in meta.get("tasks", [])}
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
                                        "action": [], "phrases": [], "canonical": []})
        rec["images"].append(np.stack(imgs, axis=1))
        rec["state"].append(_vectors(table, "observation.state", STATE_DIM, where))
        rec["action"].append(_vectors(table, "action", ACTION_DIM, where))
        rec["phrases"].append(_stage_phrases_per_frame(src, table, fps, where))
        if STAGE_CANONICAL in table.column_names:
            rec["canonical"].append(_column(table, STAGE_CANONICAL, where).astype(np.int64))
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
        canonical = rec["canonical"] if len(rec["canonical"]) == len(rec["phrases"]) else []
        phrases = _canonical_order(extra.get(rec["task"], []), rec["phrases"], canonical,
                                   f"{src.root} (task {tid})")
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
    atomic_write_data_json(demos_dir / "manifest.json", manifest)
    atomic_write_data_json(demos_dir / "summary.json", summary)
    log(f"[demos] imported {manifest['counts']['demos']} demos ({manifest['counts']['frames']} "
        f"frames) of tasks {list(wanted)} from {src.root} (LeRobot {src.version}); stages per "
        f"task: {', '.join(f'{t}: {len(ann.task(t).phrases)}' for t in wanted)}")
    return manifest
