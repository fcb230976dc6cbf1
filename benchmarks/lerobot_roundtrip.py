"""Round trip of a run's demos through the real LeRobot client, as a LeRobot user would go.

    pip install -e '.[lerobot-client]'   # Python >= 3.12: stagejax + lerobot[dataset] 0.7.x
    python benchmarks/lerobot_roundtrip.py [--run /tmp/lerobot-smoke] [--work /tmp/lerobot-rt]

Exports the run's demos (`python -m stagejax.run export`, both formats), loads each dataset
with `LeRobotDataset(repo_id, root=..., video_backend="pyav")` and checks every frame against
the demo files (state and action exact, both cameras within PIXEL_TOL grey levels, the task,
and the active stage phrase: LeRobot's `active_at(t, style="subtask")` on the frame's
`language_persistent` rows, or GR00T's annotation column into meta/tasks); normalises as
pi0.5 does (QUANTILES: q01/q99 from stats.json); runs `lerobot-edit-dataset` split and merge
and lerobot's v2.1 -> v3 converter, reloads and checks each result (and that edited pixels
equal the export's); imports every dataset back with `demos --from-lerobot` and compares the
imported demos and stage annotations with the originals. The run folder's demos are made
(`demos --preset PRESET`, a few minutes) when missing.

Writes benchmarks/results/lerobot_roundtrip.json: the versions, one pass/fail per step (with
what it measured or the error). Exit status 0 when every step passed, 1 otherwise, 2
without lerobot.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stagejax.data import annotations as ann_lib  # noqa: E402
from stagejax.data.lerobot import IMAGE_KEYS, STAGE_ANNOTATION, read_demos  # noqa: E402

DEFAULT_OUT = REPO / "benchmarks/results/lerobot_roundtrip.json"
PIXEL_TOL = 2  # grey levels: yuv444p at crf 0 loses only the RGB <-> YUV rounding


class Check(AssertionError):
    """A step's finding that fails it."""


def _need(ok: bool, msg: str) -> None:
    if not ok:
        raise Check(msg)


