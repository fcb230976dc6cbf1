"""Episode videos for people, and the project's one mp4 writer.

`compose_frame(images, ...)` -> one RGB uint8 frame; `write_episode(path, images, ...)`
writes an episode's mp4 atomically (a temp file in the same folder, then `os.replace`).
`Mp4Writer` is the H.264 (or AV1) encoder every video of the project goes through (the
episode videos here, the demos' videos, `data.lerobot`'s dataset videos); each caller's
settings (pixel format, encoder options, frame timestamps) are its arguments.

Codec: H.264 (yuv420p, `+faststart`), which browsers and GitHub play, through PyAV (`pip
install 'stagejax[video]'`); AV1 when that PyAV build has no H.264 encoder. Without PyAV the
video falls back to opencv's MPEG-4 Part 2 (`mp4v`, playable by VLC/ffmpeg but not by
browsers), with one warning. The overlay is drawn with opencv either way.
"""

from __future__ import annotations

import os
import sys
from fractions import Fraction

import numpy as np

from stagejax._host import atomic_path
from stagejax.errors import InputError

PANEL = 256  # pixels per camera panel (nearest-neighbour upscale keeps the real pixels visible)
BAR = 22  # height of one text line in the overlay band
_FONT_SCALE = 0.45


# Browser-playable encoders in order of preference (PyAV's manylinux wheels ship libx264
# and SVT-AV1; a PyAV built on a system ffmpeg may have only some of them).
ENCODERS = ("libx264", "libopenh264", "libsvtav1", "libaom-av1")
EPISODE_X264_OPTIONS = {"crf": "20", "preset": "fast"}  # the episode videos' libx264 settings
VIDEO_HINT = "pip install 'stagejax[video]'"
_warned: set[str] = set()


def _cv2():
    try:
        import cv2  # optional extra: video (opencv-python-headless); the sim imports without it
    except ImportError:
        raise InputError("episode videos need opencv for the overlay: "
                         "pip install 'stagejax[video]'") from None
    return cv2


def _warn_once(key: str, msg: str) -> None:
    if key not in _warned:
        _warned.add(key)
        print(f"warning: {msg}", file=sys.stderr, flush=True)


def browser_encoder() -> str | None:
    """The first of `ENCODERS` this PyAV can write, or None (no PyAV, or none of them)."""
    try:
        import av  # optional extra: video (PyAV)
    except ImportError:
        return None
    for name in ENCODERS:
        try:
            av.codec.Codec(name, "w")
        except Exception:  # av.codec.codec.UnknownCodecError: not in this ffmpeg build
            continue
        return name
    return None


class Mp4Writer:
    """The project's mp4 writer: RGB uint8 frames through PyAV's `encoder` into an mp4 with
    `+faststart` (playable while loading). yuv420p (what browsers decode) needs even sizes:
    odd ones are padded by repeating the edge. Frame i is stamped at i / fps (LeRobot's
    readers seek by timestamp; the same bytes as the encoder's own numbering with libx264 and
    SVT-AV1). `options` are the encoder's (e.g. libx264's crf); `hint` ends the error a PyAV
    without `encoder` gets. `write(rgb, keyframe=True)` makes that frame an I-frame that
    starts a closed GOP (libx264: an IDR), so that a cut there needs no re-encoding."""

    def __init__(self, path, fps: int, width: int, height: int, encoder: str = "libx264", *,
                 pix_fmt: str = "yuv420p", options: dict | None = None, hint: str = VIDEO_HINT):
        try:
            import av  # optional extra: video (PyAV)
        except ImportError:
            raise InputError(f"mp4 videos need PyAV: {hint}") from None
        self._av = av
        even = pix_fmt == "yuv420p"
        self.width, self.height = (width + width % 2, height + height % 2) if even else (width, height)
        self.container = av.open(os.fspath(path), mode="w", format="mp4",
                                 options={"movflags": "+faststart"})
        try:
            self.stream = self.container.add_stream(encoder, rate=fps)
        except Exception as e:  # a PyAV built without this encoder
            self.container.close()
            raise InputError(f"this PyAV has no {encoder} encoder ({e}); {hint}") from None
        self.stream.width, self.stream.height = self.width, self.height
        self.stream.pix_fmt = pix_fmt
        if options:
            self.stream.options = dict(options)
        self._time_base = Fraction(1, fps)
        self._frames = 0

    def write(self, rgb: np.ndarray, keyframe: bool = False) -> None:
        if rgb.shape[:2] != (self.height, self.width):
            pad = ((0, self.height - rgb.shape[0]), (0, self.width - rgb.shape[1]), (0, 0))
            rgb = np.pad(rgb, pad, mode="edge")
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts, frame.time_base = self._frames, self._time_base
        if keyframe:  # libx264 turns a forced I picture into a keyframe (IDR in a closed GOP)
            frame.pict_type = self._av.video.frame.PictureType.I
        self._frames += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():  # flush the encoder's delayed frames
            self.container.mux(packet)
        self.container.close()


class _OpenCVWriter:
    """The fallback: opencv's MPEG-4 Part 2 (`mp4v`)."""

    def __init__(self, path: str, fps: int, width: int, height: int):
        cv2 = _cv2()
        self.writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not self.writer.isOpened():
            raise OSError(f"opencv cannot open an mp4 writer for {path}")

    def write(self, rgb: np.ndarray) -> None:
        self.writer.write(np.ascontiguousarray(rgb[..., ::-1]))  # opencv wants BGR

    def close(self) -> None:
        self.writer.release()


def _open_writer(path: str, fps: int, width: int, height: int):
    encoder = browser_encoder()
    if encoder is not None:
        return Mp4Writer(path, fps, width, height, encoder,
                         options=EPISODE_X264_OPTIONS if encoder == "libx264" else None)
    try:
        import av  # noqa: F401  # optional extra: video (PyAV)
        why = f"this PyAV has none of the encoders {', '.join(ENCODERS)}"
    except ImportError:
        why = f"PyAV is not installed ({VIDEO_HINT})"
    _warn_once("mp4v", f"{why}; writing MPEG-4 Part 2 (mp4v) videos, which browsers do not play")
    return _OpenCVWriter(path, fps, width, height)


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
    """Write one episode as an mp4 (H.264 with the `video` extra, see the module docstring)
    and return its path.

    images: u8[T, C, H, W, 3]; success: bool or bool[T] (per frame; e.g. the success flag
    after each step); stages: None or T phrases (the active stage phrase per frame).
    """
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
    writer = None
    with atomic_path(path, suffix=".mp4") as tmp:  # the encoders pick the container by suffix
        try:
            for t in range(T):
                lines = episode_lines(task, start_step + t, bool(succ[t]),
                                      None if stages is None else stages[t])
                frame = compose_frame(images[t], lines, panel, bool(succ[t]))
                if writer is None:
                    h, w = frame.shape[:2]
                    writer = _open_writer(os.fspath(tmp), fps, w, h)
                writer.write(frame)
            writer.close()
            writer = None
        except BaseException:
            if writer is not None:
                try:
                    writer.close()
                except Exception:  # already failing: the first error is the one to report
                    pass
            raise
    return path
