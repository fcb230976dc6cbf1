"""Contract: episode videos (stagejax/sim/video.py): an mp4 opencv can read back."""

import os

import numpy as np
import pytest

from media import read_mp4_frames

from stagejax.errors import InputError
from stagejax.sim import video


def _episode(T=12, res=16):
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (T, 2, res, res, 3), dtype=np.uint8)
    images[:, 0, :, :] = [200, 30, 30]  # camera 0 red, camera 1 noise
    return images


def test_written_video_reads_back(tmp_path):
    T = 12
    path = video.write_episode(tmp_path / "ep.mp4", _episode(T), "put the bowl in the drawer",
                               success=np.arange(T) > 8, stages=["pick up the bowl"] * T, fps=20)
    assert os.path.exists(path)
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp")]  # temp file renamed
    frames = read_mp4_frames(path)
    assert len(frames) == T
    h, w = frames[0].shape[:2]
    assert w == 2 * video.PANEL and h > video.PANEL  # two 256-px panels side by side + text
    # the left panel is camera 0's solid red (BGR on read), up to compression
    centre = frames[0][video.PANEL // 2, video.PANEL // 2].astype(int)
    assert centre[2] > 150 and centre[0] < 80 and centre[1] < 80
    # the text band carries the overlay (bright pixels on a dark band)
    assert (frames[0][video.PANEL + 2:] > 180).any()


def test_bad_images_raise(tmp_path):
    with pytest.raises(InputError, match="uint8"):
        video.write_episode(tmp_path / "x.mp4", np.zeros((3, 2, 8, 8, 3), np.float32), "t")
    with pytest.raises(InputError, match="stage"):
        video.write_episode(tmp_path / "x.mp4", _episode(3), "t", stages=["a"])
    assert not os.path.exists(tmp_path / "x.mp4")