def _run(cmd: list[str], env: dict, log_path: Path) -> None:
    """A command as a user types it; its output goes to `log_path`, a failure is a Check."""
    with open(log_path, "w") as log:
        rc = subprocess.run(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        tail = log_path.read_text()[-1500:]
        raise Check(f"`{' '.join(map(str, cmd))}` exited {rc}; log tail:\n{tail}")


# ----------------------------------------------------------------------------- the reference


class Reference:
    """The run's demos, each demo findable by its task and its (exact) state array."""

    def __init__(self, demos_dir: Path):
        self.ann, self.episodes = read_demos(demos_dir)
        self.by_key = {(ep.task, ep.state.tobytes()): ep for ep in self.episodes}
        self.phrases = {t.task: list(t.phrases) for t in self.ann.tasks}

    def find(self, task: str, state: np.ndarray, where: str):
        ep = self.by_key.get((task, np.asarray(state, np.float32).tobytes()))
        _need(ep is not None, f"{where}: no demo of task {task!r} has this episode's state")
        return ep

    @staticmethod
    def frame_phrases(ep) -> list[str]:
        out = [None] * ep.length
        for s in ep.stages:
            out[s.begin:s.end] = [s.phrase] * (s.end - s.begin)
        return out


# ----------------------------------------------------------------------------- lerobot side


def load_with_lerobot(root: Path, name: str) -> dict:
    """Every frame of a dataset as LeRobotDataset gives it, grouped by episode."""
    from lerobot.datasets.language_render import active_at
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/{name}", root=root, video_backend="pyav")
    task_of = {int(i): t for t, i in zip(ds.meta.tasks.index, ds.meta.tasks["task_index"])}
    episodes: dict[int, dict] = {}
    for i in range(len(ds)):
        item = ds[i]
        e = int(item["episode_index"])
        rec = episodes.setdefault(e, {"state": [], "action": [], "task": [], "phrase": [],
                                      "images": {k: [] for k in IMAGE_KEYS}, "frame_index": []})
        rec["state"].append(item["observation.state"].numpy())
        rec["action"].append(item["action"].numpy())
        rec["task"].append(item["task"])
        rec["frame_index"].append(int(item["frame_index"]))
        if "language_persistent" in item:
            row = active_at(float(item["timestamp"]), persistent=item["language_persistent"],
                            style="subtask")
            rec["phrase"].append(None if row is None else row["content"])
        elif STAGE_ANNOTATION in item:  # GR00T's convention: the annotation indexes meta/tasks
            rec["phrase"].append(task_of.get(int(item[STAGE_ANNOTATION])))
        else:  # no stage phrase that lerobot shows
            rec["phrase"].append(None)
        for k in IMAGE_KEYS:  # (3, H, W) in [0, 1] -> u8 (H, W, 3)
            rec["images"][k].append(np.rint(item[k].numpy().transpose(1, 2, 0) * 255).astype(np.int16))
    for rec in episodes.values():
        for k in ("state", "action"):
            rec[k] = np.stack(rec[k]).astype(np.float32)
        rec["images"] = {k: np.stack(v) for k, v in rec["images"].items()}
    return {"dataset": ds, "episodes": episodes, "frames": len(ds), "num_episodes": ds.num_episodes,
            "fps": ds.fps, "features": ds.meta.info.features}


def check_loaded(loaded: dict, ref: Reference, where: str, export_frames: dict | None = None) -> dict:
    """Every frame of `loaded` against the demo it came from; returns what was measured, or
    raises one Check listing every finding."""
    problems = []
    if loaded["fps"] != ref.ann.fps:
        problems.append(f"fps {loaded['fps']}, the demos' {ref.ann.fps}")
    if len(loaded["episodes"]) != loaded["num_episodes"]:
        problems.append(f"{len(loaded['episodes'])} episodes read, {loaded['num_episodes']} declared")
    max_px, max_px_export, frames, seen = 0, 0, 0, set()
    for e, rec in sorted(loaded["episodes"].items()):
        w = f"episode {e}"
        if len(set(rec["task"])) != 1:
            problems.append(f"{w}: more than one task")
        ep = ref.find(rec["task"][0], rec["state"], f"{where} {w}")  # state: exact, or no demo
        if (ep.task_id, ep.demo) in seen:
            problems.append(f"{w}: demo {ep.demo} of task {ep.task_id} twice")
        seen.add((ep.task_id, ep.demo))
        if rec["frame_index"] != list(range(ep.length)):
            problems.append(f"{w}: frames are not 0..{ep.length - 1}")
        if not np.array_equal(rec["action"], ep.action):
            problems.append(f"{w}: actions differ from the demo's")
        want = ref.frame_phrases(ep)
        bad = [i for i, (a, b) in enumerate(zip(rec["phrase"], want)) if a != b]
        if bad:
            problems.append(f"{w}: stage phrase of frame {bad[0]} is {rec['phrase'][bad[0]]!r}, the "
                            f"demo's {want[bad[0]]!r} ({len(bad)} of {ep.length} frames differ)")
        for c, k in enumerate(IMAGE_KEYS):
            max_px = max(max_px, int(np.abs(rec["images"][k] - ep.images[:, c].astype(np.int16)).max()))
            if export_frames is not None:
                ref_frames = export_frames[(ep.task_id, ep.demo)][k]
                max_px_export = max(max_px_export, int(np.abs(rec["images"][k] - ref_frames).max()))
        frames += ep.length
    if max_px > PIXEL_TOL:
        problems.append(f"pixels off by up to {max_px} grey levels from the demos (> {PIXEL_TOL})")
    if export_frames is not None and max_px_export:
        problems.append(f"pixels differ from the unedited export's by up to {max_px_export} grey "
                        "levels (the edit re-encoded lossily)")
    if problems:
        raise Check(f"{where}: " + "; ".join(problems))
    out = {"episodes": len(loaded["episodes"]), "frames": frames,
           "state_action_exact": True, "task_and_stage_phrase_every_frame": True,
           "max_pixel_diff_vs_demos": max_px}
    if export_frames is not None:
        out["max_pixel_diff_vs_export"] = max_px_export
    return out


def export_frames_of(root: Path, ref: Reference) -> dict:
    """(task_id, demo) -> {key: frames} of the unedited v3 export, decoded here with PyAV."""
    import av
    import pyarrow.parquet as pq

    data = pq.read_table(root / "data/chunk-000/file-000.parquet",
                         columns=["episode_index", "task_index", "observation.state"])
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    task_of = dict(zip(tasks["task_index"], tasks["task"]))
    frames = {}
    for k in IMAGE_KEYS:
        with av.open(str(root / f"videos/{k}/chunk-000/file-000.mp4")) as c:
            frames[k] = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])])
    ep_index = np.asarray(data.column("episode_index").to_pylist())
    state = np.asarray(data.column("observation.state").to_pylist(), np.float32)
    task_index = np.asarray(data.column("task_index").to_pylist())
    out = {}
    for e in np.unique(ep_index):
        rows = np.flatnonzero(ep_index == e)
        ep = ref.find(task_of[int(task_index[rows[0]])], state[rows], f"export episode {e}")
        out[(ep.task_id, ep.demo)] = {k: frames[k][rows].astype(np.int16) for k in IMAGE_KEYS}
    return out


