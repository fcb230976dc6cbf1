"""How good the source checkpoint is on its own data: closed-loop success on single sub-tasks.

The source stands for GR00T's pretraining (issue 15), so the study's numbers are only as
meaningful as it is strong. This measures it where it was trained: in each task's scene, from
LIBERO's fixed evaluation states, prompted with the corpus's own instruction for the task's
first sub-task (the most frequent template of that sub-task in the corpus, so every word is in
the source's vocabulary), with the corpus's normalisation stats. The sub-task counts as done
when the oracle's "fine" stage predicate of stage 1 holds at a progress request
(`rollout.oracle`: the first pick is held, task 2's knob is on, ...), within
`rollout.source_check_steps` control steps.

Only the first sub-task is measured: the later ones start from mid-task states that LIBERO's
fixed states do not provide.

Step 0 (`measure_step0`): the same weights as the direct fine-tune's first step sees them,
Original on the study's own instructions with the demos' norm stats, the whole task within
LIBERO's horizon from the same states, judged by LIBERO's goal. It says how far from the
study's starting point the direct arrangement begins (issue 24 item 2): GR00T's source has
never done a LIBERO-10 task, this one has done their sub-tasks in the same scenes.
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import numpy as np

FORMAT = "stagejax-source-quality/2"  # /2: + step 0 (Original, full task)
FILE = "source_quality.json"
ORACLE_SET = "fine"  # its stage 1 is each task's first expert sub-task, as in the corpus


def first_subtask_prompts(corpus_meta: dict, tasks) -> dict[int, str]:
    """task -> the corpus's most frequent instruction of its stage-1 episodes.

    corpus_meta: corpus.json's contents (`pretrain_corpus.build_corpus`)."""
    from stagejax.errors import InputError

    instructions = corpus_meta["instructions"]
    out = {}
    for t in tasks:
        ids = Counter(row["instruction_id"] for row in corpus_meta["episodes"]
                      if row["task_id"] == t and row["stage"] == 1)
        if not ids:
            raise InputError(f"corpus.json: no stage-1 episode of task {t}")
        best = min(ids, key=lambda i: (-ids[i], i))  # most frequent, then lowest id
        out[int(t)] = instructions[best]
    return out


def check_config(cfg):
    """The evaluation config: the run's, with the fine set's oracle, the check's budget."""
    return dataclasses.replace(
        cfg,
        data=dataclasses.replace(cfg.data, annotations=ORACLE_SET),
        rollout=dataclasses.replace(cfg.rollout, max_steps=cfg.rollout.source_check_steps,
                                    pointer="learned",
                                    episodes_per_task=cfg.rollout.source_check_episodes,
                                    tasks=tuple(cfg.data.tasks)))


def measure(scene, source, corpus_dir, cfg, *, log=None) -> dict:
    """Run the check; returns the JSON-able result (see module doc).

    source: the source checkpoint (`checkpoint.load_pretrained`): its params, tokenizer and
    the corpus's norm stats it was trained with; corpus_dir: only corpus.json is read."""
    from stagejax.data.stages import annotation_set
    from stagejax.model.interfaces import PromptTable
    from stagejax.rollout import evaluation
    from stagejax.sim.tasks import TASKS

    meta = json.loads((Path(corpus_dir) / "corpus.json").read_text())
    ccfg = check_config(cfg)
    tasks = list(ccfg.rollout.tasks)
    chosen = first_subtask_prompts(meta, tasks)
    fine = annotation_set(ORACLE_SET)
    # one row per LIBERO-10 task (prompt_id == task_id); unmeasured tasks keep their own text
    texts = [chosen.get(t, TASKS[t].language) for t in range(len(TASKS))]
    phrases = [fine.phrases[t] for t in range(len(TASKS))]
    prompts = PromptTable.build(source.tokenizer, cfg.model, texts, phrases)
    # Original never reads the pointer, so the source's own (untrained) progress head drives it
    agent = evaluation.Agent(policy_params=source.params, progress_params=source.params,
                             interface="original", prompts=prompts, norm_stats=source.norm_stats)
    records = evaluation.evaluate(scene, agent, ccfg, log=log, label="source check")
    reached = np.any(records.true_stage >= 2, axis=1)
    per_task = {}
    for t in tasks:
        sel = records.task_id == t
        per_task[str(t)] = {"prompt": chosen[t], "episodes": int(sel.sum()),
                            "successes": int(reached[sel].sum()),
                            "success_rate": round(float(reached[sel].mean()), 4)}
    return {"format": FORMAT, "what": "source checkpoint, first sub-task of each task, "
            "closed loop from LIBERO's states, corpus prompt and norm stats",
            "oracle_set": ORACLE_SET, "max_steps": ccfg.rollout.max_steps,
            "episodes_per_task": ccfg.rollout.episodes_per_task,
            "rollout_seed": ccfg.rollout.rollout_seed,
            "mean_success": round(float(reached.mean()), 4), "per_task": per_task}


def step0_config(cfg):
    """The run's own evaluation (tasks, horizon, pointer, seed), at the check's episodes."""
    return dataclasses.replace(cfg, rollout=dataclasses.replace(
        cfg.rollout, episodes_per_task=cfg.rollout.source_check_episodes))


def measure_step0(scene, source, prompts, norm_stats, cfg, *, log=None) -> dict:
    """Original's full-task success of the source's weights (see module doc).

    prompts: the run's PromptTable under the source's tokenizer (the study's instructions);
    norm_stats: the demos' (the fine-tune's) normalisation."""
    from stagejax.rollout import evaluation

    ccfg = step0_config(cfg)
    agent = evaluation.Agent(policy_params=source.params, progress_params=source.params,
                             interface="original", prompts=prompts, norm_stats=norm_stats)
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


def markdown(result: dict) -> str:
    """A table of the check for the report."""
    from stagejax.sim.tasks import TASKS

    lines = [f"Source checkpoint on its own sub-tasks: the first sub-task of each task from "
             f"LIBERO's states, {result['episodes_per_task']} episodes a task, at most "
             f"{result['max_steps']} control steps, prompted in the corpus's words; done when "
             f"the oracle's stage-1 predicate holds. Mean {result['mean_success']:.0%}.", "",
             "| Task id | Task | Corpus prompt | Done |", "|---:|---|---|---:|"]
    for t, row in result["per_task"].items():
        lines.append(f"| {t} | {TASKS[int(t)].language} | {row['prompt']} | "
                     f"{row['successes']}/{row['episodes']} |")
    step0 = result.get("step0")
    if step0:
        per = ", ".join(f"task {t} {v['successes']}/{v['episodes']}"
                        for t, v in step0["per_task"].items())
        lines += ["", f"Step 0 of the direct fine-tune (the source's weights, Original on the "
                      f"study's instructions, the whole task within {step0['max_steps']} steps, "
                      f"LIBERO's goal): {step0['mean_success']:.0%} ({per})."]
    return "\n".join(lines) + "\n"


def load(path) -> dict | None:
    """The check's JSON, or None if absent; InputError names the file when malformed."""
    from stagejax.errors import InputError

    p = Path(path)
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not JSON ({e})") from None
    for field in ("format", "per_task", "mean_success", "episodes_per_task", "max_steps"):
        if field not in data:
            raise InputError(f"{p}: missing field {field!r}")
    return data
