"""Contract: data.lerobot — export to LeRobot v2.1 (GR00T) / v3, import back as demos.

The fields checked come from the formats' documentation and lerobot 0.7.1's code, not from
our writer: LeRobot's info.json keys and default features (codebase v3.0: `DatasetInfo`,
`DEFAULT_FEATURES`, meta/episodes columns, tasks parquet indexed by its string; a shape-[1]
feature is a scalar column, `get_hf_features_from_features`), its language columns
(`lerobot.datasets.language`: per-frame `language_persistent` rows {role, content, style,
timestamp, camera, tool_calls}, the active one `active_at(t)` = the latest timestamp <= t),
its stats (`DEFAULT_QUANTILES` -> q01 ... q99, numpy quantiles here), its edit tools' clean
cut (a keyframe at every episode start) and encoder settings (`video.g`, `video.crf`, checked
against x264's own settings string in the stream); GR00T's `getting_started/data_preparation.md`
(v2.1 layout, tasks.jsonl / episodes.jsonl, modality.json start/end slices, annotation columns
index tasks.jsonl) and N1.6's loader (`extract_step_data` stacks a state key's cells with
np.vstack). Values are checked against the demo files and annotations.json read
independently. The demos are made by the pure-JAX stand-in sim of test_demos (seconds); the
real-sim smoke demos are the slow test; the real client is benchmarks/lerobot_roundtrip.py.
"""

import dataclasses
import json
import os
import shutil
import sys

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")

from stagejax.data import annotations as A  # noqa: E402
from stagejax.data import dataset as D  # noqa: E402
from stagejax.data import demos, lerobot  # noqa: E402
from stagejax.errors import InputError, UnknownTaskError  # noqa: E402

from test_demos import _cfg, _recorder  # noqa: E402

TASKS = (5, 9)
FPS = 20  # LIBERO's control rate
LEROBOT_DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
                            "index": "int64", "task_index": "int64"}
V3_INFO_KEYS = ("codebase_version", "fps", "features", "total_episodes", "total_frames",
                "total_tasks", "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb",
                "data_path", "video_path", "robot_type", "splits")
V21_INFO_KEYS = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
                 "total_videos", "total_chunks", "chunks_size", "fps", "splits", "data_path",
                 "video_path", "features")
V3_EPISODE_COLUMNS = ("episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
                      "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
                      "meta/episodes/file_index")
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}  # LeRobot's defaults
PERSISTENT_ROW_FIELDS = ("role", "content", "style", "timestamp", "camera", "tool_calls")


def _textured(images: np.ndarray) -> np.ndarray:
    """Frame- and camera-dependent texture, so that a swapped camera or frame shows."""
    T, C, H, W, _ = images.shape
    t = np.arange(T)[:, None, None, None, None]
    c = np.arange(C)[None, :, None, None, None]
    y = np.arange(H)[None, None, :, None, None]
    x = np.arange(W)[None, None, None, :, None]
    ch = np.arange(3)[None, None, None, None, :]
    v = (7 * x + 11 * y + 3 * t + 90 * c + 50 * ch) % 256
    return v.astype(np.uint8)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = _cfg()
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, tasks=TASKS))
    root = tmp_path_factory.mktemp("run")
    demos_dir = root / "demos"
    demos.generate_demos(cfg, demos_dir, tasks=list(TASKS), recorder=_recorder(cfg), log=lambda m: None)
    for t in TASKS:  # give the stand-in's flat frames a texture
        path = D.demo_path(demos_dir, t)
        data = dict(np.load(path))
        data["images"] = _textured(data["images"])
        demos.atomic_savez(path, **data)
    out = {fmt: root / fmt for fmt in lerobot.FORMATS}
    for fmt, dest in out.items():
        lerobot.export(root, dest, fmt, log=lambda m: None)
    return cfg, demos_dir, out


def _demo_files(demos_dir):
    return {t: D.read_task_file(D.demo_path(demos_dir, t)) for t in TASKS}


def _expected(demos_dir):
    """Per episode, in export order: (task_id, task, frames of the demo, stage spans)."""
    ann = A.load(demos_dir / "annotations.json")
    files = _demo_files(demos_dir)
    eps = []
    for t in ann.tasks:
        f = files[t.task_id]
        for d in t.demos:
            s, n = int(f["episode_start"][d.demo]), int(f["episode_length"][d.demo])
            eps.append((t.task_id, t.task, {k: f[k][s:s + n] for k in ("images", "state", "action")},
                        d.stages))
    return eps