def check_quantile_normalisation(loaded: dict, ref: Reference) -> dict:
    """pi0.5's normalisation (QUANTILES) with the dataset's stats, against q01/q99 computed
    here from the demos with numpy."""
    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.processor import NormalizerProcessorStep, TransitionKey, create_transition

    ds = loaded["dataset"]
    features = {"observation.state": PolicyFeature(FeatureType.STATE, (8,)),
                "action": PolicyFeature(FeatureType.ACTION, (7,))}
    step = NormalizerProcessorStep.from_lerobot_dataset(
        ds, features, {FeatureType.STATE: NormalizationMode.QUANTILES,
                       FeatureType.ACTION: NormalizationMode.QUANTILES})
    state = np.concatenate([ep.state for ep in ref.episodes]).astype(np.float64)
    action = np.concatenate([ep.action for ep in ref.episodes]).astype(np.float64)
    worst = 0.0
    for x, name in ((state, "observation.state"), (action, "action")):
        q01, q99 = np.quantile(x, 0.01, axis=0), np.quantile(x, 0.99, axis=0)
        want = 2 * (x - q01) / np.maximum(q99 - q01, 1e-8) - 1
        t = torch.tensor(x, dtype=torch.float32)
        tr = create_transition(observation={name: t} if name != "action" else {},
                               action=t if name == "action" else None)
        got = step(tr)
        got = (got[TransitionKey.ACTION] if name == "action" else got[TransitionKey.OBSERVATION][name])
        got = got.numpy().astype(np.float64)
        live = (q99 - q01) > 1e-6  # constant dims: both sides divide by ~0 differently
        err = float(np.abs(got - want)[:, live].max()) if live.any() else 0.0
        _need(err < 1e-3, f"QUANTILES {name}: off by {err:.2e} from 2 (x - q01) / (q99 - q01) - 1")
        worst = max(worst, err)
    return {"modes": "QUANTILES for STATE and ACTION", "max_abs_error": worst}


def check_encoder_info(loaded: dict) -> dict:
    """What lerobot's edit tools would re-encode with: the config it rebuilds from info.json."""
    from lerobot.configs.video import encoder_config_from_video_info

    out = {}
    for k in IMAGE_KEYS:
        cfg = encoder_config_from_video_info(loaded["features"][k].get("info"))
        out[k] = {"vcodec": cfg.vcodec, "pix_fmt": cfg.pix_fmt, "crf": cfg.crf, "g": cfg.g}
        _need((cfg.vcodec, cfg.pix_fmt, cfg.crf) == ("h264", "yuv444p", 0),
              f"{k}: lerobot would re-encode with {out[k]}, not the export's h264 yuv444p crf 0")
    return out


