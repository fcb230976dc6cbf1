"""Test helper: read an mp4 back with opencv (an independent decoder of what we wrote)."""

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