def _decode(path):
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        codec = s.codec_context.name
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    return codec, np.stack(frames)


def _frame_phrases(stages, n):
    out = [None] * n
    for s in stages:
        out[s.begin:s.end] = [s.phrase] * (s.end - s.begin)
    return out


def _active_at(t, rows, style="subtask"):
    """LeRobot's documented rule: the row of `style` with the latest timestamp <= t."""
    live = [r for r in rows if r["style"] == style and r["timestamp"] <= t]
    return max(live, key=lambda r: r["timestamp"])["content"] if live else None


def _scalar_features_are_scalar_columns(feats, table):
    """LeRobot stores a shape-[1] feature as a scalar (datasets.Value), not a list of one."""
    for name, f in feats.items():
        if f["dtype"] in ("video", "image", "language"):
            continue
        typ = table.schema.field(name).type
        if f["shape"] == [1]:
            assert not pa.types.is_list(typ) and not pa.types.is_fixed_size_list(typ), (name, typ)
        else:
            assert pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ), (name, typ)


def _x264_settings(path) -> bytes:
    """The settings string x264 writes into its first SEI ("... keyint=2 ... qp=0")."""
    raw = open(path, "rb").read()
    i = raw.find(b"x264 - core")
    assert i >= 0, f"{path}: no x264 settings in the stream"
    return raw[i:raw.index(b"\x00", i)]


def _keyframe_flags(path):
    """(is_keyframe per packet in decode order, pts per packet) of an mp4's video stream."""
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        pk = [(p.is_keyframe, p.pts) for p in c.demux(s) if p.size]
        return [k for k, _ in pk], [int(round(p * s.time_base * FPS)) for _, p in pk]


def _per_frame_targets(stages, n):
    """Independent p_t and k from the spans: p = (t - b) / (e - b) inside [b, e)."""
    k, p = np.zeros(n, np.int64), np.zeros(n)
    for s in stages:
        t = np.arange(s.begin, s.end)
        k[s.begin:s.end] = s.index
        p[s.begin:s.end] = (t - s.begin) / (s.end - s.begin)
    return k, p


# ----------------------------------------------------------------------------- v3


def test_v3_info_and_layout_follow_lerobot(run):
    cfg, demos_dir, out = run
    root = out["lerobot-v3"]
    info = json.loads((root / "meta/info.json").read_text())
    eps = _expected(demos_dir)
    for key in V3_INFO_KEYS:
        assert key in info, key
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == FPS == cfg.sim.control_hz
    assert info["total_episodes"] == len(eps) == sum(cfg.data.demos_generated for _ in TASKS)
    assert info["total_frames"] == sum(len(e[2]["state"]) for e in eps)
    assert info["splits"] == {"train": f"0:{len(eps)}"}
    feats = info["features"]
    for name, dt in LEROBOT_DEFAULT_FEATURES.items():
        assert feats[name]["dtype"] == dt and feats[name]["shape"] == [1]
    res = cfg.camera.resolution
    for key in ("observation.images.image", "observation.images.wrist_image"):
        f = feats[key]
        assert f["dtype"] == "video" and f["shape"] == [res, res, 3]
        assert f["names"] == ["height", "width", "channels"]
        assert f["info"]["video.height"] == res and f["info"]["video.width"] == res
        assert f["info"]["video.fps"] == FPS and f["info"]["video.codec"] == "h264"
        video = root / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
        codec, frames = _decode(video)
        assert codec == "h264" and frames.shape == (info["total_frames"], res, res, 3)
    assert feats["observation.state"]["shape"] == [8] and len(feats["observation.state"]["names"]) == 8
    assert feats["action"]["shape"] == [7] and len(feats["action"]["names"]) == 7
    for name in ("stage_index", "stage_progress", "stage_canonical_index", "observation.stage_state"):
        assert feats[name]["shape"] == [1]
    for name in ("language_persistent", "language_events"):  # language_feature_info()
        assert feats[name] == {"dtype": "language", "shape": [1], "names": None}
    # the data file holds exactly the non-video features, one row per frame
    data = pq.read_table(root / info["data_path"].format(chunk_index=0, file_index=0))
    assert set(data.column_names) == {n for n, f in feats.items() if f["dtype"] != "video"}
    assert data.num_rows == info["total_frames"]
    assert data.column("index").to_pylist() == list(range(info["total_frames"]))
    _scalar_features_are_scalar_columns(feats, data)
    assert not (root / "meta/subtasks.parquet").exists()  # lerobot >= 0.6 never reads it


