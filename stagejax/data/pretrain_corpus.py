"""The pretraining corpus of the source checkpoint: single-stage sub-tasks in the ten scenes.

It plays the role of GR00T's pretraining data: no LIBERO-10 long-horizon episode is in it, and
none of the study's prompts either (no prompt equals or quotes one). The experts run full
demos from freshly sampled init states (key `data.corpus_seed`, a stream separate from the
fine-tuning demos), and each stage of a successful demo becomes one episode. The segment
starts where the previous stage left the scene (e.g. setting the book down in the caddy starts
holding it).

Prompts: the corpus has its own sentences, because the study's source checkpoint was never
trained on the LIBERO-10 instructions or on its stage phrases (TaskCtx would otherwise inherit
a grounding of its own text that the study's policy never had). Each expert stage is a
`Subtask` (what it does, to which object or fixture, where); each kind of sub-task has several
`TEMPLATES` that name the same objects in other words ("grasp the book", "lower the book into
the back compartment of the caddy"). But the frozen stub stands for a VLM that knows every
word at every position, so (issue 24) the templates use the study's words in other sentences
("pick the book up from the table", "retract the arm to its rest pose"), and most prompts end
in a context clause naming things in the task's scene (`SCENE_ITEMS`: "... . the scene has the
book, the caddy with its back compartment and the yellow and white mug"), drawn to lengths up
to MAX_WORDS, so that the stub's learned position embeddings are trained as far as the longest
study prompt (30 tokens). `coverage` counts, for every word and token position of the study's
prompts (`study_prompts`), the corpus episodes that have it; the pretrain step logs it and
writes it into its summary.json. With the `paper` preset every one is in >= 20 episodes
(tests/test_pretrain_corpus.py); small presets' corpora are too small for that.
An episode's draws (template, clause or not, its form, first item and length) come from its
own key, `fold_in(fold_in(fold_in(key(corpus_seed) ^ prompt stream, task), source demo),
stage)`, so the corpus is deterministic and its prompts never depend on which other tasks
were built. `corpus_prompts()` lists every prompt the corpus can hold without running the sim.

Files in the corpus folder: `task{N}.npz` (the demo-file layout, one episode per segment, plus
`segment_stage` and `segment_demo`), `corpus.json` (instructions, one row per episode).
`load_corpus(dir)` returns a `Corpus`: a `Dataset` whose `prompt_id` indexes `instructions`,
every frame at stage 1 of a one-stage episode with its local progress target.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import NamedTuple

import jax
import numpy as np

from stagejax._host import NUM_TASKS
from stagejax.data import annotations as ann_lib
from stagejax.data import demos as demos_lib
from stagejax.config import ModelConfig
from stagejax.data.dataset import (Dataset, Episode, NormStats, atomic_write_data_json, demo_path,
                                   from_episodes, read_task_file)
from stagejax.data.stages import ANNOTATION_SETS, NUM_STAGES, split_words, stage_prompt
from stagejax.errors import InputError
from stagejax.sim.tasks import TASKS

# /4: recorded in the demos' batch shape (the same episodes, but XLA rounds the batched
# physics by batch width); /3: the study's words in other sentences, and context clauses;
# /2: templated prompts of its own that avoided the study's words; /1 used the stage phrases
FORMAT = "stagejax-corpus/4"
_STREAM = 0xC0  # folds the corpus key away from the demo stream even if the seeds coincide
_PROMPT_STREAM = 0xC1  # the template draws: a key stream of their own


class Subtask(NamedTuple):
    """What one expert stage does: `kind` (a key of TEMPLATES), the object or fixture acted
    on, and where it goes ("" when the kind needs no place)."""

    kind: str
    target: str = ""
    place: str = ""


# Several ways to ask for each kind of sub-task. They use every word of the study's prompts
# ("pick", "put", "place", "close", "retract", "arms", ...: a real VLM knows them), but in
# other sentences: no template quotes an instruction or a stage phrase of any set
# (tests/test_pretrain_corpus.py checks the disjointness on the tokenized word sequences).
TEMPLATES: dict[str, tuple[str, ...]] = {
    "grasp": ("grasp the {target}", "take hold of the {target} with both fingers",
              "pick the {target} up from the table", "reach for the {target} and lift it up",
              "close the gripper around the {target}",
              "keep the gripper closed on the {target} and lift it"),
    "put_in": ("set the {target} down inside the {place}", "lower the {target} into the {place}",
               "carry the {target} to the {place} and put it down inside",
               "find a place for the {target} inside the {place}",
               "release the {target} in the {place} and withdraw the hand",
               "push the {target} gently into the {place} and leave it behind"),
    "put_on": ("set the {target} down on the {place}", "rest the {target} on top of the {place}",
               "carry the {target} to the {place} and put it down there",
               "find a place for the {target} on the {place}",
               "press the {target} down gently on the {place}",
               "release the {target} on the {place} and leave it behind"),
    "put_right_of": ("set the {target} down to the right of the {place}",
                     "rest the {target} on the table right of the {place}",
                     "carry the {target} past the {place} and put it down on its right side",
                     "find a place for the {target} right of the {place}"),
    "switch_on": ("press the pressbutton on the {target}",
                  "turn the {target} on with its pressbutton",
                  "push the pressbutton to turn the {target} on",
                  "press the button and turn the {target} on"),
    "shut": ("shut the {target}", "slide the {target} in to close it",
             "press the {target} until it is closed"),
    "leave": ("pull the gripper back out of the {target}", "retract the hand out of the {target}",
              "move the hand away from the {target}",
              "withdraw the hand and turn away from the {target}"),
    "behind": ("bring the hand around behind the {target}",
               "move the gripper to the outer side of the {target}",
               "turn the hand and get it behind the open {target}"),
    "swing_shut": ("swing the {target} shut", "push the {target} until it is closed",
                   "swing the {target} around to close it"),
    "rest": ("retract the arm to its rest pose", "bring the arms back to where they started",
             "withdraw the arm and turn back to the home position",
             "retract and return the arms to their rest pose",
             "move the arm back to where it started", "push the arm back to its rest pose"),
}

# What each task's scene holds (sim.tasks.TASKS[t]'s objects and fixtures, in words). An
# episode's prompt may end in a context clause naming some of them: a true description of
# the scene that also lengthens the prompt, so that the frozen stub's learned positions are
# trained as far as the longest study prompt reaches (30 tokens; `coverage`).
SCENE_ITEMS: tuple[tuple[str, ...], ...] = (
    ("alphabet soup", "cream cheese box", "tomato sauce", "ketchup", "orange juice", "milk",
     "butter", "basket"),
    ("alphabet soup", "cream cheese box", "tomato sauce", "ketchup", "orange juice", "milk",
     "butter", "basket"),
    ("frying pan", "moka pot", "stove with its pressbutton", "button on the stove"),
    ("black bowl", "wine bottle", "cabinet", "wine rack"),
    ("white mug", "red coffee mug", "yellow and white mug", "left plate", "right plate"),
    ("book", "yellow and white mug", "caddy with its back compartment"),
    ("white mug", "red coffee mug", "plate", "chocolate pudding"),
    ("alphabet soup", "cream cheese box", "tomato sauce", "ketchup", "basket"),
    ("two moka pots", "stove with its pressbutton", "button on the stove"),
    ("white mug", "yellow and white mug", "microwave"),
)
CONTEXT_FORMS = ("the scene has {items}", "in the scene: {items}")
CONTEXT_PROB = 0.75  # share of episodes whose prompt has a context clause
MAX_WORDS = ModelConfig().max_prompt_len  # the encoder refuses longer prompts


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
    """Every sentence of one sub-task (a prompt without its context clause), in TEMPLATES
    order."""
    return tuple(t.format(target=subtask.target, place=subtask.place)
                 for t in TEMPLATES[subtask.kind])


@functools.lru_cache(maxsize=None)  # corpus_prompts measures the same texts many times
def _n_words(text: str) -> int:
    return len(split_words(text))


def _listing(items) -> str:
    """"the a", "the a and the b", "the a, the b and the c"."""
    named = [f"the {x}" for x in items]
    return named[0] if len(named) == 1 else f"{', '.join(named[:-1])} and {named[-1]}"


def with_context(sentence: str, task_id: int, form: int, start: int, target_len: int) -> str:
    """`sentence`, then ". " and a context clause (CONTEXT_FORMS[form]) naming the task's
    scene items from `start` on (cyclically), each added while the prompt stays within
    `target_len` words (one that does not fit is skipped); the sentence alone when none fits."""
    items = SCENE_ITEMS[int(task_id)]
    chosen: list[str] = []

    def text(names):
        return f"{sentence}. {CONTEXT_FORMS[form].format(items=_listing(names))}"

    for j in range(len(items)):
        name = items[(start + j) % len(items)]
        if _n_words(text(chosen + [name])) <= target_len:
            chosen.append(name)
    return text(chosen) if chosen else sentence


def _shortest_with_context(sentence: str, task_id: int) -> int:
    """Words of the shortest prompt with a context clause (one item) for this sentence."""
    return min(_n_words(f"{sentence}. {form.format(items=_listing([item]))}")
               for form in CONTEXT_FORMS for item in SCENE_ITEMS[task_id])


def _prompts_of(subtask: Subtask, task_id: int) -> set[str]:
    out = set()
    for sentence in subtask_prompts(subtask):
        out.add(sentence)
        for form in range(len(CONTEXT_FORMS)):
            for start in range(len(SCENE_ITEMS[task_id])):
                for length in range(_n_words(sentence), MAX_WORDS + 1):
                    out.add(with_context(sentence, task_id, form, start, length))
    return out


def corpus_prompts(tasks=None) -> tuple[str, ...]:
    """Every prompt the corpus of `tasks` (default all ten) can hold, sorted, without the sim:
    each sentence alone and with every context clause `episode_prompts` can draw."""
    tasks = range(len(SUBTASKS)) if tasks is None else tasks
    return tuple(sorted({p for t in tasks for s in SUBTASKS[int(t)]
                         for p in _prompts_of(s, int(t))}))


def corpus_key(cfg):
    return jax.random.fold_in(jax.random.key(cfg.data.corpus_seed), _STREAM)


def _draws(corpus_seed: int, task_id: int, demos, stages) -> dict[str, np.ndarray]:
    """Each (source demo, one-based stage) episode's prompt draws, from the episode's own key
    (so they depend on nothing but (seed, task, demo, stage)): `template`, whether it has a
    context clause (`context`), its `form`, first scene item (`start`) and the prompt's
    length as a fraction of the room left (`length`, in [0, 1))."""
    task_id = int(task_id)
    subtasks = SUBTASKS[task_id]
    stages = np.asarray(stages, np.int32)
    if stages.size and (stages.min() < 1 or stages.max() > len(subtasks)):
        raise InputError(f"task {task_id}: corpus stages {sorted(set(stages.tolist()))} outside "
                         f"1..{len(subtasks)}")
    counts = np.asarray([len(TEMPLATES[s.kind]) for s in subtasks], np.int32)
    if stages.size == 0:
        return {"template": np.zeros(0, np.int32), "context": np.zeros(0, bool),
                "form": np.zeros(0, np.int32), "start": np.zeros(0, np.int32),
                "length": np.zeros(0, np.float32)}
    # padded to a power of two: one compile serves every task and most episode counts
    n = stages.size
    size = max(256, 1 << (n - 1).bit_length())

    def pad(x):
        return np.concatenate([np.asarray(x, np.int32), np.ones(size - n, np.int32)])

    out = _draw(int(corpus_seed), task_id, pad(demos), pad(stages), pad(counts[stages - 1]),
                len(SCENE_ITEMS[task_id]))
    return {k: np.asarray(v)[:n] for k, v in out.items()}


@jax.jit
def _draw(corpus_seed, task_id, demos, stages, n_templates, n_items):
    base = jax.random.fold_in(jax.random.key(corpus_seed), _PROMPT_STREAM)
    base = jax.random.fold_in(base, task_id)

    def one(demo, stage, n):
        key = jax.random.fold_in(jax.random.fold_in(base, demo), stage)
        k = jax.random.split(key, 5)
        return {"template": jax.random.randint(k[0], (), 0, n),
                "context": jax.random.bernoulli(k[1], CONTEXT_PROB),
                "form": jax.random.randint(k[2], (), 0, len(CONTEXT_FORMS)),
                "start": jax.random.randint(k[3], (), 0, n_items),
                "length": jax.random.uniform(k[4])}

    return jax.vmap(one)(demos, stages, n_templates)


def template_choices(corpus_seed: int, task_id: int, demos, stages) -> np.ndarray:
    """Template index of each (source demo, one-based stage) episode of a task."""
    return _draws(corpus_seed, task_id, demos, stages)["template"].astype(np.int32)


def episode_prompts(corpus_seed: int, task_id: int, demos, stages) -> list[str]:
    """The prompt of each (source demo, one-based stage) episode of a task: its sentence and,
    with chance CONTEXT_PROB, a context clause; the prompt's length is then drawn between
    the shortest such prompt's and MAX_WORDS."""
    d = _draws(corpus_seed, task_id, demos, stages)
    out = []
    for i, stage in enumerate(np.asarray(stages, np.int32)):
        sentence = subtask_prompts(SUBTASKS[int(task_id)][int(stage) - 1])[int(d["template"][i])]
        lo = _shortest_with_context(sentence, int(task_id))
        if d["context"][i] and lo <= MAX_WORDS:
            length = lo + int(float(d["length"][i]) * (MAX_WORDS - lo + 1))
            sentence = with_context(sentence, task_id, int(d["form"][i]), int(d["start"][i]),
                                    min(length, MAX_WORDS))
        out.append(sentence)
    return out


