"""What GR00T's training regularisation costs per training step: the fine-tune step of a
preset with each item of the recipe alone and together (DiT + attention dropout, the random
crop, colour jitter, the learned state mask token), against the step with none.

    python benchmarks/recipe_cost.py [--presets cpu,paper] [--steps 20] [--reps 5]
                                     [--variants none,gr00t]

Each variant is one compiled chunk of `--steps` train steps on synthetic data at the
preset's model, camera and fine-tune batch (`model.train.make_step`, as `train.train` runs
it); the variants' chunks are timed in turn, `--reps` rounds, so that a loaded machine slows
them alike, and the median per step is kept. Writes benchmarks/results/recipe_cost_<platform>.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.model import synthetic_dataset  # noqa: E402
from stagejax import config, recipes  # noqa: E402
from stagejax._host import atomic_write_json, device_info, provenance  # noqa: E402
from stagejax.data import dataset as ds  # noqa: E402
from stagejax.data.stages import STAGE_PHRASES  # noqa: E402
from stagejax.model import interfaces, policy, tokenizer, train  # noqa: E402

VARIANTS = {
    "none": {},
    "dropout": {"dropout": 0.2, "attention_dropout": 0.2},
    "crop": {"crop_scale": 0.95},
    "jitter": {"color_jitter": recipes.LIBERO10_JITTER},
    "state_dropout": {"state_dropout": 0.8},
    "gr00t": dict(recipes.GR00T_DEFAULTS),
    "libero10": dict(recipes.RECIPES["libero10"].phases["finetune"]),
}


def chunk_fn(cfg, recipe, params, n_steps):
    """(compiled chunk, its inputs) of `n_steps` fine-tune steps under `recipe`."""
    m = cfg.model
    tok = tokenizer.Tokenizer.build()
    prompts = interfaces.PromptTable.build(tok, m, tokenizer.task_languages(), STAGE_PHRASES)
    data = synthetic_dataset(cfg)
    if recipe.state_dropout:
        params = policy.add_mask_token(params, jax.random.PRNGKey(7), m)
    mask = policy.trainable_mask(params, recipe.trainable)
    tx, _ = train.make_optimizer(recipe, mask)
    step = train.make_step(m, recipe, tx, mask, ds.sample_batch)
    fn = train._chunk_fn(step, n_steps, many=False)
    own = jax.tree_util.tree_map(jnp.array, params)
    state = train.TrainState(own, tx.init(own), jnp.zeros((), jnp.int32))
    args = (data, prompts, jnp.asarray([2], jnp.int32), jax.random.PRNGKey(101))
    t0 = time.perf_counter()
    compiled = fn.lower(state, *args).compile()
    return compiled, state, args, time.perf_counter() - t0


def bench(preset: str, n_steps: int, reps: int, batch: int | None,
          variants=tuple(VARIANTS)) -> dict:
    cfg = config.get_preset(preset)
    base = dataclasses.replace(cfg.train.recipe("finetune", steps=5000),
                               **{k: v for k, v in recipes.OFF.items()})
    if batch:
        base = dataclasses.replace(base, batch_size=batch)
    params = policy.init(jax.random.PRNGKey(0), cfg.model)
    runs = {}
    for name in ("none", *[v for v in variants if v != "none"]):
        changes = VARIANTS[name]
        recipe = dataclasses.replace(base, **{k: v for k, v in changes.items()
                                              if k != "batch_size" and k != "lr"})
        compiled, state, args, compile_s = chunk_fn(cfg, recipe, params, n_steps)
        state, met = compiled(state, *args)  # warm-up
        jax.block_until_ready(met)
        runs[name] = {"compiled": compiled, "state": state, "args": args, "times": [],
                      "compile_s": round(compile_s, 2), "recipe": config.to_dict(recipe)}
    for _ in range(reps):  # interleaved: a load change hits every variant
        for name, r in runs.items():
            t0 = time.perf_counter()
            r["state"], met = r["compiled"](r["state"], *r["args"])
            jax.block_until_ready(met)
            r["times"].append((time.perf_counter() - t0) / n_steps)
            r["finite"] = bool(np.all(np.isfinite(np.asarray(met["loss"]))))
    none = float(np.median(runs["none"]["times"]))
    out = {"preset": preset, "batch_size": base.batch_size, "steps_per_chunk": n_steps,
           "reps": reps, "resolution": cfg.camera.resolution, "width": cfg.model.width,
           "dit_layers": cfg.model.dit_layers, "variants": {}}
    for name, r in runs.items():
        ms = float(np.median(r["times"]))
        out["variants"][name] = {
            "ms_per_step": round(1e3 * ms, 2),
            "ms_per_step_all": [round(1e3 * t, 2) for t in r["times"]],
            "vs_none": round(ms / none, 3), "compile_s": r["compile_s"],
            "loss_finite": r["finite"], "recipe_changes": VARIANTS[name]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="cpu")
    ap.add_argument("--steps", type=int, default=20, help="train steps per timed chunk")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=None, help="override the fine-tune batch")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma-separated, of {', '.join(VARIANTS)} (none is always run)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    results = {"device": device_info(), "provenance": provenance(), "presets": {}}
    for preset in args.presets.split(","):
        res = bench(preset, args.steps, args.reps, args.batch, args.variants.split(","))
        results["presets"][preset] = res
        print(f"\n{preset}: batch {res['batch_size']}, {res['resolution']}px, width "
              f"{res['width']}, {res['dit_layers']} DiT blocks ({device_info()})")
        print(f"{'variant':14s} {'ms/step':>9s} {'x none':>7s} {'compile s':>10s}")
        for name, v in res["variants"].items():
            print(f"{name:14s} {v['ms_per_step']:9.2f} {v['vs_none']:7.3f} {v['compile_s']:10.1f}")
    path = args.json or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                     f"recipe_cost_{jax.default_backend()}.json")
    atomic_write_json(path, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
