"""The pretraining corpus of the source checkpoint: single-stage sub-tasks in the ten scenes.

It plays the role of GR00T's pretraining data. Two corpora (`data.corpus`):

* `disjoint` (default, issue 31): the `corpus_registry` sub-tasks, pick-and-place sub-tasks
  in the LIBERO-10 scenes whose (object, target) pair is in no study sub-task, then the
  retract (`data.corpus_tasks` names which, default all). The source has then never done a
  study sub-task, as GR00T N1.6 had not: direct fine-tuning must "adapt to LIBERO and learn
  the new stage interface at the same time", as in the study.
* `in_domain` (before issue 31): the study's own tasks (`data.tasks`), each demo cut into
  its fine stages, the fixture sub-tasks included.

Either way the experts run full demos from freshly sampled init states (key
`data.corpus_seed`, a stream separate from the fine-tuning demos) with the demos' recorder
and batch shape (one compiled program for both steps), and each fine stage of a successful
demo becomes one episode, which starts where the previous stage left the scene. Prompts are
the corpus's own (`data.corpus_prompts`): never a LIBERO-10 instruction or stage phrase,
with the study's words and token positions covered (`coverage`).

Files in the corpus folder: `task{N}.npz` (the demo-file layout, one episode per segment, plus
`segment_stage` and `segment_demo`; N the sim task id), `corpus.json` (the corpus kind, the
instructions, one row per episode with its task id, name, scene row and stage).
`load_corpus(dir)` returns a `Corpus`: a `Dataset` whose `prompt_id` indexes `instructions`,
every frame at stage 1 of a one-stage episode with its local progress target.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import jax
import numpy as np

from stagejax._host import read_json
from stagejax.data import annotations as ann_lib
from stagejax.data import demos as demos_lib
from stagejax.data.corpus_prompts import (  # noqa: F401 (the prompts' API, re-exported)
    CONTEXT_FORMS, CORPORA, MAX_SHARED_RUN, MAX_WORDS, MIN_COUNT, TASK_TABLE, TEMPLATES,
    corpus_prompts, corpus_task_ids, coverage, coverage_line, episode_prompts,
    longest_shared_run, stage_sentences, study_prompts, study_quotes, subtask_prompts, subtasks,
    template_choices)
from stagejax.data.dataset import (Dataset, Episode, NormStats, atomic_write_data_json, demo_path,
                                   from_episodes, read_task_file)
from stagejax.errors import InputError

# /5: the corpus kind (disjoint sub-tasks by default), formalised prompts and a context clause
# before or after the sentence; /4: recorded in the demos' batch shape (the same episodes, but
# XLA rounds the batched physics by batch width); /3: the study's words in other sentences,
# and context clauses; /2: templated prompts of its own that avoided the study's words; /1
# used the stage phrases
FORMAT = "stagejax-corpus/5"
_STREAM = 0xC0  # folds the corpus key away from the demo stream even if the seeds coincide


def corpus_key(cfg):
    return jax.random.fold_in(jax.random.key(cfg.data.corpus_seed), _STREAM)


def corpus_json_prompts(meta: dict) -> list[str]:
    """One prompt per episode of a corpus.json's contents."""
    return [meta["instructions"][int(r["instruction_id"])] for r in meta["episodes"]]


def recorder_batch(cfg) -> int:
    """The demos' batch width (`demos.batch_size` envs per task, `data.tasks_per_batch` tasks
    side by side): the corpus records in it, so both steps run one compiled program."""
    return demos_lib.batch_size(cfg) * max(1, min(int(cfg.data.tasks_per_batch), len(cfg.data.tasks)))


@dataclass(frozen=True)
class Corpus:
    dataset: Dataset
    norm_stats: NormStats
    instructions: tuple[str, ...]  # prompt_id -> instruction
    phrases: tuple[tuple[str, ...], ...]  # per prompt: () (the instruction is the whole prompt)