def study_prompts(tasks=None, sets=None) -> tuple[str, ...]:
    """The prompts the study's models read for `tasks` (default all ten), under the annotation
    sets named in `sets` (default every set): the instructions, and the TaskCtx / progress
    prompts (instruction + stage phrase)."""
    tasks = range(len(SUBTASKS)) if tasks is None else tasks
    sets = list(ANNOTATION_SETS) if sets is None else sets
    languages = [t.language for t in TASKS]
    out = {languages[int(t)] for t in tasks}
    for name in sets:
        out |= {stage_prompt(languages[int(t)], p) for t in tasks
                for p in ANNOTATION_SETS[name].phrases[int(t)]}
    return tuple(sorted(out))


MIN_COUNT = 20  # corpus episodes a study word or position needs (issue 24)


def coverage(episode_texts, study, min_count: int = MIN_COUNT) -> dict:
    """How well the corpus's episodes (`episode_texts`: one prompt per episode) cover the
    `study` prompts: for every word and every token position any study prompt uses, the
    number of episodes whose prompt has that word / reaches that position. `words` and
    `positions` each give how many are needed, how many are covered at >= min_count, the
    smallest count and those below min_count (with their counts)."""
    episodes = [split_words(t) for t in episode_texts]
    wanted = sorted({w for p in study for w in split_words(p)})
    longest = max((_n_words(p) for p in study), default=0)
    word_n = {w: 0 for w in wanted}
    for words in episodes:
        for w in set(words) & word_n.keys():
            word_n[w] += 1
    lengths = np.asarray([len(w) for w in episodes], np.int64)
    pos_n = {p: int((lengths > p).sum()) for p in range(longest)}

    def part(counts: dict) -> dict:
        return {"needed": len(counts), "covered": sum(c >= min_count for c in counts.values()),
                "min": min(counts.values(), default=0),
                "below": {str(k): c for k, c in counts.items() if c < min_count}}

    return {"min_count": min_count, "episodes": len(episodes), "study_prompts": len(study),
            "words": part(word_n), "positions": part(pos_n)}


def coverage_line(cov: dict) -> str:
    """One line for the log: words and positions covered at >= min_count."""
    w, p = cov["words"], cov["positions"]
    return (f"{w['covered']}/{w['needed']} study words and {p['covered']}/{p['needed']} "
            f"positions in >= {cov['min_count']} of {cov['episodes']} corpus episodes "
            f"(fewest: {w['min']} for a word, {p['min']} for a position)"
            + (f"; below: {', '.join(w['below'])}" if w["below"] else "")
            + (f"; positions {', '.join(p['below'])}" if p["below"] else ""))


def corpus_json_prompts(meta: dict) -> list[str]:
    """One prompt per episode of a corpus.json's contents."""
    return [meta["instructions"][int(r["instruction_id"])] for r in meta["episodes"]]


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
    atomic_write_data_json(os.path.join(corpus_dir, "corpus.json"), meta)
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