def test_video_settings_are_recorded_and_episodes_start_on_keyframes(run):
    """LeRobot's edit tools re-encode with info.json's video.* settings (else crf 30) and cut
    by copying packets only where an episode starts on a keyframe presented in order."""
    _, _, out = run
    root = out["lerobot-v3"]
    info = json.loads((root / "meta/info.json").read_text())
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for key in ("observation.images.image", "observation.images.wrist_image"):
        vi = info["features"][key]["info"]
        video = root / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
        x264 = _x264_settings(video)
        assert f"keyint={vi['video.g']} ".encode() in x264
        assert vi["video.crf"] == 0 and b"qp=0" in x264  # x264 makes crf 0 lossless constant qp 0
        assert vi["video.pix_fmt"] == "yuv444p" and vi["video.preset"] in x264.decode() + "medium"
        for name in ("video.fast_decode", "video.extra_options", "video.video_backend"):
            assert name in vi
        flags, frame_of = _keyframe_flags(video)
        assert frame_of == sorted(frame_of)  # decode order is presentation order (no B-frames)
        for row in episodes:
            start = row["dataset_from_index"]
            assert flags[frame_of.index(start)], f"episode {row['episode_index']} starts at frame " \
                                                 f"{start}, which is not a keyframe"


def test_v3_frames_episodes_tasks_and_stage_language(run):
    cfg, demos_dir, out = run
    root = out["lerobot-v3"]
    data = pq.read_table(root / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    # tasks: the string is the (pandas) index, the integer a column
    task_of = dict(zip(tasks["task_index"], tasks["task"]))
    canonical = {t.task: list(t.phrases) for t in A.load(demos_dir / "annotations.json").tasks}
    frames_image = _decode(root / "videos/observation.images.image/chunk-000/file-000.mp4")[1]
    frames_wrist = _decode(root / "videos/observation.images.wrist_image/chunk-000/file-000.mp4")[1]
    eps = _expected(demos_dir)
    assert len(episodes) == len(eps)
    for e, (row, (tid, task, arr, stages)) in enumerate(zip(episodes, eps)):
        for col in V3_EPISODE_COLUMNS:
            assert col in row, col
        n = len(arr["state"])
        a, b = row["dataset_from_index"], row["dataset_to_index"]
        assert row["episode_index"] == e and row["length"] == n == b - a and row["tasks"] == [task]
        key = "videos/observation.images.image"
        assert row[f"{key}/from_timestamp"] == pytest.approx(a / FPS)
        assert row[f"{key}/to_timestamp"] == pytest.approx(b / FPS)
        sl = slice(a, b)
        np.testing.assert_array_equal(np.array(data["observation.state"][sl], np.float32), arr["state"])
        np.testing.assert_array_equal(np.array(data["action"][sl], np.float32), arr["action"])
        assert set(data["episode_index"][sl]) == {e}
        assert data["frame_index"][sl] == list(range(n))
        np.testing.assert_allclose(data["timestamp"][sl], np.arange(n) / FPS, atol=1e-6)
        assert {task_of[i] for i in data["task_index"][sl]} == {task}
        k, p = _per_frame_targets(stages, n)
        np.testing.assert_array_equal(data["stage_index"][sl], k)
        np.testing.assert_allclose(data["stage_progress"][sl], p, atol=1e-6)
        z = 2 * (k - 1) / (6 - 1) - 1  # the study's z with K_max = 6
        np.testing.assert_allclose(data["observation.stage_state"][sl], z, atol=1e-6)
        # the stages as LeRobot's language columns: the episode's rows on every frame
        # (byte-identical), one subtask row per stage at its first frame, no events; the
        # active row at each frame's timestamp is that frame's stage phrase
        rows = data["language_persistent"][a]
        assert all(r == rows for r in data["language_persistent"][sl])
        assert all(ev == [] for ev in data["language_events"][sl])
        assert [(r["content"], r["timestamp"]) for r in rows] == \
            [(s.phrase, pytest.approx(s.begin / FPS, abs=1e-6)) for s in stages]
        for r in rows:
            assert tuple(r) == PERSISTENT_ROW_FIELDS and r["style"] == "subtask"
            assert r["role"] == "assistant" and r["camera"] is None and r["tool_calls"] is None
        active = [_active_at(t, rows) for t in data["timestamp"][sl]]
        assert active == _frame_phrases(stages, n)
        assert data["stage_canonical_index"][sl] == [canonical[task].index(p) + 1 for p in active]
        # videos: the demo's frames, camera 0 -> image, 1 -> wrist (H.264, within rounding)
        assert np.abs(frames_image[sl].astype(int) - arr["images"][:, 0]).max() <= 2
        assert np.abs(frames_wrist[sl].astype(int) - arr["images"][:, 1]).max() <= 2


def _reference_stats(state, action, images):
    """{feature: {stat: value}} computed here with numpy (float64, linear quantiles)."""
    out = {}
    for name, x in (("observation.state", state), ("action", action)):
        x = np.asarray(x, np.float64)
        out[name] = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0),
                     **{k: np.quantile(x, q, axis=0) for k, q in QUANTILES.items()}}
    for c, key in enumerate(("observation.images.image", "observation.images.wrist_image")):
        px = np.asarray(images[c], np.float64).reshape(-1, 3) / 255
        out[key] = {"min": px.min(0), "max": px.max(0), "mean": px.mean(0), "std": px.std(0),
                    **{k: np.quantile(px, q, axis=0) for k, q in QUANTILES.items()}}
    return out


