"""The source-check job (OUT/pretrain/quality): the source checkpoint on its own first
sub-tasks (`measure`) and as the direct fine-tune's step 0 (`measure_step0`); what is measured,
and the files, are `experiment.source_quality`'s."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stagejax.data.stages import annotation_set
from stagejax.experiment import artifacts as art
from stagejax.experiment import source_quality
from stagejax.experiment.jobs.sources import Sources
from stagejax.model import checkpoint
from stagejax.model.interfaces import PromptTable
from stagejax.rollout import evaluation
from stagejax.sim.tasks import TASKS


def check_source(src: Sources, source: Path, corpus_dir: Path, dest: Path, *, log) -> dict:
    """OUT/pretrain/quality's files: the source checkpoint on its own first sub-tasks."""
    ckpt = checkpoint.load_pretrained(source)
    res = measure(src.scene(), ckpt, corpus_dir, src.cfg, log=log)
    res["step0"] = measure_step0(src.scene(), ckpt, src.task_prompts(ckpt.tokenizer),
                                 src.norm_stats(), src.cfg, log=log)
    art.atomic_write_json(Path(dest) / source_quality.FILE, res)
    art.atomic_write_text(Path(dest) / "source_quality.md", source_quality.markdown(res))
    log(f"[source check] first sub-task done in {res['mean_success']:.0%} of "
        f"{sum(v['episodes'] for v in res['per_task'].values())} episodes; the whole task at "
        f"step 0 (Original) in {res['step0']['mean_success']:.0%}")
    return {"mean_success": res["mean_success"], "step0_success": res["step0"]["mean_success"]}


def _views(source):
    """The source sees the crop it was trained with (its recipe's), both as the policy and as
    the (untrained) progress head that drives Original's unused pointer."""
    return evaluation.Views(source.crop_scale, source.crop_scale)


def measure(scene, source, corpus_dir, cfg, *, log=None) -> dict:
    """Run the check; returns the JSON-able result (`source_quality`'s module doc).

    source: the source checkpoint (`checkpoint.load_pretrained`): its params, tokenizer and
    the corpus's norm stats it was trained with; corpus_dir: only corpus.json is read."""
    meta = json.loads((Path(corpus_dir) / "corpus.json").read_text())
    ccfg = source_quality.check_config(cfg)
    tasks = list(ccfg.rollout.tasks)
    chosen = source_quality.first_subtask_prompts(meta, tasks)
    fine = annotation_set(source_quality.ORACLE_SET)
    # one row per LIBERO-10 task (prompt_id == task_id); unmeasured tasks keep their own text
    texts = [chosen.get(t, TASKS[t].language) for t in range(len(TASKS))]
    phrases = [fine.phrases[t] for t in range(len(TASKS))]
    prompts = PromptTable.build(source.tokenizer, cfg.model, texts, phrases)
    # Original never reads the pointer, so the source's own (untrained) progress head drives it
    agent = evaluation.Agent(policy_params=source.params, progress_params=source.params,
                             interface="original", prompts=prompts, norm_stats=source.norm_stats,
                             views=_views(source))
    records = evaluation.evaluate(scene, agent, ccfg, log=log, label="source check")
    reached = np.any(records.true_stage >= 2, axis=1)
    per_task = {}
    for t in tasks:
        sel = records.task_id == t
        per_task[str(t)] = {"prompt": chosen[t], "episodes": int(sel.sum()),
                            "successes": int(reached[sel].sum()),
                            "success_rate": round(float(reached[sel].mean()), 4)}
    return {"format": source_quality.FORMAT,
            "what": "source checkpoint, first sub-task of each task, closed loop from "
                    "LIBERO's states, corpus prompt and norm stats",
            "oracle_set": source_quality.ORACLE_SET, "max_steps": ccfg.rollout.max_steps,
            "episodes_per_task": ccfg.rollout.episodes_per_task,
            "rollout_seed": ccfg.rollout.rollout_seed,
            "mean_success": round(float(reached.mean()), 4), "per_task": per_task}


def measure_step0(scene, source, prompts, norm_stats, cfg, *, log=None) -> dict:
    """Original's full-task success of the source's weights (`source_quality`'s module doc).

    prompts: the run's PromptTable under the source's tokenizer (the study's instructions);
    norm_stats: the demos' (the fine-tune's) normalisation."""
    ccfg = source_quality.step0_config(cfg)
    agent = evaluation.Agent(policy_params=source.params, progress_params=source.params,
                             interface="original", prompts=prompts, norm_stats=norm_stats,
                             views=_views(source))
    records = evaluation.evaluate(scene, agent, ccfg, log=log, label="source step 0")
    ok = np.asarray(records.success, bool)
    tid = np.asarray(records.task_id)
    return {"what": "source checkpoint's weights as the direct fine-tune's step 0: Original on "
                    "the study's instructions, the whole task, LIBERO's goal and horizon",
            "max_steps": ccfg.rollout.max_steps,
            "episodes_per_task": ccfg.rollout.episodes_per_task,
            "mean_success": round(float(ok.mean()), 4),
            "per_task": {str(t): {"episodes": int((tid == t).sum()),
                                  "successes": int(ok[tid == t].sum())}
                         for t in sorted(set(tid.tolist()))}}
