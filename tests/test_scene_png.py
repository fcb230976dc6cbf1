"""The scene pictures' PNG writer, read back by an independent decoder (OpenCV)."""

import numpy as np
import pytest

from stagejax.sim.images import png_bytes

cv2 = pytest.importorskip("cv2")


@pytest.mark.parametrize("shape", [(1, 1, 3), (7, 5, 3), (64, 128, 3)])
def test_png_round_trips_through_opencv(shape):
    rgb = np.random.default_rng(sum(shape)).integers(0, 256, shape, dtype=np.uint8)
    bgr = cv2.imdecode(np.frombuffer(png_bytes(rgb), np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(bgr[..., ::-1], rgb)
