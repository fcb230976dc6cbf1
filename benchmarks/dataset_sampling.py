"""Time `data.dataset.sample_batch` (jit'd, on device) on a synthetic Dataset of a preset's size.

    python benchmarks/dataset_sampling.py [--preset cpu|paper] [--frames N] [--batch 64]

Prints a table and writes benchmarks/results/dataset_sampling_<preset>_<backend>.json. The
frame count defaults to 10 tasks x demos_per_task x 300 frames (LIBERO-10's typical length).
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.config import get_preset
from stagejax.data import dataset as D


def synthetic(n_frames, cams, res, horizon, episode_len=300):
    rng = np.random.default_rng(0)
    ends = np.minimum((np.arange(n_frames) // episode_len + 1) * episode_len, n_frames)
    return D.Dataset(
        images=jnp.asarray(rng.integers(0, 256, (n_frames, cams, res, res, 3), dtype=np.uint8)),
        state=jnp.asarray(rng.uniform(-1, 1, (n_frames, 8)).astype(np.float32)),
        actions=jnp.asarray(rng.uniform(-1, 1, (n_frames, 7)).astype(np.float32)),
        stage=jnp.ones(n_frames, jnp.int32), phrase_stage=jnp.ones(n_frames, jnp.int32),
        progress=jnp.zeros(n_frames, jnp.float32), task_id=jnp.zeros(n_frames, jnp.int32),
        prompt_id=jnp.zeros(n_frames, jnp.int32), episode_end=jnp.asarray(ends, jnp.int32),
        horizon=horizon)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--iters", type=int, default=200)
    a = ap.parse_args()
    cfg = get_preset(a.preset)
    n = a.frames or 10 * cfg.data.demos_per_task * 300
    b = a.batch or cfg.train.finetune.batch_size
    ds = synthetic(n, len(cfg.camera.cameras), cfg.camera.resolution, cfg.data.horizon)
    f = jax.jit(D.sample_batch, static_argnames="batch_size")
    t0 = time.perf_counter()
    jax.block_until_ready(f(ds, jax.random.key(0), batch_size=b))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(a.iters):
        out = f(ds, jax.random.key(i + 1), batch_size=b)
    jax.block_until_ready(out)
    per = (time.perf_counter() - t0) / a.iters
    row = {"preset": a.preset, "backend": jax.default_backend(), "device": str(jax.devices()[0]),
           "frames": n, "image": [len(cfg.camera.cameras), cfg.camera.resolution], "batch": b,
           "dataset_MB": round(ds.images.nbytes / 2**20, 1), "compile_s": round(compile_s, 3),
           "ms_per_batch": round(per * 1e3, 4)}
    print(f"{'preset':<7} {'backend':<7} {'frames':>7} {'batch':>5} {'MB':>8} {'compile s':>9} {'ms/batch':>9}")
    print(f"{a.preset:<7} {row['backend']:<7} {n:>7} {b:>5} {row['dataset_MB']:>8} "
          f"{row['compile_s']:>9} {row['ms_per_batch']:>9}")
    os.makedirs(os.path.join(os.path.dirname(__file__), "results"), exist_ok=True)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"dataset_sampling_{a.preset}_{row['backend']}.json")
    with open(path + ".tmp", "w") as fh:
        json.dump(row, fh, indent=1)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    main()
