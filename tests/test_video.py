"""Contract: episode videos (stagejax/sim/video.py): an mp4 opencv can read back; H.264 (or
AV1), which browsers play, when the `video` extra (PyAV) is installed."""

import os

import numpy as np
import pytest

from media import mp4_video_codec, read_mp4_frames

from stagejax.errors import InputError
from stagejax.sim import video

BROWSER_FOURCCS = {"avc1", "av01"}  # H.264 and AV1 sample entries in an mp4
BROWSER_H264_PROFILES = {66, 77, 100}  # Baseline, Main, High (8-bit 4:2:0)


def _episode(T=12, res=16):
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (T, 2, res, res, 3), dtype=np.uint8)
    images[:, 0, :, :] = [200, 30, 30]  # camera 0 red, camera 1 noise
    return images


def _write(tmp_path, T=12, name="ep.mp4", **kw):
    return video.write_episode(tmp_path / name, _episode(T), "put the bowl in the drawer",
                               success=np.arange(T) > 8, stages=["pick up the bowl"] * T,
                               fps=20, **kw)


def test_written_video_reads_back(tmp_path):
    T = 12
    path = _write(tmp_path, T)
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
    # the band turns green once the episode has succeeded (frame 9 on)
    band_late = frames[-1][-3].astype(int)  # a row below the text, BGR
    band_early = frames[0][-3].astype(int)
    assert band_late[:, 1].mean() > band_early[:, 1].mean() + 30


@pytest.mark.skipif(video.browser_encoder() is None,
                    reason="the video extra (PyAV with an H.264/AV1 encoder) is not installed")
def test_video_codec_is_browser_playable(tmp_path):
    path = _write(tmp_path, T=9, panel=33)  # odd panel: the writer pads to even (4:2:0)
    codec = mp4_video_codec(path)
    assert codec["fourcc"] in BROWSER_FOURCCS, codec
    if codec["fourcc"] == "avc1":
        assert codec["profile"] in BROWSER_H264_PROFILES, codec
    frames = read_mp4_frames(path)
    assert len(frames) == 9 and frames[0].shape[1] == 66


def test_without_pyav_falls_back_to_mp4v_with_one_warning(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(video, "browser_encoder", lambda: None)
    monkeypatch.setattr(video, "_warned", set())
    _write(tmp_path, T=4, name="a.mp4")
    _write(tmp_path, T=4, name="b.mp4")
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and "mp4v" in err, err
    assert mp4_video_codec(tmp_path / "a.mp4")["fourcc"] == "mp4v"
    assert len(read_mp4_frames(tmp_path / "b.mp4")) == 4


def test_bad_images_raise(tmp_path):
    with pytest.raises(InputError, match="uint8"):
        video.write_episode(tmp_path / "x.mp4", np.zeros((3, 2, 8, 8, 3), np.float32), "t")
    with pytest.raises(InputError, match="stage"):
        video.write_episode(tmp_path / "x.mp4", _episode(3), "t", stages=["a"])
    assert not os.path.exists(tmp_path / "x.mp4")
