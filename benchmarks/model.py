"""Model benchmark: forward latency of one action-chunk request (batch 1 and 50), train
steps/s at the preset batch (64 for `paper`), param counts, compile times; also one vmapped
program training 3 members (`train.train`'s step for M = 3) against 3 separate runs.

    python benchmarks/model.py [--presets paper,cpu] [--train-steps 50]
                               [--batch-sizes 64 640] [--train-only]

`--batch-sizes` overrides train.batch_size (one result per preset and batch, keyed
`<preset>_b<batch>`); `--train-only` times only the training chunk (no request latency, no
3-member program).

Prints a table and writes benchmarks/results/model_<platform>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from stagejax import config  # noqa: E402
from stagejax.data import dataset as ds  # noqa: E402
from stagejax.data.stages import K_MAX, STAGE_PHRASES  # noqa: E402
from stagejax.model import interfaces, policy, tokenizer, train  # noqa: E402


def synthetic_dataset(cfg, n=2048, seed=0):
    rng = np.random.default_rng(seed)
    r = cfg.camera.resolution
    ends = np.minimum((np.arange(n) // 256 + 1) * 256, n).astype(np.int32)
    return ds.Dataset(
        images=jnp.asarray(rng.integers(0, 256, (n, 2, r, r, 3), dtype=np.uint8)),
        state=jnp.asarray(rng.uniform(-1, 1, (n, 8)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-1, 1, (n, 7)), jnp.float32),
        stage=jnp.asarray(rng.integers(1, 5, n), jnp.int32),
        phrase_stage=jnp.asarray(rng.integers(1, 5, n), jnp.int32),
        progress=jnp.asarray(rng.uniform(0, 1, n), jnp.float32),
        task_id=jnp.asarray(rng.integers(0, 10, n), jnp.int32),
        prompt_id=jnp.asarray(rng.integers(0, 10, n), jnp.int32),
        episode_end=jnp.asarray(ends), horizon=cfg.model.horizon)


def _timed(fn, *args, reps=20):
    out = fn(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def bench(preset: str, train_steps: int, reps: int, width: int | None = None,
          batch: int | None = None, train_only: bool = False) -> dict:
    import dataclasses  # noqa: PLC0415

    cfg = config.get_preset(preset)
    if width:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, width=width))
    if batch:
        cfg = dataclasses.replace(cfg, train=config.replace_train(cfg.train, batch_size=batch))
    m = cfg.model
    tok = tokenizer.Tokenizer.build()
    prompts = interfaces.PromptTable.build(tok, m, tokenizer.task_languages(), STAGE_PHRASES)
    data = synthetic_dataset(cfg)
    params = policy.init(jax.random.PRNGKey(0), m)
    mask = policy.trainable_mask(params, "finetune")
    n_tr = sum(int(np.size(p)) for p, k in zip(jax.tree_util.tree_leaves(params),
                                               jax.tree_util.tree_leaves(mask)) if k)
    n_all = sum(int(np.size(p)) for p in jax.tree_util.tree_leaves(params))
    recipe = cfg.train.recipe("finetune", steps=5000)
    res = {"preset": preset, "model": config.to_dict(m), "batch_size": recipe.batch_size,
           "params_trainable": n_tr, "params_frozen": n_all - n_tr, "params_total": n_all}

    # ---- forward latency of one chunk request (encoder + 4 Euler steps), interface stage_state
    @jax.jit
    def request(params, images, state8, task, k, key):
        tokens, s64 = interfaces.policy_inputs(2, prompts, prompt_id=task, k=k, state8=state8,
                                               k_max=K_MAX, max_state_dim=m.max_state_dim)
        return policy.sample_actions(params, m, images, tokens, s64, key)

    for b in (() if train_only else (1, 50)):
        idx = jnp.arange(b)
        args = (params, data.images[idx], data.state[idx], data.task_id[idx], data.stage[idx],
                jax.random.split(jax.random.PRNGKey(1), b))
        t0 = time.perf_counter()
        compiled = request.lower(*args).compile()
        res[f"request_compile_s_b{b}"] = time.perf_counter() - t0
        res[f"request_latency_ms_b{b}"] = 1e3 * _timed(compiled, *args, reps=reps)

    # ---- training: one compiled chunk of `chunk` steps (as train.train runs it)
    tx, _ = train.make_optimizer(recipe, mask)
    step = train.make_step(m, recipe, tx, mask, ds.sample_batch)
    chunk = min(train_steps, cfg.train.log_every)
    codes = jnp.asarray([2], jnp.int32)
    fn = train._chunk_fn(step, chunk, many=False)
    # The chunk donates its state on GPU: give it a copy, `params` is used again below.
    own = jax.tree_util.tree_map(jnp.array, params)
    state = train.TrainState(own, tx.init(own), jnp.zeros((), jnp.int32))
    key = jax.random.PRNGKey(101)
    t0 = time.perf_counter()
    compiled = fn.lower(state, data, prompts, codes, key).compile()
    res["train_compile_s"] = time.perf_counter() - t0
    state, met = compiled(state, data, prompts, codes, key)  # warm-up
    jax.block_until_ready(met)
    n_chunks = max(1, train_steps // chunk)
    t0 = time.perf_counter()
    for _ in range(n_chunks):
        state, met = compiled(state, data, prompts, codes, key)
    jax.block_until_ready(met)
    dt = time.perf_counter() - t0
    res["train_steps_per_s"] = n_chunks * chunk / dt
    res["finetune_5k_estimate_s"] = 5000 / res["train_steps_per_s"] + res["train_compile_s"]
    res["loss_finite"] = bool(np.all(np.isfinite(np.asarray(met["loss"]))))
    res["train_examples_per_s"] = res["train_steps_per_s"] * recipe.batch_size
    if train_only:
        return res

    # ---- 3 members in one vmapped program
    fn3 = train._chunk_fn(step, chunk, many=True)
    p3 = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (3,) + x.shape), params)
    st3 = train.TrainState(p3, jax.vmap(tx.init)(p3), jnp.zeros((3,), jnp.int32))
    codes3 = jnp.asarray([[0], [1], [2]], jnp.int32)
    keys3 = jnp.stack([jax.random.PRNGKey(s) for s in (101, 202, 303)])
    t0 = time.perf_counter()
    c3 = fn3.lower(st3, data, prompts, codes3, keys3).compile()
    res["train3_compile_s"] = time.perf_counter() - t0
    st3, met = c3(st3, data, prompts, codes3, keys3)
    jax.block_until_ready(met)
    t0 = time.perf_counter()
    for _ in range(n_chunks):
        st3, met = c3(st3, data, prompts, codes3, keys3)
    jax.block_until_ready(met)
    res["train3_vmapped_member_steps_per_s"] = 3 * n_chunks * chunk / (time.perf_counter() - t0)
    res["vmap3_speedup_vs_sequential"] = res["train3_vmapped_member_steps_per_s"] / res["train_steps_per_s"]
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="paper,cpu")
    ap.add_argument("--train-steps", type=int, default=100)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", default=None)
    ap.add_argument("--width", type=int, default=None, help="override model.width (exploration)")
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                    help="override train.batch_size; one result per size (key <preset>_b<size>)")
    ap.add_argument("--train-only", action="store_true",
                    help="time only the training chunk (no request latency, no 3-member program)")
    a = ap.parse_args(argv)
    platform = jax.default_backend()
    device = str(jax.devices()[0].device_kind)
    results = {"platform": platform, "device": device, "jax": jax.__version__, "presets": {}}
    out = a.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                f"model_{platform}.json")
    for p in a.presets.split(","):
        for b in a.batch_sizes or [None]:
            print(f"benchmarking preset {p} batch {b or 'preset'} on {device} ...", flush=True)
            r = bench(p, a.train_steps, a.reps, a.width, b, a.train_only)
            key = p + (f"_w{a.width}" if a.width else "") + (f"_b{b}" if b else "")
            results["presets"][key] = r
            print(json.dumps(r | {"model": None}), flush=True)
            _write(out, results)  # a run cut short keeps the finished presets
    cols = [("params_trainable", "{:,}"), ("params_frozen", "{:,}"),
            ("request_latency_ms_b1", "{:.2f}"), ("request_latency_ms_b50", "{:.2f}"),
            ("request_compile_s_b1", "{:.1f}"), ("train_compile_s", "{:.1f}"),
            ("train_steps_per_s", "{:.1f}"), ("finetune_5k_estimate_s", "{:.0f}"),
            ("train3_vmapped_member_steps_per_s", "{:.1f}"), ("vmap3_speedup_vs_sequential", "{:.2f}")]
    print(f"\nmodel benchmark on {device} ({platform}), jax {jax.__version__}")
    print("| metric | " + " | ".join(results["presets"]) + " |")
    print("|---|" + "---|" * len(results["presets"]))
    cols = [("batch_size", "{}")] + cols + [("train_examples_per_s", "{:,.0f}")]
    for c, f in cols:
        print(f"| {c} | " + " | ".join(f.format(r[c]) if c in r else "" for r in results["presets"].values())
              + " |")
    _write(out, results)
    print(f"wrote {out}")


def _write(out, results):
    os.makedirs(os.path.dirname(out), exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(results, f, indent=1)
    os.replace(tmp, out)


if __name__ == "__main__":
    main()