def _assert_stats(stats, ref, n_frames, where):
    for name, want in ref.items():
        for stat, value in want.items():
            got = np.asarray(stats[name][stat], np.float64)
            if "image" in name:
                assert got.shape == (3, 1, 1), (where, name, stat)  # LeRobot's per-channel shape
            np.testing.assert_allclose(got.ravel(), value, rtol=1e-5, atol=1e-6,
                                       err_msg=f"{where} {name} {stat}")
        assert list(np.ravel(stats[name]["count"])) == [n_frames], (where, name)


def test_stats_have_lerobots_quantiles_per_dataset_and_per_episode(run):
    """pi0.5's QUANTILES normalisation needs q01/q99; LeRobot writes q01/q10/q50/q90/q99."""
    _, demos_dir, out = run
    eps = _expected(demos_dir)
    def cat(k, c=None):
        return np.concatenate([e[2][k] if c is None else e[2][k][:, c] for e in eps])

    ref = _reference_stats(cat("state"), cat("action"), [cat("images", 0), cat("images", 1)])
    n_all = sum(len(e[2]["state"]) for e in eps)
    per_episode = [_reference_stats(e[2]["state"], e[2]["action"],
                                    [e[2]["images"][:, 0], e[2]["images"][:, 1]]) for e in eps]
    for fmt, root in out.items():
        _assert_stats(json.loads((root / "meta/stats.json").read_text()), ref, n_all, fmt)
    v21 = [json.loads(line)["stats"] for line in
           (out["lerobot-v2.1"] / "meta/episodes_stats.jsonl").read_text().splitlines()]
    v3_rows = pq.read_table(out["lerobot-v3"] / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for e, (want, ep) in enumerate(zip(per_episode, eps)):
        n = len(ep[2]["state"])
        _assert_stats(v21[e], want, n, f"v2.1 episode {e}")
        v3 = {}
        for col, value in v3_rows[e].items():
            if col.startswith("stats/"):
                feat, stat = col[len("stats/"):].rsplit("/", 1)
                v3.setdefault(feat, {})[stat] = value
        _assert_stats(v3, want, n, f"v3 episode {e}")


# ----------------------------------------------------------------------------- v2.1 (GR00T)


def test_v21_layout_and_gr00t_modality(run):
    cfg, demos_dir, out = run
    root = out["lerobot-v2.1"]
    info = json.loads((root / "meta/info.json").read_text())
    for key in V21_INFO_KEYS:
        assert key in info, key
    assert info["codebase_version"] == "v2.1" and info["fps"] == FPS
    eps = _expected(demos_dir)
    assert info["total_episodes"] == len(eps) and info["total_videos"] == 2 * len(eps)
    tasks = [json.loads(line) for line in (root / "meta/tasks.jsonl").read_text().splitlines()]
    rows = {r["task_index"]: r["task"] for r in tasks}
    episodes = [json.loads(line) for line in (root / "meta/episodes.jsonl").read_text().splitlines()]
    modality = json.loads((root / "meta/modality.json").read_text())
    # GR00T: state/action slices tile observation.state / action; videos name real keys
    state_parts = sorted((v["start"], v["end"]) for k, v in modality["state"].items()
                         if v.get("original_key", "observation.state") == "observation.state")
    assert state_parts == [(0, 3), (3, 6), (6, 8)]
    assert sorted((v["start"], v["end"]) for v in modality["action"].values()) == [(0, 3), (3, 6), (6, 7)]
    z_key = modality["state"]["stage_state"]
    assert (z_key["start"], z_key["end"]) == (0, 1) and z_key["original_key"] in info["features"]
    for v in modality["video"].values():
        assert info["features"][v["original_key"]]["dtype"] == "video"
    for e, (ep_row, (tid, task, arr, stages)) in enumerate(zip(episodes, eps)):
        n = len(arr["state"])
        assert ep_row == {"episode_index": e, "tasks": [task], "length": n}
        t = pq.read_table(root / info["data_path"].format(episode_chunk=0, episode_index=e))
        df = t.to_pydict()
        np.testing.assert_array_equal(np.array(df["observation.state"], np.float32), arr["state"])
        np.testing.assert_array_equal(np.array(df["action"], np.float32), arr["action"])
        # z: a shape-[1] feature, so a scalar column (LeRobot's rule, which its v2.1 -> v3
        # converter casts to); GR00T N1.6's extract_step_data stacks a state key's cells with
        # np.vstack([np.array(cell)]) into (T, 1)
        _scalar_features_are_scalar_columns(info["features"], t)
        z = np.vstack([np.array(v).astype(np.float32) for v in df[z_key["original_key"]]])
        k, p = _per_frame_targets(stages, n)
        assert z.shape == (n, 1)
        np.testing.assert_allclose(z[:, 0], 2 * (k - 1) / 5 - 1, atol=1e-6)
        for ann_key in modality["annotation"]:  # annotation.<key> columns index tasks.jsonl
            assert f"annotation.{ann_key}" in df
        assert {rows[i] for i in df["annotation.human.action.task_description"]} == {task}
        for s in stages:
            assert {rows[i] for i in df["annotation.human.action.stage_description"][s.begin:s.end]} == {s.phrase}
        for key in ("observation.images.image", "observation.images.wrist_image"):
            codec, frames = _decode(root / info["video_path"].format(episode_chunk=0, video_key=key, episode_index=e))
            assert codec == "h264" and len(frames) == n


# ----------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("fmt", lerobot.FORMATS)
def test_round_trip_gives_the_same_demos(run, tmp_path, fmt):
    cfg, demos_dir, out = run
    manifest = lerobot.import_lerobot(out[fmt], tmp_path, cfg, log=lambda m: None)
    assert manifest["source"]["codebase_version"] == lerobot.CODEBASE_VERSION[fmt]
    before, after = _demo_files(demos_dir), _demo_files(tmp_path)
    for t in TASKS:
        for k in ("state", "action", "episode_length", "episode_start"):
            np.testing.assert_array_equal(after[t][k], before[t][k], err_msg=f"task {t} {k}")
        assert np.abs(after[t]["images"].astype(int) - before[t]["images"]).max() <= 2
    a0, a1 = A.load(demos_dir / "annotations.json"), A.load(tmp_path / "annotations.json")
    for t in TASKS:
        assert a1.task(t).phrases == a0.task(t).phrases
        assert [d.stages for d in a1.task(t).demos] == [d.stages for d in a0.task(t).demos]
    ds0, n0 = D.load_dataset(demos_dir, demos_per_task=cfg.data.demos_per_task, device_put=False)
    ds1, n1 = D.load_dataset(tmp_path, demos_per_task=cfg.data.demos_per_task, device_put=False)
    for f in ("state", "actions", "stage", "phrase_stage", "progress", "task_id", "episode_end"):
        np.testing.assert_array_equal(getattr(ds1, f), getattr(ds0, f), err_msg=f)
    assert n1.to_dict() == n0.to_dict()


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _rewrite_v3_data(root, fn):
    """Replace the v3 data file's table by fn(table), and info.json's features to match."""
    path = root / "data/chunk-000/file-000.parquet"
    table = fn(pq.read_table(path))
    pq.write_table(table, path)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"] = {k: f for k, f in info["features"].items()
                        if f["dtype"] == "video" or k in table.column_names}
    for name in table.column_names:
        info["features"].setdefault(name, {"dtype": "int64", "shape": [1], "names": None})
    (root / "meta/info.json").write_text(json.dumps(info))


