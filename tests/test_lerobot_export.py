"""Contract: data.lerobot — export to LeRobot v2.1 (GR00T) / v3, import back as demos.

The fields checked come from the formats' documentation, not from our writer: LeRobot's
info.json keys and default features (codebase v3.0: `DatasetInfo`, `DEFAULT_FEATURES`,
meta/episodes columns, tasks/subtasks parquet indexed by their string), GR00T's
`getting_started/data_preparation.md` (v2.1 layout, tasks.jsonl / episodes.jsonl,
modality.json start/end slices, annotation columns index tasks.jsonl). Values are checked
against the demo files and annotations.json read independently. The demos are made by the
pure-JAX stand-in sim of test_demos (seconds); the real-sim smoke demos are the slow test.
"""

import dataclasses
import json
import os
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
    for name in ("stage_index", "stage_progress", "subtask_index", "observation.stage_state"):
        assert feats[name]["shape"] == [1]
    # the data file holds exactly the non-video features, one row per frame
    data = pq.read_table(root / info["data_path"].format(chunk_index=0, file_index=0))
    assert set(data.column_names) == {n for n, f in feats.items() if f["dtype"] != "video"}
    assert data.num_rows == info["total_frames"]
    assert data.column("index").to_pylist() == list(range(info["total_frames"]))


def test_v3_frames_episodes_tasks_and_subtasks(run):
    cfg, demos_dir, out = run
    root = out["lerobot-v3"]
    data = pq.read_table(root / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    subtasks = pq.read_table(root / "meta/subtasks.parquet").to_pydict()
    # tasks/subtasks: the string is the (pandas) index, the integer a column
    task_of = dict(zip(tasks["task_index"], tasks["task"]))
    phrase_of = dict(zip(subtasks["subtask_index"], subtasks["subtask"]))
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
        for s in stages:
            assert {phrase_of[i] for i in data["subtask_index"][a + s.begin:a + s.end]} == {s.phrase}
        # videos: the demo's frames, camera 0 -> image, 1 -> wrist (H.264, within rounding)
        assert np.abs(frames_image[sl].astype(int) - arr["images"][:, 0]).max() <= 2
        assert np.abs(frames_wrist[sl].astype(int) - arr["images"][:, 1]).max() <= 2


def test_stats_are_min_max_mean_std_of_the_frames(run):
    _, demos_dir, out = run
    eps = _expected(demos_dir)
    state = np.concatenate([e[2]["state"] for e in eps]).astype(np.float64)
    action = np.concatenate([e[2]["action"] for e in eps]).astype(np.float64)
    img = np.concatenate([e[2]["images"][:, 0] for e in eps]).astype(np.float64) / 255
    for fmt, root in out.items():
        stats = json.loads((root / "meta/stats.json").read_text())
        for name, x in (("observation.state", state), ("action", action)):
            for stat, ref in (("min", x.min(0)), ("max", x.max(0)), ("mean", x.mean(0)), ("std", x.std(0))):
                np.testing.assert_allclose(stats[name][stat], ref, rtol=1e-5, atol=1e-6, err_msg=f"{fmt} {name} {stat}")
        im = stats["observation.images.image"]
        assert np.asarray(im["mean"]).shape == (3, 1, 1)  # LeRobot's per-channel image stats
        np.testing.assert_allclose(np.asarray(im["mean"]).ravel(), img.reshape(-1, 3).mean(0), rtol=1e-6)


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
        # GR00T stacks a state key's rows into (T, D): z must be a list of one value per frame
        z = np.stack([np.asarray(v) for v in df[z_key["original_key"]]])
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
    pytest.importorskip("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg, demos_dir, out = run
    eps = _expected(demos_dir)
    ds = LeRobotDataset("local/stagejax-test", root=out["lerobot-v3"])
    assert len(ds) == sum(len(e[2]["state"]) for e in eps) and ds.num_episodes == len(eps)
    assert ds.fps == FPS
    first_len = len(eps[0][2]["state"])
    item = ds[first_len + 3]  # frame 3 of episode 1
    tid, task, arr, stages = eps[1]
    np.testing.assert_allclose(item["observation.state"].numpy(), arr["state"][3], rtol=1e-6)
    np.testing.assert_allclose(item["action"].numpy(), arr["action"][3], rtol=1e-6)
    img = item["observation.images.wrist_image"].numpy()  # (3, H, W) in [0, 1]
    assert np.abs(img.transpose(1, 2, 0) * 255 - arr["images"][3, 1]).max() <= 2.5
    assert item["task"] == task
    if "subtask" in item:  # LeRobot versions that read meta/subtasks.parquet
        k = [s for s in stages if s.begin <= 3 < s.end][0]
        assert item["subtask"] == k.phrase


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
