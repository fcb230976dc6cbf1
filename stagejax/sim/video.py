"""Episode videos for people: both cameras side by side, upscaled, with a text overlay.

`compose_frame(images, ...)` -> one RGB uint8 frame; `write_episode(path, images, ...)`
writes an mp4 with opencv (atomically: a temp file in the same folder, then `os.replace`).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from stagejax.errors import InputError

PANEL = 256  # pixels per camera panel (nearest-neighbour upscale keeps the real pixels visible)
BAR = 22  # height of one text line in the overlay band
_FONT_SCALE = 0.45


def _cv2():
    import cv2  # opencv-python-headless; imported lazily so the sim imports without it

    return cv2


def _fit(text: str, width: int) -> str:
    """Clip a line so that it fits the frame width (with an ellipsis)."""
    cv2 = _cv2()
    if cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, _FONT_SCALE, 1)[0][0] <= width:
        return text
    while text and cv2.getTextSize(text + "...", cv2.FONT_HERSHEY_SIMPLEX, _FONT_SCALE, 1)[0][0] > width:
        text = text[:-1]
    return text + "..."


def compose_frame(images, lines=(), panel: int = PANEL, success: bool | None = None) -> np.ndarray:
    """RGB uint8[H', W', 3]: cameras u8[C,H,W,3] side by side, `lines` of text below.

    `success` (if given) tints the band green once the episode has succeeded.
    """
    cv2 = _cv2()
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise InputError(f"compose_frame: images must be uint8 [C,H,W,3], got {images.dtype} {images.shape}")
    panels = [cv2.resize(im, (panel, panel), interpolation=cv2.INTER_NEAREST) for im in images]
    top = np.concatenate(panels, axis=1)
    band = np.full((BAR * max(1, len(lines)) + 6, top.shape[1], 3), 24, np.uint8)
    if success:
        band[..., 1] = 80
    for i, line in enumerate(lines):
        cv2.putText(band, _fit(str(line), top.shape[1] - 10), (5, BAR * (i + 1) - 4),
                    cv2.FONT_HERSHEY_SIMPLEX, _FONT_SCALE, (235, 235, 235), 1, cv2.LINE_AA)
    return np.concatenate([top, band], axis=0)


def episode_lines(task: str, step: int, success: bool, stage: str | None = None) -> list[str]:
    lines = [f"task: {task}", f"step {step}   success: {'yes' if success else 'no'}"]
    if stage is not None:
        lines.append(f"stage: {stage}")
    return lines


def write_episode(path, images, task: str, success=False, stages=None, fps: int = 20,
                  panel: int = PANEL, start_step: int = 0) -> str:
    """Write one episode as an mp4 and return its path.

    images: u8[T, C, H, W, 3]; success: bool or bool[T] (per frame; e.g. the success flag
    after each step); stages: None or T phrases (the active stage phrase per frame).
    """
    cv2 = _cv2()
    images = np.asarray(images)
    if images.ndim != 5 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise InputError(f"write_episode({path}): images must be uint8 [T,C,H,W,3], "
                         f"got {images.dtype} {images.shape}")
    T = images.shape[0]
    if T == 0:
        raise InputError(f"write_episode({path}): no frames")
    succ = np.broadcast_to(np.asarray(success, bool), (T,))
    if stages is not None and len(stages) != T:
        raise InputError(f"write_episode({path}): {len(stages)} stage phrases for {T} frames")
    if not isinstance(fps, (int, np.integer)) or fps < 1:
        raise InputError(f"write_episode({path}): fps must be a positive int, got {fps!r}")

    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".mp4", prefix=".tmp-", dir=folder)
    os.close(fd)
    try:
        writer = None
        for t in range(T):
            lines = episode_lines(task, start_step + t, bool(succ[t]),
                                  None if stages is None else stages[t])
            frame = compose_frame(images[t], lines, panel, bool(succ[t]))
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
                if not writer.isOpened():
                    raise OSError(f"opencv cannot open an mp4 writer for {path}")
            writer.write(frame[..., ::-1].copy())  # opencv wants BGR
        writer.release()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path
