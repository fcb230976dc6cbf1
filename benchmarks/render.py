"""Camera benchmark: images/s of the pure-JAX cameras, and env control steps/s with the two
cameras rendered every 8 control steps (as a rollout executes 8-step action chunks).

    python benchmarks/render.py [--scene real|test] [--n-envs 1 10] [--resolutions 32 64]

`--scene real` uses `stagejax.sim.build_scene` (task 0, LIBERO init state 0); `test` a
small MJCF (table, arm-like capsules, 100 boxes) that needs only mujoco. Compile time is
reported separately from run time (median of --reps timed calls after one warm-up).
Prints a table; writes benchmarks/results/render_<platform>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from stagejax.sim import camera  # noqa: E402

CHUNK = 8  # control steps per rendered observation (GR00T's LIBERO chunk execution)


def _timed(fn, *args, reps):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs)


# ----------------------------------------------------------------------------- scenes


def _test_scene():
    import mujoco
    from mujoco import mjx

    rng = np.random.default_rng(0)
    geoms = ['<geom type="plane" size="0 0 1" rgba="0.3 0.3 0.3 1"/>',
             '<geom type="box" pos="0 0 0.4" size="0.5 0.6 0.02" rgba="0.6 0.4 0.2 1"/>']
    for _ in range(100):
        p = rng.uniform([-0.3, -0.4, 0.42], [0.3, 0.4, 0.6])
        s = rng.uniform(0.005, 0.04, 3)
        c = rng.uniform(0, 1, 3)
        geoms.append(f'<geom type="box" pos="{p[0]} {p[1]} {p[2]}" size="{s[0]} {s[1]} {s[2]}" '
                     f'euler="0 0 {rng.uniform(0, 3)}" rgba="{c[0]} {c[1]} {c[2]} 1" '
                     'contype="0" conaffinity="0"/>')
    for _ in range(10):
        p = rng.uniform([-0.6, -0.1, 0.5], [-0.3, 0.1, 1.0])
        geoms.append(f'<geom type="capsule" pos="{p[0]} {p[1]} {p[2]}" size="0.05 0.1" '
                     'rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>')
    xml = f"""<mujoco><option timestep="0.005"/><worldbody>{''.join(geoms)}
      <body name="ball" pos="0 0 0.6"><freejoint/><geom type="sphere" size="0.04" rgba="1 0 0 1"/></body>
      <body name="crate" pos="0.1 0.1 0.6"><freejoint/><geom type="box" size="0.03 0.03 0.03" rgba="0 0 1 1"/></body>
      <camera name="agentview" pos="0.6066 0 0.96" xyaxes="0 1 0 -0.5288 0 0.8488" fovy="45"/>
      <camera name="wrist" pos="-0.1 0 0.9" xyaxes="0 -1 0 1 0 0" fovy="75"/>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    mx = mjx.put_model(m)
    gt = np.asarray(m.geom_type, np.int32)

    def inputs(d):
        return camera.RenderInputs(gt, jnp.asarray(m.geom_size, jnp.float32),
                                   jnp.asarray(m.geom_rgba, jnp.float32), d.geom_xpos, d.geom_xmat,
                                   jnp.ones(m.ngeom, bool), d.cam_xpos, d.cam_xmat,
                                   jnp.asarray(m.cam_fovy, jnp.float32))

    def step(d, action):
        d = d.replace(qvel=d.qvel.at[:3].add(0.01 * action[:3]))
        for _ in range(10):  # 20 Hz control at 5 ms physics
            d = mjx.step(mx, d)
        return d

    state0 = jax.jit(lambda: mjx.forward(mx, mjx.make_data(mx)))()
    return {"name": "test", "ngeom": int(m.ngeom), "state0": state0, "inputs": inputs,
            "step": step}


def _real_scene(preset):
    from stagejax import config, sim
    from stagejax.sim import env

    cfg = config.get_preset(preset)
    t0 = time.perf_counter()
    scene = sim.build_scene(cfg.sim)
    build_s = time.perf_counter() - t0
    init = jax.tree.map(lambda x: x[0], sim.libero_init_states(scene, 0))
    t0 = time.perf_counter()
    state0 = jax.block_until_ready(jax.jit(lambda i: env.reset(scene, 0, i))(init))
    reset_s = time.perf_counter() - t0
    gt = np.asarray(scene.mj_model.geom_type, np.int32)
    visible = int(np.asarray(env.render_inputs(scene, state0).geom_visible).sum())
    return {"name": "real (stagejax.sim.build_scene, task 0, init 0)",
            "ngeom": int(scene.mj_model.ngeom), "visible_geoms_task0": visible,
            "build_s": build_s, "first_reset_incl_compile_s": reset_s, "state0": state0,
            "inputs": lambda s: env.render_inputs(scene, s)._replace(geom_type=gt),
            "step": lambda s, a: env.step(scene, s, a)}


# ----------------------------------------------------------------------------- benchmark


