"""Scripted-expert success per task on sampled training states and LIBERO's fixed states.

    python benchmarks/experts.py [--n 50] [--tasks 0,1,...] [--preset paper] [--trace] [--phases] [--set sim.physics_dt=0.01]
    python benchmarks/experts.py --corpus [--tasks NAME,...] [--sets sampled]   # the corpus's sub-tasks

`--corpus` measures the pretraining corpus's sub-tasks (`stagejax.corpus_registry`, sim task
ids 10, 11, ...; `--tasks` then takes their names, default all) in their own scenes, judged by
their own goal terms, and writes benchmarks/results/corpus_experts.json (per sub-task its
scene, its (object, target) pair from its goal, and the figures below).

Runs every requested task through one compiled, batched rollout (task id traced) at the
preset's expert pace (`data.expert_*`), prints a table and writes
benchmarks/results/experts.json: per task and set the success, the mean and longest demo
length (steps until the expert is done) and the longest first stage. `--trace` also prints, for failed episodes, the phase
sequence, which is how the plans were tuned.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--tasks", default="", help="task ids (default every study task), or corpus sub-task "
                    "names with --corpus (default all of them)")
    ap.add_argument("--corpus", action="store_true", help="the pretraining corpus's sub-tasks")
    ap.add_argument("--sets", default="sampled,libero",
                    help="init-state sets: sampled (training draws), libero (LIBERO's fixed)")
    ap.add_argument("--preset", default="auto")
    ap.add_argument("--steps", type=int, default=0)
    ap.add_argument("--trace", action="store_true")
    ap.add_argument("--phases", action="store_true",
                    help="also print each task's mean steps per phase (where a demo's time goes)")
    ap.add_argument("--batch", type=int, default=0,
                    help="episodes per call (0: all at once). On a 2-core CPU use <= 4: jaxlib's "
                         "batched LAPACK Cholesky (MJX implicitfast) can deadlock XLA's CPU pool")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="config override, e.g. --set sim.physics_dt=0.01 (repeatable)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)

    from stagejax import corpus_registry, sim
    from stagejax.config import get_preset, override, to_dict
    from stagejax.data import experts as X
    from stagejax.sim import tasks as sim_tasks

    cfg = override(get_preset(args.preset), args.set)
    if args.corpus:
        chosen = [n for n in args.tasks.split(",") if n]
        tasks = [sim_tasks.corpus_task_id(t.name) for t in corpus_registry.by_name(chosen)]
    else:
        tasks = [int(t) for t in args.tasks.split(",") if t] or list(range(len(sim_tasks.TASKS)))
    set_names = [s for s in args.sets.split(",") if s]
    out_path = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                        "corpus_experts.json" if args.corpus else "experts.json")
    steps = args.steps or cfg.data.max_demo_steps
    t0 = time.perf_counter()
    scene = sim.build_scene(cfg.sim)
    plans = X.build_plans(scene)
    names = [[p.name for p in v[0]] for v in X.task_plans(scene)[0]]
    key = jax.random.PRNGKey(cfg.data.demo_seed)
    # one batch over all tasks and both sets: one compile
    tids, inits, keys, sets = [], [], [], []
    for t in tasks:
        for name in set_names:
            if name == "sampled":
                init = sim.sample_init_states(scene, jax.random.fold_in(key, 1000 + t), t, args.n)
            else:
                init = jax.tree.map(lambda x: x[:args.n], sim.libero_init_states(scene, t))
            m = jax.tree.leaves(init)[0].shape[0]
            inits.append(init)
            tids += [t] * m
            sets += [name] * m
            keys.append(jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, t), i))(
                jnp.arange(m) + (0 if name == "sampled" else 1 << 20)))
    inits = jax.tree.map(lambda *x: jnp.concatenate(x), *inits)
    keys = jnp.concatenate(keys)
    tids = jnp.asarray(tids, jnp.int32)
    params = X.expert_params(cfg.data)
    print(f"expert pace: speed {params.speed_range}, rotation {params.rot_speed}, dwell x{params.dwell_scale}, "
          f"timeouts x{params.timeout_scale:.2f}", flush=True)
    run = jax.jit(X.rollout_fn(scene, plans, steps, params))
    t1 = time.perf_counter()
    B = len(sets)
    bs = args.batch or B
    parts = []
    for a in range(0, B, bs):  # fixed chunk shape (last one padded): one compile
        idx = np.minimum(np.arange(a, a + bs), B - 1)
        parts.append(jax.device_get(run(tids[idx], jax.tree.map(lambda x: x[idx], inits), keys[idx])))
        print(f"  {min(a + bs, B)}/{B} episodes, {time.perf_counter() - t1:.0f} s", flush=True)
    r = jax.tree.map(lambda *x: np.concatenate(x)[:B], *parts)
    t2 = time.perf_counter()
    B = len(sets)
    print(f"{B} episodes x {steps} steps: build {t1 - t0:.0f} s, compile+run {t2 - t1:.0f} s "
          f"({B * steps / (t2 - t1):.0f} env-steps/s incl. compile)", flush=True)
    sets = np.array(sets)
    tids_np = np.asarray(tids)
    ok = np.asarray(r.ever_success)
    final_ok = np.asarray(r.success)[np.arange(B), np.minimum(np.asarray(r.length), steps) - 1]
    length = np.asarray(r.length)
    # steps of the first (fine) stage: the expert's first sub-task
    stage1 = (np.asarray(r.stage) == 1).sum(1)
    rows = []
    def fmt(row, key, spec):
        return format(row[key], spec) if key in row else format("-", spec.rstrip(".0f2"))

    print(f"{'task':>4} {'sampled':>8} {'libero':>7} {'final_s':>8} {'final_l':>8} {'len_s':>6} {'len_l':>6} "
          f"{'max_len':>7} {'max_st1':>7} {'swap%':>6}" + ("  sub-task" if args.corpus else ""))
    for t in tasks:
        task = scene.tasks[t]
        row = {"task_id": t, "task": task.language}
        if args.corpus:
            row.update(name=task.name, layout=task.layout, scene=sim_tasks.SCENE_ROWS[task.layout].name,
                       pairs=sorted(map(list, corpus_registry.goal_pairs(task.spec))))
        for name in set_names:
            m = (tids_np == t) & (sets == name)
            row[f"success_{name}"] = float(ok[m].mean())
            row[f"final_success_{name}"] = float(final_ok[m].mean())
            row[f"mean_length_{name}"] = float(length[m].mean())
            row[f"max_length_{name}"] = int(length[m].max())
            row[f"max_stage1_length_{name}"] = int(stage1[m].max())
            row[f"done_{name}"] = float((length[m] < steps).mean())
            row[f"n_{name}"] = int(m.sum())
        row["swapped_fraction"] = float(np.asarray(r.variant)[tids_np == t].mean())
        rows.append(row)
        print(f"{t:>4} {fmt(row, 'success_sampled', '>8.2f')} {fmt(row, 'success_libero', '>7.2f')} "
              f"{fmt(row, 'final_success_sampled', '>8.2f')} {fmt(row, 'final_success_libero', '>8.2f')} "
              f"{fmt(row, 'mean_length_sampled', '>6.0f')} {fmt(row, 'mean_length_libero', '>6.0f')} "
              f"{max(row.get(f'max_length_{n}', 0) for n in set_names):>7} "
              f"{max(row.get(f'max_stage1_length_{n}', 0) for n in set_names):>7} "
              f"{100 * row['swapped_fraction']:>5.0f}%" + (f"  {task.name}" if args.corpus else ""),
              flush=True)
    # the tasks' mean length, each task weighted alike (LIBERO-10: 50 demos a task)
    mean_length = {name: float(np.mean([row[f"mean_length_{name}"] for row in rows]))
                   for name in set_names}
    print(f"mean length over tasks {','.join(map(str, tasks))}: "
          + ", ".join(f"{n} {v:.1f}" for n, v in mean_length.items())
          + f"; longest {int(length.max())}", flush=True)
    if args.phases:
        ph = np.asarray(r.phase)
        for t in tasks:
            m = tids_np == t
            within = np.arange(steps)[None, :] < length[m][:, None]
            counts = [((ph[m] == p) & within).sum(1).mean() for p in range(len(names[t]))]
            print(f"task {t} steps per phase: " + " ".join(
                f"{p}:{names[t][p]}={c:.1f}" for p, c in enumerate(counts) if c > 0), flush=True)
    if args.trace:
        ph, stg = np.asarray(r.phase), np.asarray(r.stage)
        for b in range(B):
            if final_ok[b]:
                continue
            t = tids_np[b]
            seq, prev = [], -1
            for s in range(steps):
                if ph[b, s] != prev:
                    prev = ph[b, s]
                    seq.append(f"{s}:{names[t][prev]}")
            print(f"FAIL task {t} {sets[b]} ep {b}: ever {ok[b]} len {r.length[b]} :: " + " ".join(seq))
    os.makedirs(os.path.dirname(out_path), exist_ok=True)
    tmp = out_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"preset": cfg.name, "n": args.n, "steps": steps, "device": str(jax.devices()[0]),
                   "sets": set_names, "corpus": bool(args.corpus),
                   "seconds": t2 - t0, "set": args.set,
                   "expert": {"speed_range": list(params.speed_range), "rot_speed": params.rot_speed,
                              "dwell_scale": params.dwell_scale, "timeout_scale": params.timeout_scale},
                   "mean_length": mean_length, "max_length": int(length.max()),
                   "sim": to_dict(cfg.sim), "tasks": rows}, f, indent=1)
    os.replace(tmp, out_path)
    return rows


if __name__ == "__main__":
    main()