def _assert_same_demos(cfg, demos_dir, imported):
    before, after = _demo_files(demos_dir), _demo_files(imported)
    for t in TASKS:
        np.testing.assert_array_equal(after[t]["action"], before[t]["action"])
    a0, a1 = A.load(demos_dir / "annotations.json"), A.load(imported / "annotations.json")
    for t in TASKS:
        assert a1.task(t).phrases == a0.task(t).phrases
        assert [d.stages for d in a1.task(t).demos] == [d.stages for d in a0.task(t).demos]


def _older_v3(run, dst, index=lambda i: i):
    """The v3 export in the layout this project wrote before: per-frame `subtask_index` into
    meta/subtasks.parquet (LeRobot <= 0.5's subtasks), no language columns; `index` maps a
    row's number to the subtask_index written for it (to damage one)."""
    _, demos_dir, out = run
    old = _copy(out["lerobot-v3"], dst)
    phrases = sorted({p for t in A.load(demos_dir / "annotations.json").tasks for p in t.phrases})

    def to_old(table):
        rows = table.column("language_persistent").to_pylist()
        active = [_active_at(t, r) for t, r in zip(table.column("timestamp").to_pylist(), rows)]
        table = table.drop_columns(["language_persistent", "language_events", "stage_canonical_index"])
        return table.append_column("subtask_index", pa.array([phrases.index(p) for p in active], pa.int64()))

    _rewrite_v3_data(old, to_old)
    pq.write_table(pa.table({"subtask_index": pa.array([index(i) for i in range(len(phrases))],
                                                       pa.int64()),
                             "subtask": phrases}), old / "meta/subtasks.parquet")
    return old