def build_corpus(cfg, corpus_dir, tasks=None, log=print, recorder=None) -> dict:
    """Run the experts and write the corpus files into `corpus_dir`. tasks: the task ids to
    record (default the config's corpus, `corpus_task_ids(cfg.data)`)."""
    corpus_dir = os.fspath(corpus_dir)
    os.makedirs(corpus_dir, exist_ok=True)
    tasks = list(corpus_task_ids(cfg.data)) if tasks is None else [int(t) for t in tasks]
    per_stage = cfg.data.pretrain_demos_per_stage
    rec = recorder or demos_lib.Recorder(cfg)
    batch = recorder_batch(cfg)
    instructions: list[str] = []
    rows = []
    # every task shares the one batch; enough rounds for all of them at their share of it
    rounds = cfg.data.max_attempts + -(-len(tasks) * per_stage // batch)
    runs = demos_lib.run_tasks(rec, tasks, per_stage, 0, corpus_key(cfg), libero_eval=False,
                               max_rounds=rounds, log=log, label="corpus", batch=batch)
    for tid, run in zip(tasks, runs):
        spec = TASK_TABLE[tid]
        n_fine = len(subtasks(tid))
        seg = {"images": [], "state": [], "action": [], "stage": []}
        seg_stage, seg_demo = [], []
        labels = [f"subtask {k}" for k in range(1, n_fine + 1)]
        spans = [(d, s) for d, stage in enumerate(run.stage)
                 for s in ann_lib.spans_from_sequence(stage, labels)]
        demos_, stages_ = [d for d, _ in spans], [s.canonical_index for _, s in spans]
        picks = template_choices(cfg.data.corpus_seed, tid, demos_, stages_)
        texts = episode_prompts(cfg.data.corpus_seed, tid, demos_, stages_)
        for (d, s), pick, text in zip(spans, picks, texts):
            sl = slice(s.begin, s.end)
            seg["images"].append(run.images[d][sl])
            seg["state"].append(run.state[d][sl])
            seg["action"].append(run.action[d][sl])
            seg["stage"].append(run.stage[d][sl])
            seg_stage.append(s.canonical_index)
            seg_demo.append(d)
            if text not in instructions:
                instructions.append(text)
            rows.append({"task_id": tid, "name": spec.name or f"study task {tid}",
                         "layout": spec.layout, "file_episode": len(seg_stage) - 1,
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
        log(f"[corpus] task {tid} ({spec.name or spec.language}): {len(seg_stage)} single-stage "
            f"episodes from {len(run.stage)} demos ({run.discarded} discarded), {run.seconds:.0f} s")
    meta = {"format": FORMAT, "corpus": cfg.data.corpus,
            "config_hash": demos_lib.demo_config_hash(cfg),
            "corpus_seed": cfg.data.corpus_seed, "tasks": tasks,
            "task_names": [TASK_TABLE[t].name or TASK_TABLE[t].language for t in tasks],
            "instructions": instructions, "episodes": rows,
            "versions": demos_lib.versions()}
    atomic_write_data_json(os.path.join(corpus_dir, "corpus.json"), meta)
    return {"episodes": len(rows), "instructions": len(instructions)}


def load_corpus(corpus_dir, norm_stats: NormStats | None = None, horizon: int = 16,
                device_put: bool = True) -> Corpus:
    """The corpus as a device Dataset; norm stats computed over it unless given."""
    corpus_dir = os.fspath(corpus_dir)
    path = os.path.join(corpus_dir, "corpus.json")
    meta = read_json(path, InputError, "the corpus index", kind=dict)
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: field 'format' is {meta.get('format')!r}, expected {FORMAT!r} "
                         f"(an older corpus: delete {corpus_dir} to rebuild it)")
    instructions = tuple(meta["instructions"])
    by_task: dict[int, list[dict]] = {}
    for r in meta["episodes"]:
        by_task.setdefault(int(r["task_id"]), []).append(r)
    episodes = []
    for tid in sorted(by_task):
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
