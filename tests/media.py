"""Test helpers for videos: read an mp4 back with opencv (an independent decoder of what we
wrote), and read the codec of its video track straight from the file's MP4 boxes."""

import struct

import cv2


def read_mp4_frames(path) -> list:
    """All frames of `path` as BGR uint8 arrays."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


def mp4_video_codec(path) -> dict:
    """The first sample entry of the file's `stsd` box (ISO/IEC 14496-12 8.5.2): its fourcc
    ('avc1' H.264, 'av01' AV1, 'mp4v' MPEG-4 Part 2) and, for H.264, the profile byte of its
    `avcC` record (ISO/IEC 14496-15 5.3.3.1: 66 Baseline, 77 Main, 100 High; all 4:2:0)."""
    data = open(path, "rb").read()
    i = data.find(b"stsd")
    if i < 4:
        raise AssertionError(f"{path}: no stsd box")
    # box header (size, 'stsd'), version/flags (4), entry_count (4), entry size (4), fourcc (4)
    (count,) = struct.unpack(">I", data[i + 8:i + 12])
    fourcc = data[i + 16:i + 20].decode("ascii", "replace")
    out = {"fourcc": fourcc, "entries": count}
    if fourcc == "avc1":
        j = data.find(b"avcC", i)
        out["profile"] = data[j + 5] if j > 0 else None
    return out
