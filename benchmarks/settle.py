"""Do objects settle where LIBERO put them? Per task, over LIBERO's 50 evaluation init states:
reset (map the row, then cfg.sim.settle_steps zero-action control steps) and measure every
in-use object's root distance from its LIBERO init position. The settle error is the xy
distance (the 5 mm target, as in tests/test_sim_env.py): LIBERO's rows leave most objects
a few cm above their support (LIBERO's evaluators let them fall during their wait steps), so
the 3-D distance is mostly that designed drop, reported apart as `z_max_mm`.

Diagnosis column: `overlap_rows` counts rows whose mapped pose already interpenetrates by more
than 1 mm between an object and another object or fixture (MuJoCo's own collision on the
replica's host model, table contacts excluded); `xy_clean_max_mm` is the xy error over the
other rows. Contacts that start that deep are pushed apart while settling. `libero_overlaps`
lists, per row, the pairs whose LIBERO collision boxes themselves interpenetrate by more than
1 mm (the same model with each object's box replaced by all of LIBERO's boxes for it; fixtures
as in the replica): those offsets are LIBERO's data, not the replica's fit, and
`xy_libero_clean_max_mm` is the xy error over the rows without them.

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


def libero_boxes_model(scene, task_id):
    """Host MjModel of one task with every in-use object's single box replaced by all of LIBERO's
    collision boxes for it (same body frames, same contact bits; fixtures as in the replica)."""
    import re

    import mujoco
    from stagejax.sim import scene as S

    task = scene_tasks()[task_id]
    t = scene.data_json["tasks"][task_id]
    xml = S._mjcf(scene.cfg, scene.layouts[task_id], S._fixture_geometry(scene.data_json), task.scene)
    for obj, s in zip(task.objects, task.slots):
        if s == S.BASKET_SLOT:  # the basket is LIBERO's boxes already
            continue
        boxes = S._body(t, obj + "_main")["collision_geoms"]
        geoms = "".join(S._geom_xml(f"slot{s}_{k}", g, S._OBJECT, (1, 1, 1)) for k, g in enumerate(boxes))
        xml, n = re.subn(rf'<geom name="slot{s}" [^>]*/>', lambda _: geoms, xml)
        assert n == 1, (task_id, obj)
    return mujoco.MjModel.from_xml_string(xml)


def scene_tasks():
    from stagejax.sim.tasks import TASKS
    return TASKS


def overlaps(scene, m, task_id, slot_pos, slot_quat, fixture_q, depth=0.001):
    """Per row, {"objA|objB": depth_mm} of the non-table contacts deeper than `depth` at the
    mapped pose (host MuJoCo on model `m`, which has the replica's bodies and joints)."""
    import mujoco

    d = mujoco.MjData(m)
    ids = scene.ids
    task = scene_tasks()[task_id]
    use = scene.layouts[task_id].slot_in_use
    from stagejax.sim.scene import park_pose

    def name(g):
        b = m.body(m.geom_bodyid[g]).name
        if b.startswith("slot") and int(b[4:]) in task.slots:
            return task.objects[task.slots.index(int(b[4:]))]
        return b

    out = []
    for r in range(len(slot_pos)):
        for s in range(len(ids.slot_qadr)):
            a = ids.slot_qadr[s]
            pos, quat = (slot_pos[r, s], slot_quat[r, s]) if use[s] else park_pose(s)
            d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = pos, quat
        d.qpos[ids.fixture_qadr] = fixture_q[r]
        mujoco.mj_forward(m, d)
        pairs = {}
        for c in d.contact[:d.ncon]:
            if c.dist < -depth and ids.table_geom not in (c.geom1, c.geom2):
                key = "|".join(sorted((name(c.geom1), name(c.geom2))))
                pairs[key] = max(pairs.get(key, 0.0), -1000 * float(c.dist))
        out.append(pairs)
    return out


def _overlap_rows(scene, task_id, slot_pos, slot_quat, fixture_q, depth=0.001):
    """bool[rows]: the mapped pose has a non-table contact deeper than `depth` (host MuJoCo)."""
    got = overlaps(scene, scene.mj_models[task_id], task_id, slot_pos, slot_quat, fixture_q, depth)
    return np.array([bool(p) for p in got])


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
          f"{'xy clean max':>12} {'LIBERO ovl rows':>15} {'xy max w/o them':>15}  worst object (row)", flush=True)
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
        lib = overlaps(scene, libero_boxes_model(scene, t), t, np.asarray(init.slot_pos), np.asarray(init.slot_quat),
                       np.asarray(init.fixture_q))
        lib_rows = np.array([bool(p) for p in lib])
        rep = overlaps(scene, scene.mj_models[t], t, np.asarray(init.slot_pos), np.asarray(init.slot_quat),
                       np.asarray(init.fixture_q))
        worst_row_err = {int(r): {task.objects[task.slots.index(s)]: round(1000 * float(dxy[r, k]), 2)
                                  for k, s in enumerate(slots)} for r in np.flatnonzero(lib_rows)}
        rec = {"task": task.language, "xy_max_mm": 1000 * float(dxy.max()), "xy_mean_mm": 1000 * float(dxy.mean()),
               "z_max_mm": 1000 * float(dz.max()), "max_3d_mm": 1000 * float(dist.max()),
               "mean_3d_mm": 1000 * float(dist.mean()), "overlap_rows": [int(r) for r in np.flatnonzero(overlap)],
               "xy_clean_max_mm": 1000 * float(clean.max()) if clean.size else 0.0,
               "overlaps_mm": {int(r): rep[r] for r in np.flatnonzero(overlap)},
               "libero_overlaps": {int(r): {"libero_mm": lib[r], "replica_mm": rep[r], "xy_err_mm": worst_row_err[int(r)]}
                                   for r in np.flatnonzero(lib_rows)},
               "xy_libero_clean_max_mm": 1000 * float(dxy[~lib_rows].max()) if (~lib_rows).any() else 0.0,
               "worst_object": worst, "worst_row": int(row), "objects": per_obj,
               "finite": bool(np.isfinite(got).all())}
        payload["tasks"][str(t)] = rec
        payload["seconds"] = time.perf_counter() - t0
        _write(out, payload)
        el = time.perf_counter() - t_start
        eta = el / (n_done + 1) * (len(tasks) - n_done - 1)
        print(f"{t:>4} {rec['xy_max_mm']:>7.2f} {rec['xy_mean_mm']:>8.2f} {rec['z_max_mm']:>10.1f} "
              f"{rec['max_3d_mm']:>7.1f} {len(rec['overlap_rows']):>12d} {rec['xy_clean_max_mm']:>12.2f} "
              f"{len(rec['libero_overlaps']):>15d} {rec['xy_libero_clean_max_mm']:>15.2f}  "
              f"{worst} ({row})   [{el:.0f} s, ETA {eta:.0f} s]", flush=True)
    allmax = max(v["xy_max_mm"] for v in payload["tasks"].values())
    payload["xy_max_mm"] = allmax
    payload["tasks_over_target"] = [int(t) for t, v in payload["tasks"].items() if v["xy_max_mm"] >= TARGET_MM]
    # the target where LIBERO's own boxes do not interpenetrate at the init row
    payload["tasks_over_target_libero_clean"] = [int(t) for t, v in payload["tasks"].items()
                                                 if v["xy_libero_clean_max_mm"] >= TARGET_MM]
    for t, v in payload["tasks"].items():
        for r, o in v["libero_overlaps"].items():
            print(f"  LIBERO's own boxes overlap: task {t} row {r}: {o['libero_mm']} (replica {o['replica_mm']}); "
                  f"settled xy error {o['xy_err_mm']}", flush=True)
    _write(out, payload)
    print(f"max over tasks {allmax:.2f} mm; tasks at or over {TARGET_MM} mm: {payload['tasks_over_target']} "
          f"(without LIBERO's own overlap rows: {payload['tasks_over_target_libero_clean']}); wrote {out}", flush=True)


if __name__ == "__main__":
    main()
