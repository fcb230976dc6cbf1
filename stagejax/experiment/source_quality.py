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

This module is the check's file (its configs, JSON, table) and imports no JAX (the report reads
it); the measurement itself is the source-check job, `experiment.jobs.source_check`.
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

from stagejax import task_registry
from stagejax.errors import InputError

FORMAT = "stagejax-source-quality/2"  # /2: + step 0 (Original, full task)
FILE = "source_quality.json"
ORACLE_SET = "fine"  # its stage 1 is each task's first expert sub-task, as in the corpus


def first_subtask_prompts(corpus_meta: dict, tasks) -> dict[int, str]:
    """task -> the corpus's most frequent instruction of its stage-1 episodes: the task's
    own (the in_domain corpus), else those of corpus sub-tasks in the task's scene (the
    disjoint corpus's rows name their `layout`), else of the whole corpus.

    corpus_meta: corpus.json's contents (`pretrain_corpus.build_corpus`)."""
    instructions = corpus_meta["instructions"]
    firsts = [row for row in corpus_meta["episodes"] if row["stage"] == 1]
    out = {}
    for t in tasks:
        layout = task_registry.TASKS[int(t)].layout
        ids = (Counter(r["instruction_id"] for r in firsts if r["task_id"] == t)
               or Counter(r["instruction_id"] for r in firsts if r.get("layout") == layout)
               or Counter(r["instruction_id"] for r in firsts))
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


def step0_config(cfg):
    """The run's own evaluation (tasks, horizon, pointer, seed), at the check's episodes."""
    return dataclasses.replace(cfg, rollout=dataclasses.replace(
        cfg.rollout, episodes_per_task=cfg.rollout.source_check_episodes))


def markdown(result: dict) -> str:
    """A table of the check for the report."""
    lines = [f"Source checkpoint on its own sub-tasks: the first sub-task of each task from "
             f"LIBERO's states, {result['episodes_per_task']} episodes a task, at most "
             f"{result['max_steps']} control steps, prompted in the corpus's words; done when "
             f"the oracle's stage-1 predicate holds. Mean {result['mean_success']:.0%}.", "",
             "| Task id | Task | Corpus prompt | Done |", "|---:|---|---|---:|"]
    for t, row in result["per_task"].items():
        lines.append(f"| {t} | {task_registry.TASKS[int(t)].language} | {row['prompt']} | "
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
