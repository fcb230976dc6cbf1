"""Step 0 of the direct fine-tune: what the source checkpoint does with each interface.

The study's direct runs start from GR00T N1.6, which had never done LIBERO-10's sub-tasks;
here the source is this project's own pretraining. How far from the study's starting point
direct begins is measured where the fine-tune begins: the source's weights as the direct
fine-tune's step 0 sees them, for **every** interface of the run (`cfg.interfaces`, in the
interface registry's order): the study's prompts for that interface under the source's
tokenizer, the demos' norm stats, the run's own evaluation (its tasks, horizon, rollout seed;
the learned pointer from the shared progress model, which drives TaskCtx's phrase and
Stage-State's z), from LIBERO's first `rollout.source_check_episodes` states of each task.
Two measures per episode:

  whole task     LIBERO's goal (the cells' `success`);
  first subgoal  the goal term(s) of the task's first subgoal in the study's order (the
                 ("goal", i) conditions of the task record's `subgoal_stages[0]`,
                 `first_subgoal_terms`: task 2's stove on = term 0, task 3's bowl in the
                 drawer = term 1) held after some executed control step (each of them; every
                 LIBERO-10 first subgoal has one term). LIBERO's In/On may hold while the
                 object is still in the hand, and this counts that, as LIBERO's success does.

The evaluation is the cells' own program: the check's programs are the direct arrangement's
evaluation groups with every checkpoint replaced by the source (`check_programs`), so it
compiles nothing the cells do not (one program per interface with `rollout.eval_group`
"cell"; with "all" the whole group runs and the first member of each interface is kept).

This module is the check's file (its config, programs, JSON, Markdown, loader) and imports
no JAX (the report reads it); the measurement is the source-check job,
`experiment.jobs.source_check`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from stagejax import interface_registry, task_registry
from stagejax._host import read_json
from stagejax.errors import InputError
from stagejax.experiment import groups

FORMAT = "stagejax-source-quality/3"  # /3: every interface, whole task and first subgoal
FILE = "source_quality.json"
MARKDOWN = "source_quality.md"
STEP0_OF = "direct"  # the arrangement whose step 0 this is (its cells start at the source)
MEASURES = ("whole_task", "first_subgoal")
MEASURE_LABELS = {"whole_task": "Whole task", "first_subgoal": "First subgoal"}


# ----------------------------------------------------------------------------- what is run


def first_subgoal_terms(spec: task_registry.TaskSpec) -> tuple[int, ...]:
    """The goal-term indices (positions in `spec.goal`, LIBERO's BDDL order) of the task's
    first subgoal: the ("goal", i) conditions of its `subgoal_stages[0]`."""
    terms = tuple(int(c[1]) for c in spec.subgoal_stages[0].done_when if c[0] == "goal")
    if not terms:
        raise ValueError(f"task record {spec.language!r}: its first subgoal stage "
                         f"{spec.subgoal_stages[0].phrase!r} names no goal term")
    return terms


def check_config(cfg):
    """The run's evaluation config at the check's episodes, with the learned pointer (the
    study's), whatever pointer the run's cells use."""
    return dataclasses.replace(cfg, rollout=dataclasses.replace(
        cfg.rollout, episodes_per_task=cfg.rollout.source_check_episodes, pointer="learned"))


def check_interfaces(cfg) -> list[str]:
    """The interfaces measured: the run's, in the registry's order."""
    return [i for i in interface_registry.names() if i in cfg.interfaces]


def check_programs(cfg) -> list[tuple[str, ...]]:
    """The evaluation programs of the check, each an interface per member: the step-0
    arrangement's evaluation groups (`groups.eval_group`) with the source in every member's
    place, a group run only if it brings an interface not yet measured (the seeds' groups
    are the same program on the same weights)."""
    programs, covered = [], set()
    for seed, interface in groups.cells(cfg, STEP0_OF):
        members = tuple(m.interface for m in groups.eval_group(cfg, STEP0_OF, seed, interface))
        if set(members) - covered:
            programs.append(members)
            covered |= set(members)
    return programs


def first_subgoal_done(task_ids, goal_terms_ever, specs=task_registry.TASKS) -> np.ndarray:
    """bool[N]: every goal term of the episode's task's first subgoal held at some step.

    goal_terms_ever: bool[N, G] (`EpisodeRecords.goal_terms_ever`, the task's goal order)."""
    ever = np.asarray(goal_terms_ever, bool)
    task_ids = np.asarray(task_ids)
    if ever.ndim != 2 or ever.shape[0] != task_ids.shape[0] or ever.shape[1] == 0:
        raise InputError(f"source check: goal_terms_ever has shape {ever.shape} for "
                         f"{task_ids.shape[0]} episodes (records made without it?)")
    out = np.zeros(task_ids.shape[0], bool)
    for t in np.unique(task_ids):
        sel = task_ids == t
        out[sel] = ever[sel][:, list(first_subgoal_terms(specs[int(t)]))].all(axis=1)
    return out


# ----------------------------------------------------------------------------- the file


def result(cfg, per_interface: dict, goal_names: dict) -> dict:
    """The check's JSON (`FORMAT`; the schema is `load`'s) from, per interface, its records'
    (task_id i32[N], whole task bool[N], first subgoal bool[N]).

    goal_names: task -> LIBERO's names of its goal terms (`sim.tasks.libero_goal_names`)."""
    r = cfg.rollout
    tasks = sorted({int(t) for t in r.tasks})
    first = {}
    for t in tasks:
        spec = task_registry.TASKS[t]
        terms = first_subgoal_terms(spec)
        first[str(t)] = {"phrase": spec.subgoal_stages[0].phrase, "goal_terms": list(terms),
                         "goal_names": [goal_names[t][j] for j in terms]}
    results = {}
    for name, (task_ids, whole, sub) in per_interface.items():
        task_ids = np.asarray(task_ids)
        per_task = {}
        for t in tasks:
            sel = task_ids == t
            per_task[str(t)] = {"episodes": int(sel.sum()),
                                "whole_task": int(np.asarray(whole, bool)[sel].sum()),
                                "first_subgoal": int(np.asarray(sub, bool)[sel].sum())}
        n = sum(v["episodes"] for v in per_task.values())
        results[name] = {m: {"successes": sum(v[m] for v in per_task.values()), "episodes": n}
                         for m in MEASURES}
        results[name]["per_task"] = per_task
    interfaces = [i for i in interface_registry.names() if i in per_interface]
    return {"format": FORMAT,
            "what": "step 0 of the direct fine-tune: the source checkpoint's weights with each "
                    "interface's inputs (the study's prompts, the source's tokenizer, the demos' "
                    "norm stats, the learned pointer of the shared progress model), from "
                    "LIBERO's states; whole task = LIBERO's goal, first subgoal = the goal "
                    "term(s) of the task's first subgoal held after some control step",
            "preset": cfg.name, "tasks": tasks, "episodes_per_task": int(r.episodes_per_task),
            "max_steps": int(r.max_steps), "rollout_seed": int(r.rollout_seed),
            "pointer": r.pointer, "interfaces": interfaces,
            "labels": {i: interface_registry.LABELS[i] for i in interfaces},
            "first_subgoal": first, "results": results}


def _pct(successes: int, episodes: int) -> str:
    k, n = successes, episodes
    return f"{k}/{n} ({100.0 * k / n:.1f}%)" if n else f"{k}/{n}"


def summary_line(name: str, row: dict, label: str | None = None) -> str:
    """One interface's rates, for the log."""
    return (f"{label or name}: whole task {_pct(**row['whole_task'])}, first subgoal "
            f"{_pct(**row['first_subgoal'])}")


def markdown(res: dict, *, per_task: bool = True) -> str:
    """The "Step 0" table (interfaces x {whole task, first subgoal}), then, with `per_task`,
    the same per task."""
    tasks = res["tasks"]
    firsts = "; ".join(f"task {t}: {' and '.join(res['first_subgoal'][str(t)]['goal_names'])} "
                       f"(\"{res['first_subgoal'][str(t)]['phrase']}\")" for t in tasks)
    lines = [f"Step 0 of the direct fine-tune: the source checkpoint's weights with each "
             f"interface's inputs (the study's prompts under the source's tokenizer, the demos' "
             f"norm stats, the {res['pointer']} pointer from the shared progress model), from "
             f"LIBERO's first {res['episodes_per_task']} states of each task (tasks "
             f"{', '.join(str(t) for t in tasks)}), at most {res['max_steps']} control steps, "
             f"rollout seed {res['rollout_seed']} (preset `{res['preset']}`). Whole task: LIBERO's "
             f"goal. First subgoal: the goal term of the task's first subgoal held after some "
             f"control step ({firsts}).", "",
             "| Interface | Whole task | First subgoal |", "|---|---:|---:|"]
    for i in res["interfaces"]:
        row = res["results"][i]
        lines.append(f"| {res['labels'][i]} | {_pct(**row['whole_task'])} | "
                     f"{_pct(**row['first_subgoal'])} |")
    if per_task:
        head = ["Task"] + [f"{res['labels'][i]}: {MEASURE_LABELS[m].lower()}"
                           for i in res["interfaces"] for m in MEASURES]
        lines += ["", "Per task, k/n:", "", "| " + " | ".join(head) + " |",
                  "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
        for t in tasks:
            cells = [f"{res['results'][i]['per_task'][str(t)][m]}/"
                     f"{res['results'][i]['per_task'][str(t)]['episodes']}"
                     for i in res["interfaces"] for m in MEASURES]
            lines.append(f"| {t}: {task_registry.TASKS[t].language} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def load(path) -> dict | None:
    """The check's JSON, or None if absent. InputError names the file and the field when it
    is malformed or of another format (an older check's: run the source check again).

    Schema (`FORMAT`): format, what, preset, tasks [int], episodes_per_task, max_steps,
    rollout_seed, pointer, interfaces [name], labels {name: label}, first_subgoal {task:
    {phrase, goal_terms [int], goal_names [str]}}, results {interface: {whole_task:
    {successes, episodes}, first_subgoal: {successes, episodes}, per_task {task: {episodes,
    whole_task, first_subgoal}}}}; totals are the per-task sums."""
    p = Path(path)
    data = read_json(p, InputError, default=None, kind=dict)
    if data is None:
        return None
    if data.get("format") != FORMAT:
        raise InputError(f"{p}: field 'format' is {data.get('format')!r}, not {FORMAT!r} (a "
                         "source check of older code: run the arrangement again to redo it)")
    _check(p, data)
    return data


def _need(p, data, field, kind, where=""):
    name = f"{where}{field}"
    if not isinstance(data, dict) or field not in data:
        raise InputError(f"{p}: missing field {name!r}")
    value = data[field]
    ok = (isinstance(value, kind) and not isinstance(value, bool)) if kind is int else \
        isinstance(value, kind)
    if not ok or (kind is int and value < 0):
        raise InputError(f"{p}: field {name!r} must be a "
                         f"{'non-negative integer' if kind is int else kind.__name__}, "
                         f"got {value!r}")
    return value


def _check(p, data) -> None:
    for field in ("episodes_per_task", "max_steps", "rollout_seed"):
        _need(p, data, field, int)
    for field in ("preset", "pointer"):
        _need(p, data, field, str)
    tasks = _need(p, data, "tasks", list)
    if not tasks or not all(isinstance(t, int) and 0 <= t < len(task_registry.TASKS)
                            for t in tasks):
        raise InputError(f"{p}: field 'tasks' must list task ids 0..{len(task_registry.TASKS) - 1}")
    interfaces = _need(p, data, "interfaces", list)
    labels, first, results = (_need(p, data, f, dict) for f in
                              ("labels", "first_subgoal", "results"))
    for t in tasks:
        row = _need(p, first, str(t), dict, "first_subgoal.")
        _need(p, row, "phrase", str, f"first_subgoal.{t}.")
        _need(p, row, "goal_names", list, f"first_subgoal.{t}.")
    for i in interfaces:
        _need(p, labels, i, str, "labels.")
        row = _need(p, results, i, dict, "results.")
        per_task = _need(p, row, "per_task", dict, f"results.{i}.")
        counts = {}
        for t in tasks:
            where = f"results.{i}.per_task.{t}."
            cell = _need(p, per_task, str(t), dict, f"results.{i}.per_task.")
            n = _need(p, cell, "episodes", int, where)
            for m in MEASURES:
                k = _need(p, cell, m, int, where)
                if k > n:
                    raise InputError(f"{p}: field {where}{m!r} is {k}, more than its {n} episodes")
                counts.setdefault(m, [0, 0])
                counts[m][0] += k
                counts[m][1] += n
        for m in MEASURES:
            total = _need(p, row, m, dict, f"results.{i}.")
            got = [_need(p, total, f, int, f"results.{i}.{m}.") for f in ("successes", "episodes")]
            if got != counts[m]:
                raise InputError(f"{p}: field 'results.{i}.{m}' is {got[0]}/{got[1]}, but its "
                                 f"per-task counts sum to {counts[m][0]}/{counts[m][1]}")
