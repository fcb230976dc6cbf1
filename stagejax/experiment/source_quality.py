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
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import numpy as np

FORMAT = "stagejax-source-quality/1"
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
