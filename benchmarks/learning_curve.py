"""Original's direct learning curve for one or more training recipes (issue: a policy that learns).

    python benchmarks/learning_curve.py --preset paper --out OUT \\
        --recipe today:train.batch_size=64,train.lr=3e-4 \\
        --recipe big:train.batch_size=640,train.lr=1e-4 --at 1000,2500,5000
    python benchmarks/learning_curve.py --preset paper --out OUT --recipe today \\
        --recipe libero10 --at 0,1000,2500,5000 --no-source-check   # issue 32 item 5.2
    timeout 540 python benchmarks/learning_curve.py ... --out OUT     # again: resumes

A recipe NAME that is one of `stagejax.recipes.RECIPES` (`libero10`: NVIDIA's LIBERO-10
recipe, its 720-step evaluation included) is applied before the recipe's assignments.

For each recipe, one Original fine-tune of the preset's `train.direct_steps` from the source
checkpoint (seed 101), keeping checkpoints at the `--at` steps (points of the same run, so the
learning-rate schedule is the recipe's own). Each checkpoint is evaluated over the preset's
tasks x episodes (LIBERO's fixed states), all checkpoints of a recipe as one batch.

The Original interface never sees the stage pointer, so its success does not depend on the
progress model: the pointer is driven by the source checkpoint's untrained progress head, and
the progress model (the preset's 10k steps) is not trained. The CSV's stage columns are
therefore meaningless here; success and steps are not.

Everything lives under OUT (demos, corpus and source checkpoint through the runner's cache;
`curves/<recipe>/step<N>/` checkpoints; `curves/<recipe>/eval.json`), so a call cut by
`timeout` resumes: finished checkpoints and evaluations are reused, and a fine-tune resumes
from its snapshot. After every phase the JSON (default
benchmarks/results/learning_curve_<preset>_<card>.json) is rewritten with what is known.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SEED = 101


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "device"


def parse_recipe(text: str) -> tuple[str, list[str]]:
    """'name:section.field=v,section.field=v' -> (name, ['section.field=v', ...])."""
    name, _, rest = text.partition(":")
    if not name or not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise SystemExit(f"error: --recipe {text!r}: expected NAME:section.field=value,...")
    return name, [a for a in rest.split(",") if a.strip()]


def plan_recipe(base, name: str, assigns: list[str], at: list[int]):
    """(name, assignments, resolved config, evaluation steps) of one recipe, checked before any
    work: checkpoints can only be kept between compiled chunks of train.log_every steps."""
    from stagejax import config as C

    from stagejax import recipes

    own_at = [a for a in assigns if a.startswith("at=")]  # NAME:...,at=2500 (one point)
    assigns = [a for a in assigns if not a.startswith("at=")]
    # a named recipe (`--recipe libero10`, as `run --recipe`) first, then its assignments
    cfg = C.override(C.apply_recipe(base, name) if name in recipes.RECIPES else base, assigns)
    steps = cfg.train.direct_steps
    points = [s for s in at if s <= steps] or [steps]
    if own_at:
        points = sorted({int(x) for x in own_at[-1][3:].split("/") if x.strip()})
    # step 0 is the source checkpoint itself, saved with the fine-tune's inputs (issue 24 item 2)
    off = [s for s in points if s < 0 or s > steps or (s % cfg.train.log_every and s != steps)]
    if off:
        raise SystemExit(f"error: --recipe {name}: evaluation steps {off} must be 0 or multiples "
                         f"of train.log_every ({cfg.train.log_every}) up to train.direct_steps "
                         f"({steps})")
    return name, assigns, cfg, points


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="auto")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--recipe", action="append", required=True,
                   help="NAME[:section.field=value,...] (repeatable); a NAME of "
                        "stagejax.recipes.RECIPES (gr00t, libero10) applies that recipe first; "
                        "at=N/M sets this recipe's own evaluation steps")
    p.add_argument("--at", default="1000,2500,5000", help="steps at which to evaluate")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.FIELD=VALUE", help="override for every recipe")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--no-source-check", action="store_true",
                   help="skip the source check (step 0 with every interface; it trains the "
                        "progress model, which drives its pointer)")
    p.add_argument("--eval-batch", type=int, default=0,
                   help="checkpoints evaluated together in one vmapped batch (0: all of a "
                        "recipe); results are saved after each batch")
    args = p.parse_args(argv)

    from stagejax import config as C
    from stagejax import run
    from stagejax.experiment import artifacts as art
    from stagejax.experiment import jobs
    from stagejax.experiment import runner as R
    from stagejax import _host
    from stagejax.experiment import source_quality
    from stagejax.model import train

    base = C.override(C.get_preset(args.preset), args.overrides)
    at = sorted({int(x) for x in args.at.split(",") if x.strip()})
    plans = [plan_recipe(base, name, assigns, at) for name, assigns in map(parse_recipe, args.recipe)]
    args.out.mkdir(parents=True, exist_ok=True)
    run.enable_compilation_cache(args.out)
    prov = _host.provenance(C.config_hash(base))
    dest = args.json or (ROOT / "benchmarks" / "results"
                         / f"learning_curve_{base.name}_{_slug(prov['device_kind'])}.json")
    result = {"preset": base.name, "card": prov["device_kind"], "platform": prov["platform"],
              "jax": prov["jax"], "git_commit": prov["git_commit"], "time": prov["time"],
              "overrides": args.overrides, "seed": SEED, "at": at, "interface": "original",
              "tasks": list(base.rollout.tasks), "episodes_per_task": base.rollout.episodes_per_task,
              "recipes": {}}
    ledger_path = args.out / "learning_curve.json"
    if ledger_path.is_file():  # earlier calls' figures (a resumed run)
        result["recipes"] = json.loads(ledger_path.read_text()).get("recipes", {})

    def save():
        art.atomic_write_json(ledger_path, result)
        art.atomic_write_json(dest, result)

    shared = R.Runner(base, R.RunOptions(out=args.out / "shared"))
    t0 = time.perf_counter()
    demos_dir, _ = shared.make("demos")
    source, _ = shared.make("pretrain")
    result["shared_wall_s"] = round(time.perf_counter() - t0, 1)
    save()
    if not args.no_source_check:  # step 0 of the direct fine-tune, every interface (issue 31)
        t0 = time.perf_counter()
        quality = source_quality.load(shared.make("source_quality")[0] / source_quality.FILE)
        result["source_quality"] = {"results": quality["results"],
                                    "episodes_per_task": quality["episodes_per_task"],
                                    "max_steps": quality["max_steps"],
                                    "wall_s": round(time.perf_counter() - t0, 1)}
        save()

    for name, assigns, cfg, points in plans:
        steps = cfg.train.direct_steps
        rec = result["recipes"].setdefault(name, {})
        recipe = cfg.train.recipe("finetune", steps=steps)
        rec.update(assignments=assigns, batch_size=recipe.batch_size, lr=recipe.lr,
                   steps=steps, warmup_ratio=recipe.warmup_ratio,
                   state_dropout=recipe.state_dropout, color_jitter=list(recipe.color_jitter),
                   max_steps=cfg.rollout.max_steps)
        folder = args.out / "curves" / name
        ckpts = {s: folder / f"step{s}" for s in points}
        missing = [s for s in points if not (ckpts[s] / art.DONE).is_file()]
        src = jobs.Sources(cfg, demos_dir, cache=shared.cache)  # same demos and scene in memory
        if missing:
            tok = jobs.load_tokenizer(source)
            snap = train.Snapshot(str(folder / ".snapshot"), art.hash_key(
                {"recipe": name, "cfg": C.config_hash(cfg), "source": str(source)}))

            def keep(done, params, cfg=cfg, tok=tok, points=points, src=src, name=name):
                if done in points and not (ckpts[done] / art.DONE).is_file():
                    with art.building(ckpts[done]) as tmp:  # standalone: eval --ckpt reads it
                        extra = {"phase": "finetune", "interface": "original", "seed": SEED,
                                 "init": str(source), "recipe": name}
                        jobs.save_weights(src, tmp, params, done, tok, extra)
                        art.mark_done(tmp, {"recipe": name, "step": done}, step=f"curve {name}")

            if 0 in missing:  # the start of the fine-tune: the source's weights, untrained here
                keep(0, jobs.load_params(src, source))
            if any(s > 0 for s in missing):
                t1 = time.perf_counter()
                # (the state carries the member axis: one member here)
                (res,), _ = jobs.finetune(src, [source], recipe, [(SEED, "original")],
                                          name=f"curve {name}", snapshot=snap,
                                          on_chunk=lambda done, state, k=keep: k(
                                              done, train.member(state.params, 0)))
                Path(snap.path).unlink(missing_ok=True)
                rec.update(train_wall_s=round(time.perf_counter() - t1, 1),
                           train_steps_per_s=round(float(res.log["steps_per_s"]), 2),
                           train_compile_s=round(sum(res.log["compile_s"].values()), 1),
                           final_loss=float(res.log["loss"][-1]),
                           resumed_at_step=res.log["resumed_at_step"])
                save()
        rec.setdefault("success", {})
        rec.setdefault("per_task", {})
        rec.setdefault("eval_wall_s", {})
        # the last point first: a call cut short still has the recipe's end point
        todo = sorted((s for s in points if str(s) not in rec["success"]), reverse=True)
        size = args.eval_batch or len(todo) or 1
        for i in range(0, len(todo), size):  # saved after each batch: a cut call loses one
            part = todo[i:i + size]
            t2 = time.perf_counter()
            members = [(SEED, "original")] * len(part)
            records, _ = jobs.run_eval(src, jobs.cell_inputs(src, [ckpts[s] for s in part], source),
                                       [i for _, i in members], label=f"curve-{name} x{len(part)}",
                                       log=shared.log, devices=None)
            wall = round(time.perf_counter() - t2, 1)
            for s, rec_s in zip(part, records):
                ok = np.asarray(rec_s.success, bool)
                tid = np.asarray(rec_s.task_id)
                rec["success"][str(s)] = round(float(ok.mean()), 4)
                rec["per_task"][str(s)] = {str(t): round(float(ok[tid == t].mean()), 4)
                                           for t in sorted(set(tid.tolist()))}
                rec["eval_wall_s"][str(s)] = wall  # of the batch it was in
            save()

    # table
    print(f"\nOriginal direct, seed {SEED}, {len(base.rollout.tasks)} tasks x "
          f"{base.rollout.episodes_per_task} episodes on {result['card']}")
    cols = sorted({int(s) for rec in result["recipes"].values() for s in rec.get("success", {})}
                  | set(at))  # every recipe's own points too
    head = f"{'recipe':<12} {'batch':>6} {'lr':>8} " + " ".join(f"{s:>7}" for s in cols) + \
        f" {'steps/s':>8}"
    print(head)
    print("-" * len(head))
    for name, rec in result["recipes"].items():
        cells = " ".join(f"{rec.get('success', {}).get(str(s), float('nan')):>7.3f}" for s in cols)
        print(f"{name:<12} {rec['batch_size']:>6} {rec['lr']:>8.1e} {cells} "
              f"{rec.get('train_steps_per_s', float('nan')):>8}")
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
