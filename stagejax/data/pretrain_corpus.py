"""The pretraining corpus of the source checkpoint: single-stage sub-tasks in the ten scenes.

It plays the role of GR00T's pretraining data: no LIBERO-10 long-horizon episode is in it, and
none of the study's prompts either. The experts run full demos from freshly sampled init states
(key `data.corpus_seed`, a stream separate from the fine-tuning demos), and each stage of a
successful demo becomes one episode. The segment starts where the previous stage left the scene
(e.g. setting the book down in the caddy starts holding it).

Prompts: the corpus has its own vocabulary, because the study's source checkpoint was never
trained on the LIBERO-10 instructions or on its stage phrases (TaskCtx would otherwise inherit
a grounding of its own text that the study's policy never had). Each expert stage is a
`Subtask` (what it does, to which object or fixture, where); each kind of sub-task has several
`TEMPLATES` that name the same objects in other words ("grasp the book", "lower the book into
the back compartment of the caddy"). An episode's template is drawn from its own key,
`fold_in(fold_in(fold_in(key(corpus_seed) ^ prompt stream, task), source demo), stage)`, so the
corpus is deterministic and its prompts never depend on which other tasks were built.
`corpus_prompts()` lists every prompt the corpus can hold without running the sim.

Files in the corpus folder: `task{N}.npz` (the demo-file layout, one episode per segment, plus
`segment_stage` and `segment_demo`), `corpus.json` (instructions, one row per episode).
`load_corpus(dir)` returns a `Corpus`: a `Dataset` whose `prompt_id` indexes `instructions`,
every frame at stage 1 of a one-stage episode with its local progress target.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import jax
import numpy as np

from stagejax._host import NUM_TASKS
from stagejax.data import annotations as ann_lib
from stagejax.data import demos as demos_lib
from stagejax.data.dataset import Dataset, Episode, NormStats, atomic_write_json, from_episodes
from stagejax.data.stages import NUM_STAGES
from stagejax.errors import InputError

# /2: templated prompts of its own (/1 used the stage phrases); /3: recorded in the demos'
# batch shape (the same episodes, but XLA rounds the batched physics by batch width)
FORMAT = "stagejax-corpus/3"
_STREAM = 0xC0  # folds the corpus key away from the demo stream even if the seeds coincide
_PROMPT_STREAM = 0xC1  # the template draws: a key stream of their own


class Subtask(NamedTuple):
    """What one expert stage does: `kind` (a key of TEMPLATES), the object or fixture acted
    on, and where it goes ("" when the kind needs no place)."""

    kind: str
    target: str = ""
    place: str = ""


# Several ways to ask for each kind of sub-task. Deliberately none of the study's verbs
# ("pick up", "place", "put", "press", "close", "withdraw", "retract"): the corpus must not
# teach the fine-tuning prompts (tests/test_pretrain_corpus.py checks the disjointness).
TEMPLATES: dict[str, tuple[str, ...]] = {
    "grasp": ("grasp the {target}", "take hold of the {target}",
              "reach for the {target} and lift it", "get a firm grip on the {target}"),
    "put_in": ("set the {target} down inside the {place}", "lower the {target} into the {place}",
               "drop the {target} into the {place}",
               "carry the {target} over and release it in the {place}"),
    "put_on": ("set the {target} down on the {place}", "rest the {target} on top of the {place}",
               "lower the {target} onto the {place}",
               "carry the {target} over and release it on the {place}"),
    "put_right_of": ("set the {target} down to the right of the {place}",
                     "rest the {target} on the table right of the {place}",
                     "lower the {target} beside the {place}, on its right side"),
    "switch_on": ("push the button on the {target}", "switch the {target} on at its button",
                  "activate the {target} with its button"),
    "shut": ("shut the {target}", "push the {target} shut", "slide the {target} in until it shuts"),
    "leave": ("pull the gripper back out of the {target}", "back the hand out of the {target}",
              "move the hand clear of the {target}"),
    "behind": ("bring the hand around behind the {target}",
               "move the gripper to the outer side of the {target}",
               "get the hand behind the open {target}"),
    "swing_shut": ("swing the {target} shut", "push the {target} until it shuts",
                   "shut the {target} with the hand"),
    "rest": ("bring the arm back to its rest pose", "return the arm to its home position",
             "move the arm back to where it started"),
}


def _pick_and_put(obj: str, kind: str, place: str) -> tuple[Subtask, Subtask]:
    return Subtask("grasp", obj), Subtask(kind, obj, place)


# One Subtask per expert stage (data.experts' one-based stage_k, in canonical order).
SUBTASKS: tuple[tuple[Subtask, ...], ...] = (
    (*_pick_and_put("alphabet soup", "put_in", "basket"),
     *_pick_and_put("tomato sauce", "put_in", "basket"), Subtask("rest")),
    (*_pick_and_put("cream cheese box", "put_in", "basket"),
     *_pick_and_put("butter", "put_in", "basket"), Subtask("rest")),
    (Subtask("switch_on", "stove"), *_pick_and_put("moka pot", "put_on", "stove"), Subtask("rest")),
    (*_pick_and_put("black bowl", "put_in", "bottom drawer"), Subtask("shut", "bottom drawer"),
     Subtask("rest")),
    (*_pick_and_put("white mug", "put_on", "left plate"),
     *_pick_and_put("yellow and white mug", "put_on", "right plate"), Subtask("rest")),
    (*_pick_and_put("book", "put_in", "back compartment of the caddy"), Subtask("rest")),
    (*_pick_and_put("white mug", "put_on", "plate"),
     *_pick_and_put("chocolate pudding", "put_right_of", "plate"), Subtask("rest")),
    (*_pick_and_put("alphabet soup", "put_in", "basket"),
     *_pick_and_put("cream cheese box", "put_in", "basket"), Subtask("rest")),
    (*_pick_and_put("left moka pot", "put_on", "stove"),
     *_pick_and_put("right moka pot", "put_on", "stove"), Subtask("rest")),
    (*_pick_and_put("yellow and white mug", "put_in", "microwave"), Subtask("leave", "microwave"),
     Subtask("behind", "microwave door"), Subtask("swing_shut", "microwave door"),
     Subtask("rest")),
)


def subtask_prompts(subtask: Subtask) -> tuple[str, ...]:
    """Every prompt of one sub-task, in TEMPLATES order."""
    return tuple(t.format(target=subtask.target, place=subtask.place)
                 for t in TEMPLATES[subtask.kind])


def corpus_prompts(tasks=None) -> tuple[str, ...]:
    """Every prompt the corpus of `tasks` (default all ten) can hold, sorted, without the sim."""
    tasks = range(len(SUBTASKS)) if tasks is None else tasks
    return tuple(sorted({p for t in tasks for s in SUBTASKS[int(t)] for p in subtask_prompts(s)}))


def corpus_key(cfg):
    return jax.random.fold_in(jax.random.key(cfg.data.corpus_seed), _STREAM)


def template_choices(corpus_seed: int, task_id: int, demos, stages) -> np.ndarray:
    """Template index of each (source demo, one-based stage) episode of a task: drawn from
    the episode's own key, so it depends on nothing but (seed, task, demo, stage)."""
    subtasks = SUBTASKS[int(task_id)]
    stages = np.asarray(stages, np.int32)
    if stages.size and (stages.min() < 1 or stages.max() > len(subtasks)):
        raise InputError(f"task {task_id}: corpus stages {sorted(set(stages.tolist()))} outside "
                         f"1..{len(subtasks)}")
    counts = np.asarray([len(TEMPLATES[s.kind]) for s in subtasks], np.int32)
    base = jax.random.fold_in(jax.random.key(int(corpus_seed)), _PROMPT_STREAM)
    base = jax.random.fold_in(base, int(task_id))

    def one(demo, stage, n):
        key = jax.random.fold_in(jax.random.fold_in(base, demo), stage)
        return jax.random.randint(key, (), 0, n)

    if stages.size == 0:
        return np.zeros(0, np.int32)
    return np.asarray(jax.vmap(one)(np.asarray(demos, np.int32), stages,
                                    counts[stages - 1]), np.int32)