def run(scene, n_envs_list, resolutions, reps, chunk_resolution, save=lambda rows: None,
        chunk=True):
    rows = []
    for n in n_envs_list:
        states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), scene["state0"])
        for res in resolutions:
            render = jax.jit(jax.vmap(lambda s: camera.render(scene["inputs"](s), res)))
            c, t = _timed(render, states, reps=reps)
            rows.append({"kind": "render", "n_envs": n, "resolution": res, "compile_s": c,
                         "run_s": t, "images_per_s": 2 * n / t})
            print(f"render  n={n:5d} res={res:3d}  compile {c:7.2f}s  run {t * 1e3:9.2f} ms  "
                  f"{2 * n / t:12.1f} images/s", flush=True)
            save(rows)
        if not chunk:
            continue
        actions = jax.random.uniform(jax.random.PRNGKey(0), (CHUNK, n, 7), minval=-1, maxval=1)
        # One jit'd batched control step called 8 times, then one jit'd render: the same work
        # as a rollout's scanned chunk. (Compiling a lax.scan over the full env step took
        # over 9 minutes on the shared 2-core CPU, so the chunk is driven from the host.)
        step_fn = jax.jit(jax.vmap(scene["step"]))
        render_fn = jax.jit(jax.vmap(lambda x: camera.render(scene["inputs"](x), chunk_resolution)))

        def steps_only(s, a):
            for t in range(CHUNK):
                s = step_fn(s, a[t])
            return s

        def steps_and_render(s, a):
            s = steps_only(s, a)
            return s, render_fn(s)

        c8, t8 = _timed(steps_only, states, actions, reps=reps)
        cc, tc = _timed(steps_and_render, states, actions, reps=reps)
        render_t = next(r["run_s"] for r in rows if r["kind"] == "render" and r["n_envs"] == n
                        and r["resolution"] == chunk_resolution) if chunk_resolution in resolutions else None
        row = {"kind": "rollout_chunk", "n_envs": n, "resolution": chunk_resolution,
               "steps_per_chunk": CHUNK, "compile_steps_s": c8, "run_8_steps_s": t8,
               "compile_chunk_s": cc, "run_chunk_s": tc,
               "env_steps_per_s_no_render": CHUNK * n / t8,
               "env_steps_per_s_render_every_8": CHUNK * n / tc,
               "render_over_8_steps": (render_t / t8) if render_t else (tc - t8) / t8}
        rows.append(row)
        print(f"chunk   n={n:5d} res={chunk_resolution:3d}  8 steps {t8 * 1e3:9.2f} ms  "
              f"8 steps+render {tc * 1e3:9.2f} ms  {row['env_steps_per_s_render_every_8']:10.1f} "
              f"env steps/s  render/8steps {row['render_over_8_steps']:.2f}x  "
              f"(compile {c8:.1f}s / {cc:.1f}s)", flush=True)
        save(rows)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", choices=["real", "test"], default="real")
    ap.add_argument("--preset", default="cpu", help="sim preset for --scene real")
    ap.add_argument("--n-envs", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--chunk-resolution", type=int, default=64)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-chunk", action="store_true",
                    help="render only (skip the 8-step rollout chunks; their compile is slow on CPU)")
    ap.add_argument("--out", default=None, help="JSON path (default results/render_<platform>.json)")
    args = ap.parse_args(argv)

    platform = jax.default_backend()
    device = str(jax.devices()[0].device_kind)
    print(f"platform {platform} ({device}), jax {jax.__version__}, scene {args.scene}", flush=True)
    scene = _test_scene() if args.scene == "test" else _real_scene(args.preset)
    meta = {k: v for k, v in scene.items() if k not in ("state0", "inputs", "step")}
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                   f"render_{platform}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)

    def save(rows):  # after every row, atomically, so a killed run keeps what it measured
        result = {"platform": platform, "device": device, "jax": jax.__version__,
                  "scene": meta, "preset": args.preset if args.scene == "real" else None,
                  "rows": rows}
        tmp = out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f, indent=1)
        os.replace(tmp, out)

    rows = run(scene, args.n_envs, args.resolutions, args.reps, args.chunk_resolution, save,
               chunk=not args.no_chunk)

    print(f"\n| kind | n_envs | res | run (ms) | images/s or env steps/s | compile (s) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if r["kind"] == "render":
            print(f"| render | {r['n_envs']} | {r['resolution']} | {r['run_s'] * 1e3:.2f} | "
                  f"{r['images_per_s']:.1f} img/s | {r['compile_s']:.1f} |")
        else:
            print(f"| 8 steps + render | {r['n_envs']} | {r['resolution']} | {r['run_chunk_s'] * 1e3:.2f} | "
                  f"{r['env_steps_per_s_render_every_8']:.1f} steps/s (no render "
                  f"{r['env_steps_per_s_no_render']:.1f}; render/8 steps "
                  f"{r['render_over_8_steps']:.2f}x) | {r['compile_chunk_s']:.1f} |")
    print("wrote", out)


if __name__ == "__main__":
    main()
