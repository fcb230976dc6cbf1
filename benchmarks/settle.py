"""Do objects settle where LIBERO put them? Per task, over LIBERO's 50 evaluation init states:
reset (map the row, then cfg.sim.settle_steps zero-action control steps) and measure every
in-use object's root distance from its LIBERO init position. The settle error is the xy
distance (the 5 mm target, as in tests/test_sim_env.py): LIBERO's rows leave most objects
a few cm above their support (LIBERO's evaluators let them fall during their wait steps), so
the 3-D distance is mostly that designed drop, reported apart as `z_max_mm`.

Diagnosis column: `overlap_rows` counts rows whose mapped pose already interpenetrates by more
than 1 mm between an object and another object or fixture (MuJoCo's own collision on the
replica's host model, table contacts excluded); `xy_clean_max_mm` is the xy error over the
other rows. Contacts that start that deep are pushed apart while settling.

`python benchmarks/settle.py [--tasks 0,1,...] [--rows 50] [--batch 50] [--set sim.X=V]
[--out PATH]` prints a table and writes benchmarks/results/settle_<platform>.json (atomically,
after every task, so a run cut short keeps what it measured). The target is 5 mm.
"""

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_cpu_enable_async_dispatch", False)  # CPU async dispatch hangs: jax-ml/jax#25861

TARGET_MM = 5.0


def _write(path, payload):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=1)
    os.replace(tmp, path)


def _overlap_rows(scene, task_id, slot_pos, slot_quat, fixture_q, depth=0.001):
    """bool[rows]: the mapped pose has a non-table contact deeper than `depth` (host MuJoCo)."""
    import mujoco

    m = scene.mj_models[task_id]
    d = mujoco.MjData(m)
    ids = scene.ids
    out = np.zeros(len(slot_pos), bool)
    for r in range(len(slot_pos)):
        for s in range(len(ids.slot_qadr)):
            a = ids.slot_qadr[s]
            d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = slot_pos[r, s], slot_quat[r, s]
        d.qpos[ids.fixture_qadr] = fixture_q[r]
        mujoco.mj_forward(m, d)
        out[r] = any(c.dist < -depth and ids.table_geom not in (c.geom1, c.geom2) for c in d.contact[:d.ncon])
    return out


def main():
    from stagejax import sim
    from stagejax.config import SimConfig, override, get_preset

    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="0,1,2,3,4,5,6,7,8,9")
    ap.add_argument("--rows", type=int, default=50, help="LIBERO init states per task (first N of 50)")
    ap.add_argument("--batch", type=int, default=50, help="resets per call (fixed shape: one compile)")
    ap.add_argument("--set", action="append", default=[], metavar="sim.FIELD=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    platform = jax.default_backend()
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", f"settle_{platform}.json")
    cfg = override(get_preset("cpu"), args.set).sim if args.set else SimConfig()
    tasks = [int(t) for t in args.tasks.split(",")]

    t0 = time.perf_counter()
    scene = sim.build_scene(cfg)
    reset = jax.jit(jax.vmap(lambda ti, i: sim.reset(scene, ti, i)))
    priv = jax.jit(jax.vmap(lambda s: sim.privileged(scene, s)))
    print(f"scene {time.perf_counter() - t0:.0f} s; settle_steps {cfg.settle_steps}, dt {cfg.physics_dt}", flush=True)
    payload = {"device": str(jax.devices()[0]), "rows": args.rows, "target_mm": TARGET_MM,
               "sim": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}, "set": args.set, "tasks": {}}
    print(f"{'task':>4} {'xy max':>7} {'xy mean':>8} {'z drop max':>10} {'3d max':>7} {'overlap rows':>12} "
          f"{'xy clean max':>12}  worst object (row)", flush=True)
    t_start = time.perf_counter()
    for n_done, t in enumerate(tasks):
        init = jax.tree.map(lambda x: x[:args.rows], sim.libero_init_states(scene, t))
        n = args.rows
        finals = []
        for a in range(0, n, args.batch):
            idx = np.minimum(np.arange(a, a + args.batch), n - 1)
            st = reset(jnp.full(len(idx), t, jnp.int32), jax.tree.map(lambda x: x[idx], init))
            finals.append(np.asarray(priv(st).slot_pos))
        got = np.concatenate(finals)[:n]  # [rows, S, 3]
        want = np.asarray(init.slot_pos)
        use = np.asarray(scene.task_params.slot_in_use[t])
        task = sim.TASKS[t]
        slots = [s for s in range(use.size) if use[s]]
        d = got[:, slots] - want[:, slots]
        dist, dxy, dz = np.linalg.norm(d, axis=-1), np.linalg.norm(d[..., :2], axis=-1), np.abs(d[..., 2])
        per_obj = {task.objects[task.slots.index(s)]: {"max_mm": 1000 * float(dist[:, k].max()),
                                                       "mean_mm": 1000 * float(dist[:, k].mean()),
                                                       "xy_max_mm": 1000 * float(dxy[:, k].max()),
                                                       "z_max_mm": 1000 * float(dz[:, k].max())}
                   for k, s in enumerate(slots)}
        row, k = np.unravel_index(np.argmax(dxy), dxy.shape)
        worst = task.objects[task.slots.index(slots[k])]
        overlap = _overlap_rows(scene, t, np.asarray(init.slot_pos), np.asarray(init.slot_quat), np.asarray(init.fixture_q))
        clean = dxy[~overlap]
        rec = {"task": task.language, "xy_max_mm": 1000 * float(dxy.max()), "xy_mean_mm": 1000 * float(dxy.mean()),
               "z_max_mm": 1000 * float(dz.max()), "max_3d_mm": 1000 * float(dist.max()),
               "mean_3d_mm": 1000 * float(dist.mean()), "overlap_rows": [int(r) for r in np.flatnonzero(overlap)],
               "xy_clean_max_mm": 1000 * float(clean.max()) if clean.size else 0.0,
               "worst_object": worst, "worst_row": int(row), "objects": per_obj,
               "finite": bool(np.isfinite(got).all())}
        payload["tasks"][str(t)] = rec
        payload["seconds"] = time.perf_counter() - t0
        _write(out, payload)
        el = time.perf_counter() - t_start
        eta = el / (n_done + 1) * (len(tasks) - n_done - 1)
        print(f"{t:>4} {rec['xy_max_mm']:>7.2f} {rec['xy_mean_mm']:>8.2f} {rec['z_max_mm']:>10.1f} "
              f"{rec['max_3d_mm']:>7.1f} {len(rec['overlap_rows']):>12d} {rec['xy_clean_max_mm']:>12.2f}  "
              f"{worst} ({row})   [{el:.0f} s, ETA {eta:.0f} s]", flush=True)
    allmax = max(v["xy_max_mm"] for v in payload["tasks"].values())
    payload["xy_max_mm"] = allmax
    payload["tasks_over_target"] = [int(t) for t, v in payload["tasks"].items() if v["xy_max_mm"] >= TARGET_MM]
    _write(out, payload)
    print(f"max over tasks {allmax:.2f} mm; tasks at or over {TARGET_MM} mm: {payload['tasks_over_target']}; "
          f"wrote {out}", flush=True)


if __name__ == "__main__":
    main()
