"""Idle frames in a demos folder: how many recorded steps are no-ops by OpenVLA's rule.

    python benchmarks/idle_frames.py DEMOS_DIR [--json OUT.json]

NVIDIA's LIBERO-10 recipe trains on `libero_10_no_noops`, the conversion that drops LIBERO's
idle frames with OpenVLA's test: a step is a no-op when the norm of its first six action
values (translation and rotation) is below 1e-4 and its gripper command equals the previous
step's. This counts such steps in each task file of a demos folder (`OUT/demos/task{N}.npz`,
the frames training sees), per task and in all, and where they fall (which fine stage), so that
the README can say how far the experts' dwells at grasps and releases put idle frames into
the demos that LIBERO's no-op filter would remove. Reads numpy files only (no JAX).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re

import numpy as np

NOOP_NORM = 1e-4  # OpenVLA's regenerate_libero_dataset.py threshold


def noop_mask(action: np.ndarray) -> np.ndarray:
    """bool[T]: step t is a no-op (OpenVLA's rule; the first step compares with nothing)."""
    action = np.asarray(action, np.float64)
    still = np.linalg.norm(action[:, :6], axis=1) < NOOP_NORM
    same_grip = np.concatenate([[False], action[1:, 6] == action[:-1, 6]])
    return still & same_grip


def count(demos_dir: str) -> dict:
    tasks = {}
    for path in sorted(glob.glob(os.path.join(demos_dir, "task*.npz")),
                       key=lambda p: int(re.findall(r"\d+", os.path.basename(p))[0])):
        with np.load(path) as f:
            action, stage = f["action"], f["stage"]
            starts, lengths = f["episode_start"], f["episode_length"]
        idle = np.zeros(len(action), bool)
        for s, n in zip(starts, lengths):
            idle[s:s + n] = noop_mask(action[s:s + n])
        by_stage = {str(int(k)): int(idle[stage == k].sum()) for k in np.unique(stage)}
        tid = int(re.findall(r"\d+", os.path.basename(path))[0])
        tasks[str(tid)] = {"demos": int(len(lengths)), "frames": int(len(action)),
                           "idle": int(idle.sum()), "share": round(float(idle.mean()), 4),
                           "mean_length": round(float(np.mean(lengths)), 1),
                           "mean_length_without_idle": round(float(np.mean(lengths) - idle.sum() / len(lengths)), 1),
                           "idle_by_fine_stage": by_stage}
    frames = sum(t["frames"] for t in tasks.values())
    idle = sum(t["idle"] for t in tasks.values())
    return {"demos_dir": os.path.abspath(demos_dir), "rule": f"|a[:6]| < {NOOP_NORM} and gripper unchanged",
            "frames": frames, "idle": idle, "share": round(idle / frames, 4) if frames else None,
            "tasks": tasks}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos_dir")
    ap.add_argument("--json", default=None, help="write the figures here too")
    args = ap.parse_args(argv)
    res = count(args.demos_dir)
    print(f"{'task':>4} {'demos':>5} {'frames':>7} {'idle':>6} {'share':>6} {'mean len':>8} {'w/o idle':>8}")
    for t, r in res["tasks"].items():
        print(f"{t:>4} {r['demos']:>5} {r['frames']:>7} {r['idle']:>6} {r['share']:>6.1%} "
              f"{r['mean_length']:>8.1f} {r['mean_length_without_idle']:>8.1f}")
    if res["frames"]:
        print(f" all {'':>5} {res['frames']:>7} {res['idle']:>6} {res['share']:>6.1%}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json + ".tmp", "w") as f:
            json.dump(res, f, indent=1)
        os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