def episode_prompts(corpus_seed: int, task_id: int, demos, stages) -> list[str]:
    """The prompt of each (source demo, one-based stage) episode of a task."""
    picks = template_choices(corpus_seed, task_id, demos, stages)
    return [subtask_prompts(SUBTASKS[int(task_id)][int(s) - 1])[int(j)]
            for s, j in zip(stages, picks)]


@dataclass(frozen=True)
class Corpus:
    dataset: Dataset
    norm_stats: NormStats
    instructions: tuple[str, ...]  # prompt_id -> instruction
    phrases: tuple[tuple[str, ...], ...]  # per prompt: () (the instruction is the whole prompt)


def build_corpus(cfg, corpus_dir, tasks=None, log=print, recorder=None) -> dict:
    """Run the experts and write the corpus files into `corpus_dir`."""
    corpus_dir = os.fspath(corpus_dir)
    os.makedirs(corpus_dir, exist_ok=True)
    tasks = list(range(NUM_TASKS)) if tasks is None else [int(t) for t in tasks]
    per_stage = cfg.data.pretrain_demos_per_stage
    rec = recorder or demos_lib.Recorder(cfg)
    instructions: list[str] = []
    rows = []
    per = max(1, int(cfg.data.tasks_per_batch))
    runs = [r for g in range(0, len(tasks), per)
            for r in demos_lib.run_tasks(rec, tasks[g:g + per], per_stage, 0, corpus_key(cfg),
                                         libero_eval=False, max_rounds=cfg.data.max_attempts,
                                         log=log, label="corpus",
                                         # the demos' batch shape: one compiled program for
                                         # both steps (a compile costs more than the extra envs)
                                         slots_per_task=demos_lib.batch_size(cfg))]
    for tid, run in zip(tasks, runs):
        if len(SUBTASKS[tid]) != NUM_STAGES[tid]:
            raise InputError(f"task {tid}: pretrain_corpus.SUBTASKS has {len(SUBTASKS[tid])} "
                             f"sub-tasks but the experts run {NUM_STAGES[tid]} stages")
        seg = {"images": [], "state": [], "action": [], "stage": []}
        seg_stage, seg_demo = [], []
        labels = [f"subtask {k}" for k in range(1, len(SUBTASKS[tid]) + 1)]
        spans = [(d, s) for d, stage in enumerate(run.stage)
                 for s in ann_lib.spans_from_sequence(stage, labels)]
        picks = template_choices(cfg.data.corpus_seed, tid, [d for d, _ in spans],
                                 [s.canonical_index for _, s in spans])
        for (d, s), pick in zip(spans, picks):
            sl = slice(s.begin, s.end)
            seg["images"].append(run.images[d][sl])
            seg["state"].append(run.state[d][sl])
            seg["action"].append(run.action[d][sl])
            seg["stage"].append(run.stage[d][sl])
            seg_stage.append(s.canonical_index)
            seg_demo.append(d)
            text = subtask_prompts(SUBTASKS[tid][s.canonical_index - 1])[int(pick)]
            if text not in instructions:
                instructions.append(text)
            rows.append({"task_id": tid, "file_episode": len(seg_stage) - 1,
                         "stage": s.canonical_index, "instruction_id": instructions.index(text),
                         "template": int(pick), "source_demo": d,
                         "init_index": run.init_index[d], "frames": [s.begin, s.end]})
        run_seg = demos_lib.TaskRun(task_id=tid, images=seg["images"], state=seg["state"],
                                    action=seg["action"], stage=seg["stage"],
                                    init_index=[run.init_index[d] for d in seg_demo],
                                    attempted=run.attempted, discarded=run.discarded,
                                    success_sampled=run.success_sampled,
                                    success_libero=float("nan"), n_eval=0, seconds=run.seconds)
        arrays = demos_lib.task_arrays(run_seg)
        arrays["segment_stage"] = np.asarray(seg_stage, np.int32)
        arrays["segment_demo"] = np.asarray(seg_demo, np.int32)
        demos_lib.atomic_savez(os.path.join(corpus_dir, f"task{tid}.npz"), **arrays)
        log(f"[corpus] task {tid}: {len(seg_stage)} single-stage episodes from {len(run.stage)} "
            f"demos ({run.discarded} discarded), {run.seconds:.0f} s")
    meta = {"format": FORMAT, "config_hash": demos_lib.demo_config_hash(cfg),
            "corpus_seed": cfg.data.corpus_seed, "tasks": tasks,
            "instructions": instructions, "episodes": rows,
            "versions": demos_lib.versions()}
    atomic_write_json(os.path.join(corpus_dir, "corpus.json"), meta)
    return {"episodes": len(rows), "instructions": len(instructions)}


