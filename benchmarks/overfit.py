"""One-task behaviour-cloning probe through the real rollout path (the train/eval check).

    python benchmarks/overfit.py --task 5 --demos 8 --steps 4000 --batch 32 --lr 3e-4 \\
        --dit-layers 4 --width 64 --resolution 32 --eval libero10,libero50,train

Every piece is the project's own: the scripted demos of one task (`data.demos.generate_demos`:
Recorder, experts, its sampled init states, annotations, norm stats), the fine-tuning dataset
(`data.dataset.load_dataset`), the study's policy (`model.policy`: encoder stub, top layers,
DiT flow-matching head) trained from scratch with every parameter trainable (the `pretrain`
mask) by `model.train.train` with the Original interface, and closed-loop evaluation with
`rollout.evaluation` (images, state, normalisation, chunking and gripper binarisation as in
the study). Evaluation sets:
  libero10  LIBERO's first 10 evaluation states (episodes 0..9, the study's keys)
  libero50  LIBERO's 50 evaluation states (episodes 0..49); libero10 is its first 10
            episodes when both are asked for (same states and keys; records do not depend on
            the batch)
  train     the demos' own sampled training init states, each rolled out with
            `--train-rollouts` rollout seeds (rollout.rollout_seed + r)
It also reports the open-loop error of the predicted chunks' executed actions (the first
`rollout.action_stride`) against the demos, next to predicting the mean demo action, and how
often the gripper sign agrees with the demo's. The progress model is irrelevant to Original
(the policy never sees the pointer), so the policy params stand in for it.

Prints a table and writes JSON (default benchmarks/results/overfit_task{N}_<device>.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EVAL_SETS = ("libero10", "libero50", "train")


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "device"


def probe_config(task: int, demos: int, batch: int, lr: float, steps: int, dit_layers: int,
                 width: int, resolution: int, lanes: int, expert_eval: int = 2):
    """The `cpu` preset narrowed to one task and the probe's model, data and optimiser."""
    from stagejax import config as C

    cfg = C.get_preset("cpu")
    return dataclasses.replace(
        cfg,
        camera=dataclasses.replace(cfg.camera, resolution=resolution),
        data=dataclasses.replace(cfg.data, tasks=(task,), demos_generated=demos,
                                 demos_per_task=demos, expert_eval_episodes=expert_eval,
                                 tasks_per_batch=1),
        model=dataclasses.replace(cfg.model, width=width, dit_layers=dit_layers),
        train=C.replace_train(cfg.train, batch_size=batch, lr=lr, direct_steps=steps,
                              log_every=min(100, steps)),
        rollout=dataclasses.replace(cfg.rollout, tasks=(task,), n_envs=lanes, lanes=lanes),
        interfaces=("original",))


def training_init_states(scene, cfg, task: int, init_index):
    """The sampled init states the kept demos started from (as `data.demos` drew them)."""
    import numpy as np

    from stagejax import sim
    from stagejax.data import demos

    idx = np.asarray(init_index, np.int64)
    task_key = demos._task_key(demos.demo_key(cfg), task)
    states = demos.sampled_inits(sim, scene, task_key, task, 0, int(idx.max()) + 1)
    return demos._take(states, idx)