# ----------------------------------------------------------------------------- stagejax side


def check_import(folder: Path, ref: Reference, n_episodes: int, where: str) -> dict:
    """An imported demos folder against the originals: every demo it holds, frame by frame,
    and each task's canonical phrases."""
    ann, episodes = read_demos(folder)
    _need(len(episodes) == n_episodes, f"{where}: {len(episodes)} demos imported, the dataset "
                                       f"has {n_episodes} episodes")
    max_px = 0
    for ep in episodes:
        orig = ref.find(ep.task, ep.state, f"{where} task {ep.task_id} demo {ep.demo}")
        w = f"{where} task {ep.task_id} demo {ep.demo}"
        _need(np.array_equal(ep.action, orig.action), f"{w}: actions differ")
        _need(ref.frame_phrases(ep) == ref.frame_phrases(orig), f"{w}: stage phrases differ")
        _need([(s.begin, s.end, s.canonical_index) for s in ep.stages]
              == [(s.begin, s.end, s.canonical_index) for s in orig.stages],
              f"{w}: stage spans or canonical indices differ")
        max_px = max(max_px, int(np.abs(ep.images.astype(int) - orig.images).max()))
    for t in ann.tasks:
        _need(list(t.phrases) == ref.phrases[t.task], f"{where} task {t.task_id}: canonical "
              f"phrases {list(t.phrases)}, the demos' {ref.phrases[t.task]}")
    _need(max_px <= PIXEL_TOL, f"{where}: pixels off by up to {max_px} grey levels")
    ann_lib.load(folder / "annotations.json")  # the study's own validation of the file
    return {"demos": len(episodes), "frames": int(sum(e.length for e in episodes)),
            "canonical_phrases_equal": True, "max_pixel_diff_vs_demos": max_px}


# ----------------------------------------------------------------------------- driver


