"""Scene pictures: `write_scene_images(out_dir, cfg)` -> out_dir/scenes/taskN.png.

Uses the pure-JAX camera (`stagejax.sim.camera.render`, LIBERO-flipped like the reference
pictures), agentview left and robot0_eye_in_hand right, 256x256 each, after reset (settled).
"""

from __future__ import annotations

import os

import jax
import numpy as np


def write_scene_images(out_dir, cfg, resolution: int = 256):
    import cv2

    from stagejax import sim
    from stagejax.sim import camera

    scene = sim.build_scene(cfg.sim)
    reset = jax.jit(lambda ti, i: sim.reset(scene, ti, i))
    draw = jax.jit(lambda s: camera.render(sim.render_inputs(scene, s), resolution))
    folder = os.path.join(out_dir, "scenes")
    os.makedirs(folder, exist_ok=True)
    paths = []
    for t in range(len(sim.TASKS)):
        init = jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(scene, t))
        img = np.asarray(draw(reset(np.int32(t), init)))
        pic = np.concatenate([img[0], img[1]], axis=1)
        path = os.path.join(folder, f"task{t}.png")
        tmp = path + ".tmp.png"
        cv2.imwrite(tmp, pic[..., ::-1])
        os.replace(tmp, path)
        paths.append(path)
    return paths