def load_corpus(corpus_dir, norm_stats: NormStats | None = None, horizon: int = 16,
                device_put: bool = True) -> Corpus:
    """The corpus as a device Dataset; norm stats computed over it unless given."""
    import json

    corpus_dir = os.fspath(corpus_dir)
    path = os.path.join(corpus_dir, "corpus.json")
    try:
        with open(path) as f:
            meta = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: cannot read corpus index ({e})") from None
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: field 'format' is {meta.get('format')!r}, expected {FORMAT!r} "
                         f"(an older corpus: delete {corpus_dir} to rebuild it)")
    instructions = tuple(meta["instructions"])
    by_task: dict[int, list[dict]] = {}
    for r in meta["episodes"]:
        by_task.setdefault(int(r["task_id"]), []).append(r)
    episodes = []
    for tid in sorted(by_task):
        from stagejax.data.dataset import demo_path, read_task_file

        data = read_task_file(demo_path(corpus_dir, tid))
        starts, lens = data["episode_start"], data["episode_length"]
        for r in by_task[tid]:
            e = int(r["file_episode"])
            s, n = int(starts[e]), int(lens[e])
            if n != r["frames"][1] - r["frames"][0]:
                raise InputError(f"{path}: task {tid} episode {e}: field 'frames' disagrees with "
                                 f"the {n} frames in task{tid}.npz")
            sl = slice(s, s + n)
            one = (ann_lib.StageSpan(1, instructions[r["instruction_id"]], 1, 0, n),)
            episodes.append(Episode(
                images=data["images"][sl], state=data["state"][sl], actions=data["action"][sl],
                stage=np.ones(n, np.int32), phrase_stage=np.ones(n, np.int32),
                progress=ann_lib.progress_targets(one, n), task_id=tid,
                prompt_id=int(r["instruction_id"])))
    if norm_stats is None:
        norm_stats = NormStats.compute(np.concatenate([e.state for e in episodes]),
                                       np.concatenate([e.actions for e in episodes]))
    ds = from_episodes(episodes, norm_stats, horizon=horizon, device_put=device_put)
    return Corpus(ds, norm_stats, instructions, tuple(() for _ in instructions))