def test_import_reads_the_older_v3_layout(run, tmp_path):
    cfg, demos_dir, _ = run
    old = _older_v3(run, tmp_path / "old")
    lerobot.import_lerobot(old, tmp_path / "demos", cfg, log=lambda m: None)
    _assert_same_demos(cfg, demos_dir, tmp_path / "demos")


def test_an_index_past_the_rows_is_an_error_naming_the_file(run, tmp_path):
    """A flipped byte in an index column can make it 2**56: the reader must say which file is
    damaged, not build a list that long (2**62 here: the old reader's MemoryError comes at
    once, before any allocation)."""
    cfg, _, out = run
    old = _older_v3(run, tmp_path / "old", index=lambda i: 2**62 if i == 1 else i)
    with pytest.raises(InputError, match=r"subtasks\.parquet: subtask_index 4611686018427387904 "
                                         r"does not number one of its \d+ rows"):
        lerobot.import_lerobot(old, tmp_path / "demos", cfg, log=lambda m: None)
    v21 = _copy(out["lerobot-v2.1"], tmp_path / "v21")  # the same rule for tasks.jsonl
    path = v21 / "meta/tasks.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    rows[0]["task_index"] = 10**15
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(InputError, match=r"tasks\.jsonl: task_index 1000000000000000 does not"):
        lerobot.import_lerobot(v21, tmp_path / "demos21", cfg, log=lambda m: None)


def test_every_flipped_byte_of_an_index_table_is_its_rows_or_an_error_naming_it(run, tmp_path):
    """tests/test_fuzz_inputs.py flips random bytes; here each byte of meta/tasks.parquet in
    turn (pyarrow's own errors, bad UTF-8 in a name or a value, a bad index): the rows, or an
    InputError naming the file, never another exception."""
    from stagejax.data.lerobot.reader import _read_index_table

    _, _, out = run
    raw = (out["lerobot-v3"] / "meta/tasks.parquet").read_bytes()
    path = tmp_path / "tasks.parquet"
    kinds = set()
    for i in range(len(raw)):
        flipped = bytearray(raw)
        flipped[i] ^= 1
        path.write_bytes(bytes(flipped))
        try:
            rows = _read_index_table(path, "task", "task_index")
            assert len(rows) == len(TASKS)
            kinds.add("rows")
        except InputError as e:
            assert str(path) in str(e)
            kinds.add(str(e).split(": ")[1].split(" (")[0])
    assert {"rows", "cannot read"} <= kinds and any("does not number" in k for k in kinds), kinds


