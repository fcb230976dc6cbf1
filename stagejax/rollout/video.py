"""Episode videos (`--video none|failures|all`) by a second pass over the chosen episodes.

The main evaluation scan keeps no frames. For the episodes to film, the same closed loop is
run again with `record_frames=True` and the same per-episode keys; since an episode's result
depends only on (seed, task, episode), the second pass retraces the first (checked: success
and steps must agree). Files are `<interface>_task<T>_init<II>_ep<EEE>_<success|failure>.mp4`
(unique per episode: episodes e and e + 50 share an init state but not a name), 20 fps, the
cameras side by side under a band with the task, step, success, the active stage and the
progress estimate (`stagejax.sim.video.write_episode`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stagejax import interface_registry
from stagejax.data.stages import annotation_set
from stagejax.errors import ConfigError, InputError
from stagejax.model.interfaces import interface_code
from stagejax.rollout import evaluation  # one direction only: evaluation never imports video
from stagejax.sim import video as sim_video
from stagejax.sim.tasks import TASKS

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


def episode_frames(obs_frames, steps: int) -> np.ndarray:
    """Per-control-step observations (R, stride, C, H, W, 3) -> the episode's first `steps`
    frames (steps, C, H, W, 3)."""
    imgs = np.asarray(obs_frames)
    return imgs.reshape((-1,) + imgs.shape[2:])[: max(int(steps), 1)]


def stage_lines(stage, progress, stride: int, steps: int, phrases) -> list[str]:
    """One overlay line per frame: the pointer that conditioned the frame's action chunk, its
    phrase, and the progress estimate the pointer read at that request."""
    stage = np.repeat(np.asarray(stage), stride)[: max(int(steps), 1)]
    prog = np.repeat(np.asarray(progress, np.float32), stride)[: len(stage)]
    lines = []
    for k, p in zip(stage, prog):
        phrase = phrases[k - 1] if 1 <= k <= len(phrases) else ""
        est = "" if not np.isfinite(p) else f"   progress {p:.2f}"
        lines.append(f"{k}/{len(phrases)} {phrase}{est}")
    return lines


def save_videos(scene, agent: evaluation.Agent, cfg, records, out_dir, which: str = "failures",
                *, n_envs=None, devices=None, fps=None, log=None, phrases=None) -> list[Path]:
    """Re-run the selected episodes of `records` (evaluated with `agent`, one checkpoint: a
    group of one) with frames and write one mp4 each: both cameras, with the task, step,
    success, active stage and progress estimate overlaid.

    `phrases[t]` are task t's stage phrases, as the prompts were built (default: the
    selected annotation set's, `cfg.data.annotations`)."""
    idx = select_episodes(records, which)
    if len(idx) == 0:
        return []
    sub = records.select(idx)
    if isinstance(agent.interface, str) or len(agent.interface) != 1:
        raise InputError(f"save_videos: one checkpoint's agent (interface [name]), got "
                         f"interface {agent.interface!r}")
    name = interface_registry.names()[interface_code(agent.interface[0])]
    (res,), _ = evaluation.run_episodes(scene, agent, cfg, sub.task_id, sub.episode, n_envs=n_envs,
                                     devices=devices, record_frames=True, log=log,
                                     label=f"video {name}")
    mismatch = np.flatnonzero((res.success != sub.success) | (res.steps != sub.steps))
    if len(mismatch) and log is not None:
        log(f"[video] warning: {len(mismatch)} re-run episode(s) differ from the evaluation "
            f"(first: task {sub.task_id[mismatch[0]]}, episode {sub.episode[mismatch[0]]})")
    fps = int(fps or round(cfg.sim.control_hz))
    phrases = annotation_set(cfg.data.annotations).phrases if phrases is None else phrases
    stride = cfg.rollout.action_stride
    paths = []
    for j in range(len(sub)):
        task, steps = int(sub.task_id[j]), int(res.steps[j])
        images = episode_frames(res.frames.images[j], steps)
        success = np.zeros(len(images), bool)
        success[-1] = bool(res.success[j])  # an episode ends at its first success step
        fname = video_name(name, task, int(sub.init_state[j]), int(sub.episode[j]),
                           bool(sub.success[j]))
        path = Path(out_dir) / fname
        sim_video.write_episode(path, images, TASKS[task].language, success=success,
                                stages=stage_lines(res.stage[j], res.progress[j], stride, steps,
                                                   phrases[task]), fps=fps)
        paths.append(path)
    return paths
