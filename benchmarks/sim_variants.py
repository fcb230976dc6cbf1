"""Speed and physics fidelity of SimConfig variants, measured side by side in one process.

    python benchmarks/sim_variants.py [--variants base dt10 it15 ...] [--rows 5] [--hold 100]
                                      [--rounds 3] [--steps 20] [--preset cpu]
                                      [--speed-envs 10] [--fidelity-batch]

Each variant is the preset's SimConfig with a few fields replaced (`VARIANTS`). Per variant:
one scene, one jit'd vmapped reset and step at n_envs 10 (one env per task; with
`--fidelity-batch` all rows at once, rows x 10 envs), compile times of both. Fidelity: LIBERO's fixed evaluation rows 0..rows-1 of every task are reset (mapped,
then cfg.settle_steps zero-action steps) and held for `hold` zero-action control steps
(action all zeros, as tests/test_sim_env.py does); reported per task, max over rows and
in-use object slots:

- settle_xy_mm: xy distance of each object's root from its LIBERO pose after settling
  (requirement: < 5 mm);
- final_xy_mm: the same after the hold;
- drift_xy_mm / drift_z_mm: how far objects move during the hold;
- eef_drift_mm: grip-site drift during the hold (requirement: < 2 mm);
- fixture_drift: largest change of a fixture joint during the hold (m or rad);
- vs_base_mm: distance of each object after the hold from where the `base` variant put it
  (same rows; 0 for base);
- contacts: most contacts within 2 mm in one env after the hold (a cap that drops contacts
  shows up as fewer than base);
- nan: any non-finite qpos/qvel.

Speed: after every variant is compiled, `rounds` rounds of `steps` control steps (arm moving,
+-0.3 in x like benchmarks/sim.py) visit the variants in turn, so background load hits them
alike; the median ms per control step and its ratio to `base` are reported. Writes
benchmarks/results/sim_variants_<platform>.json after every variant (partial runs keep what
they measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_cpu_enable_async_dispatch", False)  # CPU async dispatch hangs: jax-ml/jax#25861

from stagejax import sim  # noqa: E402
from stagejax.config import get_preset  # noqa: E402
from stagejax.sim.env import _contacts  # noqa: E402

VARIANTS = {
    "base": {},
    # SimConfig before 2026-12-12 (the reference the committed variant figures were measured
    # against; "base" is now dt10_ls4_mcp32 of that table)
    "old_5ms": {"physics_dt": 0.005, "ls_iterations": 8, "max_contact_points": 64},
    "dt10": {"physics_dt": 0.01},
    "it15": {"iterations": 15},
    "it10": {"iterations": 10},
    "ls4": {"ls_iterations": 4},
    "mcp48": {"max_contact_points": 48},
    "mcp32": {"max_contact_points": 32},
    "dt10_it15": {"physics_dt": 0.01, "iterations": 15},
    "dt10_it15_ls4": {"physics_dt": 0.01, "iterations": 15, "ls_iterations": 4},
    "dt10_it10_ls4": {"physics_dt": 0.01, "iterations": 10, "ls_iterations": 4},
    "dt10_it15_ls4_mcp48": {"physics_dt": 0.01, "iterations": 15, "ls_iterations": 4,
                            "max_contact_points": 48},
    "dt10_mcp48": {"physics_dt": 0.01, "max_contact_points": 48},
    "dt10_mcp32": {"physics_dt": 0.01, "max_contact_points": 32},
    "dt10_ls4": {"physics_dt": 0.01, "ls_iterations": 4},
    "dt10_ls4_mcp32": {"physics_dt": 0.01, "ls_iterations": 4, "max_contact_points": 32},
    "dt10_it15_mcp32": {"physics_dt": 0.01, "iterations": 15, "max_contact_points": 32},
    # GPU candidates (mjx-notes: Newton beats CG on an H200 at 500 envs; on the CPU it is
    # pathological under vmap, so only a GPU run can judge these)
    "newton": {"solver": "Newton"},
    "newton_it5": {"solver": "Newton", "iterations": 5},
    # fewer box-box pairs after the broad phase (issue 18: pair caps); the contacts column
    # and vs_base show whether a cap drops a contact that matters
    "mgp24": {"max_geom_pairs": 24},
    "mgp16": {"max_geom_pairs": 16},
    "newton_it5_mgp24": {"solver": "Newton", "iterations": 5, "max_geom_pairs": 24},
}


def _load():
    return os.getloadavg()


def _stack_rows(scene, r, cache=None):
    per_task = cache if cache is not None else [sim.libero_init_states(scene, t) for t in range(10)]
    inits = [jax.tree_util.tree_map(lambda x: x[r], per_task[t]) for t in range(10)]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *inits)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--rows", type=int, default=5, help="LIBERO evaluation rows per task")
    ap.add_argument("--hold", type=int, default=100, help="zero-action control steps after settling")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=20, help="timed control steps per round")
    ap.add_argument("--speed-envs", type=int, default=10,
                    help="envs in the timed batch (the ten tasks repeated); e.g. 500 on a GPU")
    ap.add_argument("--fidelity-batch", action="store_true",
                    help="reset and hold all --rows rows as one batch of rows x 10 envs (one "
                         "compile; with --speed-envs equal to it, the timed step reuses it)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.variants[0] != "base":
        args.variants = ["base"] + [v for v in args.variants if v != "base"]
    base_sim = get_preset(args.preset).sim
    n = 10
    groups = [list(range(args.rows))] if args.fidelity_batch else [[r] for r in range(args.rows)]
    out = {"platform": jax.default_backend(), "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
           "preset": args.preset, "n_envs": n * len(groups[0]), "rows": args.rows, "hold": args.hold,
           "base_sim": dataclasses.asdict(base_sim), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
           "variants": {}}
    path = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                    f"sim_variants_{jax.default_backend()}.json")

    def save():
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path + ".tmp", "w") as f:
            json.dump(out, f, indent=1)
        os.replace(path + ".tmp", path)

    live = {}
    base_final = {}
    for name in args.variants:
        ov = VARIANTS[name]
        cfg = dataclasses.replace(base_sim, **ov)
        t0 = time.time()
        scene = sim.build_scene(cfg)
        build_s = time.time() - t0
        reset = jax.jit(jax.vmap(lambda ti, i, scene=scene: sim.reset(scene, ti, i)))
        step = jax.jit(jax.vmap(lambda s, a, scene=scene: sim.step(scene, s, a)))
        priv = jax.jit(jax.vmap(lambda s, scene=scene: sim.privileged(scene, s)))

        def ncontacts(st):
            c = _contacts(st.data)
            return np.asarray(jnp.sum(c.dist < 0.002, axis=-1))

        rec = {"override": ov, "substeps": cfg.substeps, "scene_build_s": build_s, "load_at_start": _load()}
        per_task = {t: {"settle_xy_mm": 0.0, "final_xy_mm": 0.0, "drift_xy_mm": 0.0, "drift_z_mm": 0.0,
                        "eef_drift_mm": 0.0, "fixture_drift": 0.0, "vs_base_mm": 0.0, "contacts": 0,
                        "nan": False} for t in range(10)}
        fid_t = 0.0
        for r, rows_g in enumerate(groups):
            lib_all = [sim.libero_init_states(scene, t) for t in range(n)]
            init = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x),
                                          *[_stack_rows(scene, q, lib_all) for q in rows_g])
            tid = jnp.arange(n * len(rows_g)) % n
            zero = jnp.zeros((n * len(rows_g), 7))
            t0 = time.time()
            st = jax.block_until_ready(reset(tid, init))
            if r == 0:
                rec["reset_compile_s"] = time.time() - t0
                t0 = time.time()
                s1 = jax.block_until_ready(step(st, zero))
                rec["step_compile_s"] = time.time() - t0
                jax.block_until_ready(priv(st))
                t0 = time.time()
            p0 = priv(st)
            use = np.asarray(p0.slot_in_use)
            sp0 = np.asarray(p0.slot_pos)
            lib = np.asarray(init.slot_pos)
            settle = np.where(use, np.linalg.norm(sp0[..., :2] - lib[..., :2], axis=-1), 0)
            s = st
            for _ in range(args.hold):
                s = step(s, zero)
            p1 = priv(s)
            jax.block_until_ready(p1)
            fid_t += time.time() - t0
            sp1 = np.asarray(p1.slot_pos)
            final = np.where(use, np.linalg.norm(sp1[..., :2] - lib[..., :2], axis=-1), 0)
            dxy = np.where(use, np.linalg.norm(sp1[..., :2] - sp0[..., :2], axis=-1), 0)
            dz = np.where(use, np.abs(sp1[..., 2] - sp0[..., 2]), 0)
            eef = np.linalg.norm(np.asarray(p1.eef_pos) - np.asarray(p0.eef_pos), axis=-1)
            fx = np.abs(np.asarray(p1.fixture_q) - np.asarray(p0.fixture_q)).max(-1)
            if name == "base":
                base_final[r] = sp1
            vb = np.where(use, np.linalg.norm(sp1 - base_final[r], axis=-1), 0) if r in base_final else np.zeros_like(dz)
            nan = ~(np.isfinite(np.asarray(s.data.qpos)).all(-1) & np.isfinite(np.asarray(s.data.qvel)).all(-1))
            nc = ncontacts(s)
            for e in range(len(tid)):  # env e runs task e % 10
                d = per_task[e % n]
                d["settle_xy_mm"] = max(d["settle_xy_mm"], 1000 * float(settle[e].max()))
                d["final_xy_mm"] = max(d["final_xy_mm"], 1000 * float(final[e].max()))
                d["drift_xy_mm"] = max(d["drift_xy_mm"], 1000 * float(dxy[e].max()))
                d["drift_z_mm"] = max(d["drift_z_mm"], 1000 * float(dz[e].max()))
                d["eef_drift_mm"] = max(d["eef_drift_mm"], 1000 * float(eef[e]))
                d["fixture_drift"] = max(d["fixture_drift"], float(fx[e]))
                d["vs_base_mm"] = max(d["vs_base_mm"], 1000 * float(vb[e].max()))
                d["contacts"] = max(d["contacts"], int(nc[e]))
                d["nan"] = d["nan"] or bool(nan[e])
        rec["fidelity_s"] = fid_t
        ns = args.speed_envs
        n1 = int(s1.task_id.shape[0])
        if ns != n1:  # the timed batch: the ten tasks' envs repeated (one more compile)
            s1 = jax.tree_util.tree_map(lambda x: x[np.arange(ns) % n1], s1)
            t0 = time.time()
            jax.block_until_ready(step(s1, jnp.zeros((ns, 7))))
            rec["step_compile_s_speed_envs"] = time.time() - t0
        # a first timing right away (kept if the run is cut short); the round robin below is the figure
        a = jnp.zeros((ns, 7)).at[:, 0].set(0.3)
        t0 = time.time()
        s2 = s1
        for k in range(args.steps):
            s2 = step(s2, a * (1 - 2 * (k % 2)))
        jax.block_until_ready(s2)
        rec["ms_first"] = 1000 * (time.time() - t0) / args.steps
        rec["per_task"] = {str(t): v for t, v in per_task.items()}
        summ = {k: max(v[k] for v in per_task.values()) for k in per_task[0] if k not in ("nan", "contacts")}
        summ["n_tasks_settle_ge_5mm"] = sum(v["settle_xy_mm"] >= 5 for v in per_task.values())
        summ["any_nan"] = any(v["nan"] for v in per_task.values())
        rec["max"] = summ
        out["variants"][name] = rec
        save()
        live[name] = (step, s1)
        print(f"[{time.strftime('%H:%M:%S')}] {name:22s} substeps {cfg.substeps:2d} compile reset "
              f"{rec['reset_compile_s']:5.1f}s step {rec['step_compile_s']:5.1f}s | settle max "
              f"{summ['settle_xy_mm']:5.2f} mm final {summ['final_xy_mm']:5.2f} drift xy "
              f"{summ['drift_xy_mm']:5.2f} z {summ['drift_z_mm']:5.2f} eef {summ['eef_drift_mm']:.3f} "
              f"vs base {summ['vs_base_mm']:5.2f} mm nan {summ['any_nan']} | {rec['ms_first']:.0f} ms/step | load {_load()[0]:.1f}",
              flush=True)

    # --- speed, round robin
    n = args.speed_envs
    out["speed_envs"] = n
    a = jnp.zeros((n, 7)).at[:, 0].set(0.3)
    times = {k: [] for k in live}
    loads = []
    for rnd in range(args.rounds):
        loads.append(_load())
        for name, (step, s) in live.items():
            t0 = time.time()
            for k in range(args.steps):
                s = step(s, a * (1 - 2 * (k % 2)))
            jax.block_until_ready(s)
            times[name].append(1000 * (time.time() - t0) / args.steps)
            live[name] = (step, s)
            ok = bool(np.isfinite(np.asarray(s.data.qpos)).all())
            out["variants"][name].setdefault("nan_while_moving", False)
            out["variants"][name]["nan_while_moving"] |= not ok
    base_ms = float(np.median(times["base"]))
    print(f"\nspeed at n_envs {n}, {args.rounds} rounds x {args.steps} steps, load avg per round "
          f"{[round(l[0], 1) for l in loads]}")
    print(f"{'variant':22s} {'substeps':>8s} {'ms/step':>8s} {'steps/s':>8s} {'speedup':>8s}  rounds (ms)")
    for name in live:
        ms = float(np.median(times[name]))
        rec = out["variants"][name]
        rec.update(ms_per_control_step=ms, env_steps_per_s=1000 * n / ms, speedup_vs_base=base_ms / ms,
                   round_ms=times[name],
                   round_speedup=[b / x for b, x in zip(times["base"], times[name])])
        print(f"{name:22s} {rec['substeps']:8d} {ms:8.1f} {1000 * n / ms:8.1f} {base_ms / ms:8.2f}x  "
              f"{[round(x, 1) for x in times[name]]}")
    out["speed_round_loadavg"] = loads
    out["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    try:
        out["uptime"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        pass
    save()
    print("\nfidelity (max over tasks, rows, objects); per task in the JSON")
    keys = ["settle_xy_mm", "final_xy_mm", "drift_xy_mm", "drift_z_mm", "eef_drift_mm", "fixture_drift",
            "vs_base_mm"]
    print(f"{'variant':22s} " + " ".join(f"{k[:12]:>12s}" for k in keys) + "  >=5mm  nan")
    for name in live:
        m = out["variants"][name]["max"]
        print(f"{name:22s} " + " ".join(f"{m[k]:12.3f}" for k in keys) +
              f"  {m['n_tasks_settle_ge_5mm']:5d}  {m['any_nan'] or out['variants'][name]['nan_while_moving']}")
    print("wrote", path)


if __name__ == "__main__":
    main()
