"""The pretraining corpus of the source checkpoint: single-stage sub-tasks in the ten scenes.

It plays the role of GR00T's pretraining data: no LIBERO-10 long-horizon episode is in it.
The experts run full demos from freshly sampled init states (key `data.corpus_seed`, a stream
separate from the fine-tuning demos), and each stage of a successful demo becomes one episode
whose instruction is its own stage phrase, lowercased ("pick up the book"). Each (task, stage)
gets `data.pretrain_demos_per_stage` episodes; the segment starts where the previous stage
left the scene (e.g. "place the book in the back compartment of the caddy" starts holding it).

Files in the corpus folder: `task{N}.npz` (the demo-file layout, one episode per segment, plus
`segment_stage` and `segment_demo`), `corpus.json` (instructions, one row per episode).
`load_corpus(dir)` returns a `Corpus`: a `Dataset` whose `prompt_id` indexes `instructions`,
every frame at stage 1 of a one-stage episode with its local progress target.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import jax
import numpy as np

from stagejax.data import annotations as ann_lib
from stagejax.data import demos as demos_lib
from stagejax.data.dataset import Dataset, Episode, NormStats, atomic_write_json, from_episodes
from stagejax.data.stages import STAGE_PHRASES
from stagejax.errors import InputError

FORMAT = "stagejax-corpus/1"
_STREAM = 0xC0  # folds the corpus key away from the demo stream even if the seeds coincide


def instruction_of(phrase: str) -> str:
    return " ".join(phrase.split()).lower()


def corpus_key(cfg):
    return jax.random.fold_in(jax.random.key(cfg.data.corpus_seed), _STREAM)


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
    tasks = list(range(10)) if tasks is None else [int(t) for t in tasks]
    per_stage = cfg.data.pretrain_demos_per_stage
    rec = recorder or demos_lib.Recorder(cfg)
    instructions: list[str] = []
    rows = []
    per = max(1, int(cfg.data.tasks_per_batch))
    runs = [r for g in range(0, len(tasks), per)
            for r in demos_lib.run_tasks(rec, tasks[g:g + per], per_stage, 0, corpus_key(cfg),
                                         libero_eval=False, max_rounds=cfg.data.max_attempts,
                                         log=log, label="corpus",
                                         # twice the need: a CPU pays for every env it steps
                                         slots_per_task=2 * per_stage)]
    for tid, run in zip(tasks, runs):
        seg = {"images": [], "state": [], "action": [], "stage": []}
        seg_stage, seg_demo = [], []
        for d, stage in enumerate(run.stage):
            for s in ann_lib.spans_from_sequence(stage, STAGE_PHRASES[tid]):
                sl = slice(s.begin, s.end)
                seg["images"].append(run.images[d][sl])
                seg["state"].append(run.state[d][sl])
                seg["action"].append(run.action[d][sl])
                seg["stage"].append(run.stage[d][sl])
                seg_stage.append(s.canonical_index)
                seg_demo.append(d)
                text = instruction_of(s.phrase)
                if text not in instructions:
                    instructions.append(text)
                rows.append({"task_id": tid, "file_episode": len(seg_stage) - 1,
                             "stage": s.canonical_index, "instruction_id": instructions.index(text),
                             "source_demo": d, "init_index": run.init_index[d],
                             "frames": [s.begin, s.end]})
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
        raise InputError(f"{path}: field 'format' is {meta.get('format')!r}, expected {FORMAT!r}")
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