def test_stage_order_survives_without_stagejax_json(run, tmp_path):
    """LeRobot's edit tools drop meta/stagejax.json; the canonical phrase order then comes
    from the per-frame `stage_canonical_index` (here reversed for task 9, which the import
    must follow), and without that column from first appearance."""
    cfg, demos_dir, out = run
    ann = A.load(demos_dir / "annotations.json")
    edited = _copy(out["lerobot-v3"], tmp_path / "edited")
    (edited / "meta/stagejax.json").unlink()
    lerobot.import_lerobot(edited, tmp_path / "a", cfg, log=lambda m: None)
    _assert_same_demos(cfg, demos_dir, tmp_path / "a")

    k9 = len(ann.task(9).phrases)
    tasks = pq.read_table(edited / "meta/tasks.parquet").to_pydict()
    row9 = dict(zip(tasks["task"], tasks["task_index"]))[ann.task(9).task]

    def reverse_task9(table):
        c = np.asarray(table.column("stage_canonical_index").to_pylist())
        c = np.where(np.asarray(table.column("task_index").to_pylist()) == row9, k9 + 1 - c, c)
        i = table.column_names.index("stage_canonical_index")
        return table.set_column(i, "stage_canonical_index", pa.array(c, pa.int64()))

    _rewrite_v3_data(edited, reverse_task9)
    lerobot.import_lerobot(edited, tmp_path / "b", cfg, log=lambda m: None)
    assert A.load(tmp_path / "b/annotations.json").task(9).phrases == ann.task(9).phrases[::-1]

    _rewrite_v3_data(edited, lambda t: t.drop_columns(["stage_canonical_index"]))
    lerobot.import_lerobot(edited, tmp_path / "c", cfg, log=lambda m: None)
    for t in TASKS:
        first_seen = []
        for d in ann.task(t).demos:
            first_seen += [s.phrase for s in d.stages if s.phrase not in first_seen]
        assert list(A.load(tmp_path / "c/annotations.json").task(t).phrases) == first_seen


@pytest.mark.parametrize("damage", ["late_first_row", "two_rows_at_once"])
def test_bad_stage_language_is_an_error_naming_the_file(run, tmp_path, damage):
    cfg, _, out = run
    bad = _copy(out["lerobot-v3"], tmp_path / "bad")

    def hurt(table):
        cells = table.column("language_persistent").to_pylist()
        for cell in cells:
            if damage == "late_first_row":  # frame 0 of each episode has no active stage
                cell[0]["timestamp"] += 0.5 / FPS
            else:
                cell[1]["timestamp"] = cell[0]["timestamp"]
        i = table.column_names.index("language_persistent")
        typ = _language_type_without_json(table.schema.field(i).type)
        return table.set_column(i, "language_persistent", pa.array(cells, type=typ))

    _rewrite_v3_data(bad, hurt)
    match = "before the first 'subtask' row" if damage == "late_first_row" else "ambiguous"
    with pytest.raises(InputError, match=match) as e:
        lerobot.import_lerobot(bad, tmp_path / "demos", cfg, log=lambda m: None)
    assert "file-000.parquet" in str(e.value)


def _language_type_without_json(typ):
    """The language column's type with tool_calls as plain strings (pyarrow cannot convert
    Python values to its JSON type; these rows' tool_calls are all null)."""
    row = typ.value_type
    fields = [pa.field(f.name, pa.list_(pa.string())) if f.name == "tool_calls" else f for f in row]
    return pa.list_(pa.struct(fields))


def test_dataset_records_no_path_of_this_machine(run):
    _, demos_dir, out = run
    for root in out.values():
        extra = json.loads((root / "meta/stagejax.json").read_text())
        assert "source" not in extra
        for p in root.rglob("*.json*"):
            text = p.read_text()
            assert str(demos_dir.parent) not in text and "/tmp" not in text, p


def test_import_checks_rate_tasks_and_counts(run, tmp_path):
    cfg, _, out = run
    src = out["lerobot-v3"]
    fast = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, control_hz=10.0))
    with pytest.raises(InputError, match="fps 20"):
        lerobot.import_lerobot(src, tmp_path / "a", fast)
    other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, tasks=(0, 5)))
    with pytest.raises(UnknownTaskError, match=r"task\(s\) \[0\]"):
        lerobot.import_lerobot(src, tmp_path / "b", other, log=lambda m: None)
    many = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, demos_per_task=99))
    with pytest.raises(InputError, match="demos_per_task"):
        lerobot.import_lerobot(src, tmp_path / "c", many, log=lambda m: None)
    with pytest.raises(InputError, match="no such folder"):
        lerobot.import_lerobot(tmp_path / "nothing", tmp_path / "d", cfg)


def test_missing_pyarrow_names_the_extra(run, tmp_path, monkeypatch):
    _, demos_dir, _ = run
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(InputError, match=r"stagejax\[lerobot\]"):
        lerobot.export(demos_dir, tmp_path / "x", "lerobot-v3")
    assert not (tmp_path / "x").exists()


