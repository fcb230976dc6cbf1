"""Episode videos (`--video none|failures|all`) by a second pass over the chosen episodes.

The main evaluation scan keeps no frames. For the episodes to film, the same closed loop is
run again with `record_frames=True` and the same per-episode keys; since an episode's result
depends only on (seed, task, episode), the second pass retraces the first (checked: success
and steps must agree). Files are `<interface>_task<T>_init<II>_ep<EEE>_<success|failure>.mp4`
(unique per episode: episodes e and e + 50 share an init state but not a name), 20 fps, the
cameras side by side.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from stagejax.config import INTERFACES
from stagejax.errors import ConfigError

VIDEO_MODES = ("none", "failures", "all")


def video_name(interface: str, task_id: int, init_state: int, episode: int, success: bool) -> str:
    outcome = "success" if success else "failure"
    return f"{interface}_task{task_id}_init{init_state:02d}_ep{episode:03d}_{outcome}.mp4"


def select_episodes(records, which: str) -> np.ndarray:
    if which not in VIDEO_MODES:
        raise ConfigError(f"--video {which!r}: choose from {list(VIDEO_MODES)}")
    if which == "none":
        return np.zeros((0,), np.int64)
    if which == "failures":
        return np.flatnonzero(~np.asarray(records.success, bool))
    return np.arange(len(records))


def episode_frames(obs_frames, steps: int, min_size: int = 128) -> np.ndarray:
    """Per-control-step observations (R, stride, C, H, W, 3) -> video frames (steps, H', W', 3):
    cameras side by side, upscaled by an integer factor (nearest) to at least `min_size`."""
    imgs = np.asarray(obs_frames)
    imgs = imgs.reshape((-1,) + imgs.shape[2:])[: max(int(steps), 1)]  # (T, C, H, W, 3)
    t, c, h, w, _ = imgs.shape
    frames = imgs.transpose(0, 2, 1, 3, 4).reshape(t, h, c * w, 3)
    scale = max(1, -(-min_size // h))
    if scale > 1:
        frames = frames.repeat(scale, axis=1).repeat(scale, axis=2)
    return np.ascontiguousarray(frames)


def write_mp4(path, frames, fps: int = 20) -> Path:
    """uint8 (T, H, W, 3) RGB -> mp4 written atomically (stagejax.sim.video when present)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.mp4", dir=path.parent)
    os.close(fd)
    try:
        try:
            from stagejax.sim import video as sim_video  # the sim's writer, if built
        except ImportError:
            sim_video = None
        if sim_video is not None and hasattr(sim_video, "write_mp4"):
            sim_video.write_mp4(tmp, frames, fps=fps)
        else:
            import cv2

            h, w = frames.shape[1:3]
            writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
            if not writer.isOpened():
                raise OSError(f"cannot open a video writer for {path}")
            for f in frames:
                writer.write(np.ascontiguousarray(f[..., ::-1]))  # RGB -> BGR
            writer.release()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def save_videos(scene, policy_params, progress_params, interface, prompts, norm_stats, cfg,
                records, out_dir, which: str = "failures", *, n_envs=None, devices=None,
                fps=None, log=None) -> list[Path]:
    """Re-run the selected episodes of `records` with frames and write one mp4 each."""
    from stagejax.rollout import evaluation

    idx = select_episodes(records, which)
    if len(idx) == 0:
        return []
    sub = records.select(idx)
    name = INTERFACES[evaluation._interface_code(interface)]
    res, _ = evaluation.run_episodes(scene, policy_params, progress_params, interface, prompts,
                                     norm_stats, cfg, sub.task_id, sub.episode, n_envs=n_envs,
                                     devices=devices, record_frames=True, log=log,
                                     label=f"video {name}")
    mismatch = np.flatnonzero((res.success != sub.success) | (res.steps != sub.steps))
    if len(mismatch) and log is not None:
        log(f"[video] warning: {len(mismatch)} re-run episode(s) differ from the evaluation "
            f"(first: task {sub.task_id[mismatch[0]]}, episode {sub.episode[mismatch[0]]})")
    fps = int(fps or round(cfg.sim.control_hz))
    paths = []
    for j in range(len(sub)):
        frames = episode_frames(res.frames["images"][j], int(res.steps[j]))
        fname = video_name(name, int(sub.task_id[j]), int(sub.init_state[j]),
                           int(sub.episode[j]), bool(sub.success[j]))
        paths.append(write_mp4(Path(out_dir) / fname, frames, fps))
    return paths