def _versions() -> dict:
    import av
    import datasets
    import pyarrow
    import torch

    import lerobot

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                                text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    cwd=REPO, capture_output=True, text=True).stdout.strip())
    except OSError:
        commit, dirty = None, None
    return {"lerobot": lerobot.__version__, "python": platform.python_version(),
            "torch": torch.__version__, "av": av.__version__, "pyarrow": pyarrow.__version__,
            "datasets": datasets.__version__, "numpy": np.__version__,
            "stagejax_commit": commit, "stagejax_tree_dirty": dirty}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, default=Path("/tmp/lerobot-smoke"),
                   help="run folder whose demos to export (made with --preset when missing)")
    p.add_argument("--preset", default="smoke")
    p.add_argument("--work", type=Path, default=Path("/tmp/lerobot-roundtrip"),
                   help="scratch folder (replaced)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    try:
        import lerobot  # noqa: F401
    except ImportError:
        print("needs lerobot (Python >= 3.12): pip install -e '.[lerobot-client]'", file=sys.stderr)
        return 2

    work = args.work.resolve()
    shutil.rmtree(work, ignore_errors=True)
    (work / "logs").mkdir(parents=True)
    env = dict(os.environ, PYTHONPATH=str(REPO), HF_LEROBOT_HOME=str(work / "hf-home"),
               HF_HUB_OFFLINE="1", JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    os.environ.update(HF_LEROBOT_HOME=env["HF_LEROBOT_HOME"], HF_HUB_OFFLINE="1")
    cli = [sys.executable, "-m", "stagejax.run"]
    bin_dir = Path(sys.executable).parent
    edit = [str(bin_dir / "lerobot-edit-dataset")] if (bin_dir / "lerobot-edit-dataset").exists() \
        else [sys.executable, "-m", "lerobot.scripts.lerobot_edit_dataset"]
    steps, state = [], {}

    def step(name, fn, needs=()):
        missing = [n for n in needs if n not in state]
        t0 = time.perf_counter()
        rec = {"step": name}
        if missing:
            rec.update(passed=False, error=f"skipped: needs {missing}")
        else:
            try:
                detail = fn()
                rec.update(passed=True, detail=detail)
                state[name] = detail
            except Exception as e:  # noqa: BLE001 - every failure is a finding of this step
                rec.update(passed=False, error=f"{type(e).__name__}: {e}")
        rec["seconds"] = round(time.perf_counter() - t0, 1)
        print(f"[{'pass' if rec['passed'] else 'FAIL'}] {name} ({rec['seconds']} s)"
              + ("" if rec["passed"] else f": {rec['error'][:400]}"), flush=True)
        steps.append(rec)

    demos_dir = args.run / "demos"
    if not (demos_dir / "DONE.json").is_file():
        _run(cli + ["demos", "--preset", args.preset, "--out", str(args.run)], env, work / "logs/demos.log")
    ref = Reference(demos_dir)
    per_task = min(sum(1 for e in ref.episodes if e.task_id == t.task_id) for t in ref.ann.tasks)
    n_eps = len(ref.episodes)
    train_eps, val_eps = list(range(0, n_eps, 2)), list(range(1, n_eps, 2))
    ds_dirs = {"v3": work / "v3", "v2.1": work / "v21", "split/train": work / "split/train",
               "split/val": work / "split/val", "merged": work / "merged",
               "converted": work / "converted"}
    loaded = {}

    def export(fmt, dest):
        _run(cli + ["export", "--preset", args.preset, "--out", str(args.run), "--format", fmt,
                    "--dest", str(dest)], env, work / f"logs/export-{fmt}.log")
        info = json.loads((dest / "meta/info.json").read_text())
        return {"codebase_version": info["codebase_version"], "episodes": info["total_episodes"],
                "frames": info["total_frames"]}

    def no_machine_paths():
        here = [str(p) for p in (args.run.resolve(), Path.home(), work)]
        leaks = [f"{name}/{f.relative_to(ds_dirs[name])}: {h}" for name in ("v3", "v2.1")
                 for f in sorted((ds_dirs[name] / "meta").rglob("*.json*"))
                 for h in here if h in f.read_text()]
        _need(not leaks, f"paths of this machine in the datasets: {leaks}")
        return {"files_checked": "meta/*.json*", "paths_searched": len(here), "found": 0}

    def load(name, export_ref=None):
        def fn():
            loaded[name] = load_with_lerobot(ds_dirs[name], name.replace("/", "-"))
            frames = export_frames_of(ds_dirs["v3"], ref) if export_ref else None
            return check_loaded(loaded[name], ref, name, frames)
        return fn

    def split():
        _run(edit + ["--repo_id", "local/v3", "--root", str(ds_dirs["v3"]), "--new_root",
                     str(work / "split"), "--operation.type", "split", "--operation.splits",
                     json.dumps({"train": train_eps, "val": val_eps})], env, work / "logs/split.log")
        lost = [f for f in ("meta/stagejax.json",) if not (ds_dirs["split/train"] / f).exists()]
        return {"train_episodes": train_eps, "val_episodes": val_eps, "files_lerobot_dropped": lost}

    def merge():
        _run(edit + ["--new_repo_id", "local/merged", "--new_root", str(ds_dirs["merged"]),
                     "--operation.type", "merge", "--operation.repo_ids",
                     "['local/split-train', 'local/split-val']", "--operation.roots",
                     f"['{ds_dirs['split/train']}', '{ds_dirs['split/val']}']"], env,
             work / "logs/merge.log")
        return {"sources": ["split/train", "split/val"]}

    def convert():
        shutil.copytree(ds_dirs["v2.1"], ds_dirs["converted"])
        _run([sys.executable, "-m", "lerobot.scripts.convert_dataset_v21_to_v30", "--repo-id",
              "local/converted", "--root", str(ds_dirs["converted"]), "--push-to-hub", "false"],
             env, work / "logs/convert.log")
        info = json.loads((ds_dirs["converted"] / "meta/info.json").read_text())
        return {"codebase_version": info["codebase_version"],
                "observation.stage_state": info["features"]["observation.stage_state"]}

    def import_back(name, n):
        def fn():
            out = work / f"import-{name.replace('/', '-').replace('.', '')}"
            sets = [] if n >= per_task else ["--set", f"data.demos_per_task={n}"]
            _run(cli + ["demos", "--preset", args.preset, "--out", str(out), "--from-lerobot",
                        str(ds_dirs[name]), *sets], env, work / f"logs/import-{name.replace('/', '-')}.log")
            eps = len(train_eps) if name == "split/train" else len(val_eps) if name == "split/val" else n_eps
            return check_import(out / "demos", ref, eps, f"import {name}")
        return fn

    def v3():  # the v3 export as LeRobotDataset loads it (loaded by its own step when it ran)
        if "v3" not in loaded:
            loaded["v3"] = load_with_lerobot(ds_dirs["v3"], "v3")
        return loaded["v3"]

    half = max(1, per_task // 2)
    step("export lerobot-v3 (stagejax.run export)", lambda: export("lerobot-v3", ds_dirs["v3"]))
    step("export lerobot-v2.1 (stagejax.run export)", lambda: export("lerobot-v2.1", ds_dirs["v2.1"]))
    e3, e21 = "export lerobot-v3 (stagejax.run export)", "export lerobot-v2.1 (stagejax.run export)"
    step("no path of this machine in the exports' meta", no_machine_paths, needs=[e3, e21])
    step("load v3 (LeRobotDataset, video_backend=pyav)", load("v3"), needs=[e3])
    step("encoder settings lerobot reads from info.json", lambda: check_encoder_info(v3()), needs=[e3])
    step("QUANTILES normalisation (pi0.5) from stats.json",
         lambda: check_quantile_normalisation(v3(), ref), needs=[e3])
    step("split (lerobot-edit-dataset)", split, needs=[e3])
    sp = "split (lerobot-edit-dataset)"
    step("load split/train", load("split/train", export_ref=True), needs=[sp])
    step("load split/val", load("split/val", export_ref=True), needs=[sp])
    step("merge split/train + split/val (lerobot-edit-dataset)", merge, needs=[sp])
    mg = "merge split/train + split/val (lerobot-edit-dataset)"
    step("load merged", load("merged", export_ref=True), needs=[mg])
    step("convert v2.1 -> v3 (convert_dataset_v21_to_v30)", convert, needs=[e21])
    cv = "convert v2.1 -> v3 (convert_dataset_v21_to_v30)"
    step("load converted", load("converted"), needs=[cv])
    step("import v3 (demos --from-lerobot)", import_back("v3", per_task), needs=[e3])
    step("import v2.1 (demos --from-lerobot)", import_back("v2.1", per_task), needs=[e21])
    step("import split/train (demos --from-lerobot)", import_back("split/train", half), needs=[sp])
    step("import split/val (demos --from-lerobot)", import_back("split/val", half), needs=[sp])
    step("import merged (demos --from-lerobot)", import_back("merged", per_task), needs=[mg])
    step("import converted (demos --from-lerobot)", import_back("converted", per_task), needs=[cv])

    result = {"benchmark": "lerobot_roundtrip", "preset": args.preset,
              "demos": {"episodes": n_eps, "frames": int(sum(e.length for e in ref.episodes)),
                        "tasks": [t.task_id for t in ref.ann.tasks]},
              "versions": _versions(), "pixel_tolerance": PIXEL_TOL,
              "all_passed": all(s["passed"] for s in steps), "steps": steps}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2, default=str) + "\n")
    os.replace(tmp, args.out)
    print(f"{sum(s['passed'] for s in steps)}/{len(steps)} steps passed -> {args.out}")
    return 0 if result["all_passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