def open_loop(params, cfg, dataset, prompts, norm, seed: int, frame_stride: int = 2,
              chunk: int = 128) -> dict:
    """Executed-action error of predicted chunks on training frames vs the mean demo action.

    Error: masked MSE over the first `action_stride` actions, in normalised units (the
    training loss's units). Gripper: sign agreement of the denormalised gripper value with the
    demo's (the rollout binarises by sign), over the same actions."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from stagejax.data.dataset import gather_batch
    from stagejax.model import interfaces, policy

    mcfg, stride = cfg.model, cfg.rollout.action_stride
    base = jax.random.fold_in(jax.random.key(seed), 1 << 20)

    @jax.jit
    def predict(idx):
        b = gather_batch(dataset, idx)
        tokens, state64 = interfaces.policy_inputs(0, prompts, prompt_id=b.prompt_id, k=b.stage,
                                                   state8=b.state, k_max=cfg.data.k_max,
                                                   max_state_dim=mcfg.max_state_dim)
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(idx)
        pred = policy.sample_actions(params, mcfg, b.images, tokens, state64, keys)
        return pred[:, :stride], b.actions[:, :stride], b.action_mask[:, :stride]

    n = dataset.num_frames
    frames = np.arange(0, n, frame_stride, dtype=np.int32)
    preds, targets, masks = [], [], []
    for lo in range(0, len(frames), chunk):
        idx = frames[lo:lo + chunk]
        pad = np.concatenate([idx, np.full(chunk - len(idx), idx[-1], np.int32)])
        p, t, m = jax.device_get(predict(jnp.asarray(pad)))
        preds.append(p[:len(idx)])
        targets.append(t[:len(idx)])
        masks.append(m[:len(idx)])
    pred, target, mask = (np.concatenate(x).astype(np.float64) for x in (preds, targets, masks))
    mean_action = np.asarray(dataset.actions, np.float64).mean(0)
    w = mask[..., None] * np.ones(pred.shape[-1])

    def mse(a):
        return float(((a - target) ** 2 * w).sum() / w.sum())

    grip_pred = np.asarray(norm.denormalize_action(pred.astype(np.float32)))[..., 6] > 0
    grip_demo = np.asarray(norm.denormalize_action(target.astype(np.float32)))[..., 6] > 0
    agree = float(((grip_pred == grip_demo) * mask).sum() / mask.sum())
    err, base_err = mse(pred), mse(np.broadcast_to(mean_action, pred.shape))
    return {"frames": int(len(frames)), "executed_actions": stride,
            "policy_mse": err, "mean_action_mse": base_err,
            "ratio": err / base_err if base_err > 0 else float("nan"),
            "gripper_sign_agreement": agree}


def run_probe(*, task: int, demos: int = 8, steps: int = 4000, batch: int = 32, lr: float = 3e-4,
              dit_layers: int = 4, width: int = 64, resolution: int = 32,
              evals=EVAL_SETS, train_rollouts: int = 3, seed: int = 101, lanes: int = 8,
              work: Path | None = None, open_loop_stride: int = 2, log=print) -> dict:
    """Demos, training and evaluation of one task; returns the result dict (see module doc)."""
    import jax
    import numpy as np

    from stagejax import config as C
    from stagejax import sim
    from stagejax.data import dataset as ds_mod
    from stagejax.data import demos as demos_mod
    from stagejax.data.stages import STAGE_PHRASES
    from stagejax.errors import ConfigError
    from stagejax._host import provenance
    from stagejax.model import interfaces, policy, tokenizer, train
    from stagejax.rollout import evaluation

    bad = [e for e in evals if e not in EVAL_SETS]
    if bad or not evals:
        raise ConfigError(f"--eval {','.join(evals)}: choose from {','.join(EVAL_SETS)}")
    cfg = probe_config(task, demos, batch, lr, steps, dit_layers, width, resolution, lanes)
    timings = {}
    tmp = None
    if work is None:
        tmp = Path(tempfile.mkdtemp(prefix=f"stagejax-overfit-task{task}-"))
        work = tmp
    demos_dir = Path(work) / "demos"
    try:
        t0 = time.perf_counter()
        scene = sim.build_scene(cfg.sim)
        timings["scene_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        rec = demos_mod.Recorder(cfg, scene=scene)
        demos_mod.generate_demos(cfg, demos_dir, tasks=[task], log=log, recorder=rec,
                                 videos=False)
        timings["demos_s"] = time.perf_counter() - t0
        init_index = ds_mod.read_task_file(ds_mod.demo_path(demos_dir, task))["init_index"][:demos]
        dataset, norm = ds_mod.load_dataset(demos_dir, demos_per_task=demos, tasks=[task],
                                            k_max=cfg.data.k_max, horizon=cfg.data.horizon)
        tok = tokenizer.Tokenizer.build()
        prompts = interfaces.PromptTable.build(tok, cfg.model, list(tokenizer.task_languages()),
                                               STAGE_PHRASES)

        t0 = time.perf_counter()
        params = policy.init(jax.random.PRNGKey(seed), cfg.model)
        # everything trainable (from scratch), the fine-tune's recipe otherwise
        recipe = dataclasses.replace(cfg.train.recipe("finetune", steps=steps),
                                     trainable="pretrain", lr=lr, batch_size=batch)
        result = train.train(params, recipe, cfg, train.TrainData(dataset, prompts), [seed],
                             ["original"], train.TrainOptions(f"overfit task {task}"))
        params = train.member(result.params, 0)  # the group of one's member
        timings["train_s"] = time.perf_counter() - t0
        timings["train_steps_per_s"] = result.log["steps_per_s"]

        t0 = time.perf_counter()
        ol = open_loop(params, cfg, dataset, prompts, norm, seed, frame_stride=open_loop_stride)
        timings["open_loop_s"] = time.perf_counter() - t0

        sets = {}

        def run(label, episodes, cfg_eval, inits=None):
            t1 = time.perf_counter()
            (res,), _ = evaluation.run_episodes(
                scene, evaluation.Agent(policy_params=evaluation.stack_params([params]),
                                        progress_params=params, interface=["original"],
                                        prompts=prompts, norm_stats=norm),
                cfg_eval, np.full(len(episodes), task, np.int32), np.asarray(episodes, np.int32),
                log=log, label=label, inits=inits)
            timings[f"eval_{label}_s"] = time.perf_counter() - t1
            return np.asarray(res.success, bool), np.asarray(res.steps)

        if "libero50" in evals or "libero10" in evals:
            n = 50 if "libero50" in evals else 10
            ok, n_steps = run(f"libero{n}", np.arange(n), cfg)
            if "libero50" in evals:
                sets["libero50"] = {"successes": int(ok.sum()), "episodes": 50,
                                    "success": ok.astype(int).tolist(),
                                    "mean_steps": float(n_steps.mean())}
            sets["libero10"] = {"successes": int(ok[:10].sum()), "episodes": 10,
                                "success": ok[:10].astype(int).tolist(),
                                "mean_steps": float(n_steps[:10].mean())}
            if "libero10" not in evals:
                del sets["libero10"]
        if "train" in evals:
            inits = training_init_states(scene, cfg, task, init_index)
            oks = []
            for r in range(train_rollouts):
                seed_r = cfg.rollout.rollout_seed + r
                cfg_r = dataclasses.replace(cfg, rollout=dataclasses.replace(
                    cfg.rollout, rollout_seed=seed_r))
                ok, _ = run(f"train seed {seed_r}", np.arange(demos), cfg_r, inits=inits)
                oks.append(ok)
            ok = np.stack(oks)  # (rollout seeds, demos)
            sets["train"] = {"successes": int(ok.sum()), "episodes": int(ok.size),
                             "rollout_seeds": [cfg.rollout.rollout_seed + r
                                               for r in range(train_rollouts)],
                             "init_index": np.asarray(init_index).tolist(),
                             "success": ok.astype(int).tolist()}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)

    loss = result.log["loss"]
    tail = loss[-min(100, len(loss)):]
    return {
        "what": f"one-task behaviour-cloning probe through the rollout path: task {task}, "
                f"{demos} demos, from scratch, all parameters trainable, Original",
        "task": task, "task_language": sim.TASKS[task].language,
        "settings": {"demos": demos, "steps": steps, "batch": batch, "lr": lr,
                     "dit_layers": dit_layers, "width": width, "resolution": resolution,
                     "seed": seed, "lanes": lanes, "train_rollouts": train_rollouts,
                     "evals": list(evals), "mask": "pretrain (all trainable)",
                     "frames": dataset.num_frames,
                     "samples_per_frame": round(steps * batch / dataset.num_frames, 1)},
        "eval": sets,
        "open_loop": ol,
        "final_loss_mean_last100": float(np.mean(tail)),
        "timings_s": {k: round(float(v), 2) for k, v in timings.items()},
        "config": C.to_dict(cfg),
        "provenance": provenance(C.config_hash(cfg)),
    }


def print_table(res: dict, log=print) -> None:
    s = res["settings"]
    log(f"\noverfit probe, task {res['task']} ({res['task_language']}): {s['demos']} demos, "
        f"{s['steps']} steps x batch {s['batch']}, lr {s['lr']}, DiT {s['dit_layers']} blocks, "
        f"width {s['width']}, {s['resolution']}px; {res['provenance']['device_kind']}")
    log(f"{'evaluation set':<40} {'success':>9} {'rate':>6}")
    names = {"libero10": "LIBERO's first 10 states",
             "libero50": "LIBERO's 50 states",
             "train": f"own {s['demos']} training states x {s['train_rollouts']} seeds"}
    for name in EVAL_SETS:
        if name in res["eval"]:
            e = res["eval"][name]
            log(f"{names[name]:<40} {e['successes']:>4}/{e['episodes']:<4} "
                f"{e['successes'] / e['episodes']:>6.0%}")
    ol = res["open_loop"]
    log(f"open loop ({ol['frames']} frames, first {ol['executed_actions']} actions): MSE "
        f"{ol['policy_mse']:.4f} vs mean action {ol['mean_action_mse']:.4f} "
        f"(ratio {ol['ratio']:.2f}); gripper sign agrees {ol['gripper_sign_agreement']:.1%}")
    t = res["timings_s"]
    log(f"demos {t.get('demos_s', 0):.0f} s, train {t.get('train_s', 0):.0f} s "
        f"({t.get('train_steps_per_s', 0):.1f} steps/s), eval "
        f"{sum(v for k, v in t.items() if k.startswith('eval_')):.0f} s")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", type=int, required=True)
    p.add_argument("--demos", type=int, default=8)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--dit-layers", type=int, default=4)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--resolution", type=int, default=32)
    p.add_argument("--eval", default="libero10,libero50,train",
                   help=f"comma-separated sets from {','.join(EVAL_SETS)}")
    p.add_argument("--train-rollouts", type=int, default=3,
                   help="rollout seeds per training init state")
    p.add_argument("--seed", type=int, default=101, help="model init and training seed")
    p.add_argument("--lanes", type=int, default=8, help="envs per rollout batch")
    p.add_argument("--work", type=Path, default=None,
                   help="keep the demos here (reused when complete); default: a temp folder")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON path (default benchmarks/results/overfit_task{N}_<device>.json)")
    args = p.parse_args(argv)

    evals = tuple(e.strip() for e in args.eval.split(",") if e.strip())
    res = run_probe(task=args.task, demos=args.demos, steps=args.steps, batch=args.batch,
                    lr=args.lr, dit_layers=args.dit_layers, width=args.width,
                    resolution=args.resolution, evals=evals, train_rollouts=args.train_rollouts,
                    seed=args.seed, lanes=args.lanes, work=args.work)
    res["command"] = "python benchmarks/overfit.py " + " ".join(sys.argv[1:] if argv is None
                                                                else argv)
    print_table(res)
    from stagejax.experiment.artifacts import atomic_write_json

    out = args.out or (ROOT / "benchmarks" / "results"
                       / f"overfit_task{args.task}_{_slug(res['provenance']['device_kind'])}.json")
    atomic_write_json(out, res)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
