"""Scene pictures: `write_scene_images(out_dir, cfg)` -> out_dir/scenes/taskN.png.

Uses the pure-JAX camera (`stagejax.sim.camera.render`, LIBERO-flipped like the reference
pictures), agentview left and robot0_eye_in_hand right, 256x256 each, after reset (settled).
"""

from __future__ import annotations

import os
import struct
import zlib

import jax
import numpy as np

from stagejax._host import atomic_write_bytes
# the sim's modules, not the `stagejax.sim` facade: the facade re-exports this module's
# `write_scene_images`, and the pictures need no input checks
from stagejax.sim import camera, env, initstates
from stagejax.sim.scene import build_scene
from stagejax.sim.tasks import TASKS


def png_bytes(rgb: np.ndarray) -> bytes:
    """An 8-bit RGB PNG of a (H, W, 3) uint8 array (stdlib zlib: no image library needed)."""
    rgb = np.ascontiguousarray(rgb, np.uint8)
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))  # filter type 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6))
            + chunk(b"IEND", b""))


def write_scene_images(out_dir, cfg, resolution: int = 256):
    """Every task's picture at LIBERO's init state 0 (settled) -> the paths written."""
    scene = build_scene(cfg.sim)
    reset = jax.jit(lambda ti, i: env.reset(scene, ti, i))
    draw = jax.jit(lambda s: camera.render(env.render_inputs(scene, s), resolution))
    folder = os.path.join(out_dir, "scenes")
    os.makedirs(folder, exist_ok=True)
    paths = []
    for t in range(len(TASKS)):
        init = jax.tree_util.tree_map(lambda x: x[0], initstates.libero_init_states(scene, t))
        img = np.asarray(draw(reset(np.int32(t), init)))
        pic = np.concatenate([img[0], img[1]], axis=1)
        path = os.path.join(folder, f"task{t}.png")
        atomic_write_bytes(path, png_bytes(pic))
        paths.append(path)
    return paths
