"""Env control steps per second and compile time of the shared LIBERO-10 MJX env.

All ten tasks share one compiled step; envs are spread round-robin over the tasks.
`python benchmarks/sim.py [--n-envs 1 10 50] [--steps 20] [--out PATH]` prints a table and
writes benchmarks/results/sim_<platform>.json after every row (a run cut short keeps what it
measured).
"""

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp

from stagejax import sim

jax.config.update("jax_cpu_enable_async_dispatch", False)  # CPU async dispatch hangs: jax-ml/jax#25861
from stagejax.config import SimConfig


def main():
    ap = argparse.ArgumentParser()
    gpu = jax.default_backend() == "gpu"
    ap.add_argument("--n-envs", type=int, nargs="+", default=[10, 50, 500] if gpu else [1, 10, 50])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    cfg = SimConfig()
    t0 = time.time()
    scene = sim.build_scene(cfg)
    build_s = time.time() - t0
    inits = [jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(scene, t)) for t in range(10)]
    rows = []
    for n in args.n_envs:
        tid = jnp.arange(n) % 10
        init = jax.tree_util.tree_map(lambda *x: jnp.stack(x)[tid], *inits)
        reset = jax.jit(jax.vmap(lambda ti, i: sim.reset(scene, ti, i)))
        step = jax.jit(jax.vmap(lambda s, a: sim.step(scene, s, a)))
        t0 = time.time()
        st = jax.block_until_ready(reset(tid, init))
        reset_compile = time.time() - t0
        a = jnp.zeros((n, 7)).at[:, 0].set(0.3)
        t0 = time.time()
        st = jax.block_until_ready(step(st, a))
        step_compile = time.time() - t0
        t0 = time.time()
        for k in range(args.steps):
            st = step(st, a * (1 - 2 * (k % 2)))
        jax.block_until_ready(st)
        dt = time.time() - t0
        rows.append({"n_envs": n, "env_steps_per_s": n * args.steps / dt, "ms_per_control_step": 1000 * dt / args.steps,
                     "reset_compile_s": reset_compile, "step_compile_s": step_compile})
        print(f"n_envs {n:5d}  {rows[-1]['env_steps_per_s']:10.1f} env steps/s  "
              f"{rows[-1]['ms_per_control_step']:8.1f} ms/step  compile reset {reset_compile:.1f}s step {step_compile:.1f}s",
              flush=True)
        _write(args.out, cfg, build_s, rows)


def _write(path, cfg, build_s, rows):
    dev = jax.devices()[0]
    out = {"platform": jax.default_backend(), "device": getattr(dev, "device_kind", str(dev)),
           "cpu_count": os.cpu_count(), "config": {k: getattr(cfg, k) for k in
           ("physics_dt", "solver", "iterations", "ls_iterations", "max_geom_pairs", "max_contact_points")},
           "substeps": cfg.substeps, "scene_build_s": build_s,
           "note": "one compiled step for all 10 tasks (compile time is per program, shared by every task)",
           "rows": rows}
    path = path or os.path.join(os.path.dirname(__file__), "results", f"sim_{jax.default_backend()}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(path + ".tmp", path)
    print("wrote", path)


if __name__ == "__main__":
    main()
