"""Closed-loop evaluation throughput: compile time, episodes/s and env steps/s of
`rollout.evaluate` with a random-init model of a preset (the loop costs the same trained or not).

    python benchmarks/rollout.py --preset paper --tasks 0,1 --episodes 50 --n-envs 100 --lanes 100

Prints a table and writes benchmarks/results/rollout_<preset>_<device>.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="smoke")
    ap.add_argument("--tasks", default="0,2")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--n-envs", type=int, default=None)
    ap.add_argument("--lanes", type=int, default=None)
    ap.add_argument("--max-steps", type=int, default=None)
    args = ap.parse_args()

    from stagejax import config, sim
    from stagejax.data.dataset import NormStats
    from stagejax.data.stages import STAGE_PHRASES
    from stagejax._host import device_info
    from stagejax.model import interfaces, policy, tokenizer
    from stagejax.rollout import evaluation

    cfg = config.get_preset(args.preset)
    r = cfg.rollout
    r = dataclasses.replace(r, n_envs=args.n_envs or r.n_envs,
                            lanes=r.lanes if args.lanes is None else args.lanes,
                            max_steps=args.max_steps or r.max_steps)
    cfg = dataclasses.replace(cfg, rollout=r)
    tasks = tuple(int(t) for t in args.tasks.split(","))
    t0 = time.perf_counter()
    scene = sim.build_scene(cfg.sim)
    scene_s = time.perf_counter() - t0
    tok = tokenizer.Tokenizer.build()
    prompts = interfaces.PromptTable.build(tok, cfg.model, [t.language for t in sim.TASKS],
                                           STAGE_PHRASES)
    pol = policy.init(jax.random.key(0), cfg.model)
    ns = NormStats(np.full(8, -1, np.float32), np.ones(8, np.float32),
                   np.full(7, -1, np.float32), np.ones(7, np.float32))
    timings = []
    for rep in range(2):  # the first call includes compilation
        t0 = time.perf_counter()
        agent = evaluation.Agent(policy_params=evaluation.stack_params([pol]), progress_params=pol,
                                 interface=["stage_state"], prompts=prompts, norm_stats=ns)
        (rec,) = evaluation.evaluate(scene, agent, cfg, tasks, args.episodes, n_envs=r.n_envs,
                                     log=print)
        timings.append(time.perf_counter() - t0)
    n = len(rec)
    steps = int(rec.steps.sum())
    dev = device_info()
    out = {"preset": cfg.name, "tasks": tasks, "episodes": n, "n_envs": r.n_envs,
           "lanes": r.lanes, "max_steps": r.max_steps, "scene_build_s": round(scene_s, 2),
           "first_call_s": round(timings[0], 2), "second_call_s": round(timings[1], 2),
           "compile_s_approx": round(timings[0] - timings[1], 2),
           "episodes_per_s": round(n / timings[1], 3),
           "env_steps_per_s": round((steps + n * cfg.sim.wait_steps) / timings[1], 1),
           "successes": int(rec.success.sum()), **dev}
    print(f"| preset | episodes | n_envs | lanes | first call s | second call s | ep/s | env steps/s | device |")
    print(f"| {cfg.name} | {n} | {r.n_envs} | {r.lanes} | {out['first_call_s']} | "
          f"{out['second_call_s']} | {out['episodes_per_s']} | {out['env_steps_per_s']} | "
          f"{dev['device_kind']} |")
    res = Path(__file__).resolve().parent / "results"
    res.mkdir(parents=True, exist_ok=True)
    name = f"rollout_{cfg.name}_{dev['device_kind'].replace(' ', '_')}_n{r.n_envs}_l{r.lanes}.json"
    (res / name).write_text(json.dumps(out, indent=2) + "\n")
    print("wrote", res / name)


if __name__ == "__main__":
    main()