def test_cli_export_and_from_lerobot(run, tmp_path):
    from stagejax import run as cli
    from stagejax.experiment import artifacts as art
    from stagejax.experiment.runner import Runner, RunOptions

    cfg, demos_dir, _ = run
    art.mark_done(demos_dir, {"test": 1}, step="demos")  # a finished demos step of a run folder
    run_dir = demos_dir.parent
    assert cli.main(["export", "--preset", "smoke", "--out", str(run_dir), "--format", "lerobot-v3",
                     "--dest", str(tmp_path / "ds")]) == 0
    assert json.loads((tmp_path / "ds/meta/info.json").read_text())["codebase_version"] == "v3.0"
    sets = ["--set", "data.tasks=5,9", "--set", f"data.demos_generated={cfg.data.demos_generated}"]
    new = tmp_path / "new"
    assert cli.main(["demos", "--preset", "smoke", "--out", str(new),
                     "--from-lerobot", str(tmp_path / "ds"), *sets]) == 0
    resolved = cli.resolve_config(cli.build_parser().parse_args(["demos", "--preset", "smoke", *sets]))
    r = Runner(resolved, RunOptions(out=new))
    assert art.check_complete(new / "demos", r.key("demos"))  # later steps reuse it
    D.load_dataset(new / "demos", demos_per_task=resolved.data.demos_per_task, device_put=False)
    # a second import would replace demos that checkpoints may already use: refused
    assert cli.main(["demos", "--preset", "smoke", "--out", str(new),
                     "--from-lerobot", str(tmp_path / "ds"), *sets]) == 2
    (new / "direct").mkdir()
    assert cli.main(["demos", "--preset", "smoke", "--out", str(new), "--force",
                     "--from-lerobot", str(tmp_path / "ds"), *sets]) == 2
    os.rmdir(new / "direct")


# ----------------------------------------------------------------------------- lerobot itself


def test_lerobot_dataset_loads_the_v3_export(run):
    """Where lerobot (>= 0.6, Python 3.12) is installed: every frame as LeRobotDataset gives
    it, the stage phrase through lerobot's own active_at. (The fast tests above check the
    same layout without it; benchmarks/lerobot_roundtrip.py also edits and converts.)"""
    pytest.importorskip("lerobot")
    pytest.importorskip("lerobot.datasets.language_render")
    from lerobot.datasets.language_render import active_at
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg, demos_dir, out = run
    eps = _expected(demos_dir)
    ds = LeRobotDataset("local/stagejax-test", root=out["lerobot-v3"], video_backend="pyav")
    assert len(ds) == sum(len(e[2]["state"]) for e in eps) and ds.num_episodes == len(eps)
    assert ds.fps == FPS
    i = 0
    for tid, task, arr, stages in eps:
        phrases = _frame_phrases(stages, len(arr["state"]))
        for t in range(len(arr["state"])):
            item = ds[i]
            i += 1
            np.testing.assert_array_equal(item["observation.state"].numpy(), arr["state"][t])
            np.testing.assert_array_equal(item["action"].numpy(), arr["action"][t])
            for c, key in enumerate(("observation.images.image", "observation.images.wrist_image")):
                img = item[key].numpy()  # (3, H, W) in [0, 1]
                assert np.abs(img.transpose(1, 2, 0) * 255 - arr["images"][t, c]).max() <= 2.5
            assert item["task"] == task
            row = active_at(float(item["timestamp"]), persistent=item["language_persistent"],
                            style="subtask")
            assert row["content"] == phrases[t], (i, t)


@pytest.mark.slow
def test_smoke_demos_on_the_real_sim_round_trip(tmp_path):
    from stagejax.config import get_preset

    cfg = get_preset("smoke")
    demos.generate_demos(cfg, tmp_path / "demos", tasks=list(cfg.data.tasks), log=lambda m: None)
    for fmt in lerobot.FORMATS:
        lerobot.export(tmp_path, tmp_path / fmt, fmt, log=lambda m: None)
        lerobot.import_lerobot(tmp_path / fmt, tmp_path / f"back-{fmt}", cfg, log=lambda m: None)
        before, after = _demo_files_at(tmp_path / "demos", cfg), _demo_files_at(tmp_path / f"back-{fmt}", cfg)
        for t in cfg.data.tasks:
            np.testing.assert_array_equal(after[t]["action"], before[t]["action"])
            assert np.abs(after[t]["images"].astype(int) - before[t]["images"]).max() <= 2
        D.load_dataset(tmp_path / f"back-{fmt}", demos_per_task=cfg.data.demos_per_task, device_put=False)


def _demo_files_at(folder, cfg):
    return {t: D.read_task_file(D.demo_path(folder, t)) for t in cfg.data.tasks}
