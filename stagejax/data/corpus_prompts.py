"""The pretraining corpus's prompts: what each corpus episode is asked, in words of its own.

The study's source checkpoint (GR00T's) was never trained on the LIBERO-10 instructions or
their stage phrases, so the corpus has its own sentences: each fine stage of a corpus task
says what it does (`task_registry.Stage.does`, a `Subtask`: kind, object, place), and each
kind has several templates that word it. The default `disjoint` corpus (issue 31) holds the
`corpus_registry` sub-tasks, worded by `TEMPLATES`; the `in_domain` corpus (the study's own
demos cut into stages, before issue 31) is worded by `IN_DOMAIN_TEMPLATES` (its fixture
kinds included). Which set words a task follows from the task: the study's ids 0..NUM_TASKS - 1 are the
in_domain corpus's, the corpus records' NUM_TASKS, NUM_TASKS + 1, ...
(`corpus_registry.TASK_TABLE`) the disjoint one's.

The frozen stub stands for a VLM that knows every word at every position, so the templates
use the study's words in other sentences, and most prompts carry a context clause naming
things in the task's scene (`task_registry.SCENES[layout].items`: "the scene has the book,
the caddy with its back compartment"), drawn to lengths up to MAX_WORDS, so that the stub's
position embeddings are trained as far as the longest study prompt. The clause has no
position of its own (issue 31): it comes before or after the sentence at random, or not at
all, and GR00T's formalisation (`stages.formalize_language`) leaves no "." between them.
A listing never joins its last two items with "and" ("the cream cheese box and the butter"
would quote task 1's instruction).

No disjoint prompt shares more than MAX_SHARED_RUN consecutive words (after formalisation)
with any study instruction, stage phrase of any annotation set or TaskCtx / progress prompt
(`longest_shared_run`; tests/test_pretrain_corpus.py). MAX_SHARED_RUN = 5: an object's full
name with its article is up to 5 words ("the yellow and white mug"), so a corpus prompt may
name the study's objects as the study does, and a fragment of a relation ("the white mug on
the", "on the left plate and"), but never a verb or relation with an object and its target
as a stage phrase or instruction says them (the templates before issue 31 shared 9 words:
"the yellow and white mug on the right plate"). Targets are named to keep to it ("the open
bottom drawer of the white cabinet": "in the bottom drawer of the cabinet" is 7 words of
task 3's instruction).

An episode's draws (template, clause or not, before or after, its form, first item and
length) come from its own key, `fold_in(fold_in(fold_in(key(corpus_seed) ^ prompt stream,
task), source demo), stage)`, so the corpus is deterministic and its prompts never depend on
which other tasks were built. `corpus_prompts(task_ids)` lists every prompt the corpus of
those tasks can hold without running the sim; `coverage` counts how the episodes cover the
study's words and token positions (the pretrain step writes it into its summary.json).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from stagejax import corpus_registry, task_registry
from stagejax.config import ModelConfig
from stagejax.data.stages import ANNOTATION_SETS, split_words, stage_prompt
from stagejax.errors import ConfigError, InputError
from stagejax.task_registry import SCENES, Subtask

CORPORA = ("disjoint", "in_domain")  # DataConfig.corpus
_PROMPT_STREAM = 0xC1  # the template draws: a key stream of their own
MAX_SHARED_RUN = 5  # B: consecutive words a disjoint prompt may share with a study prompt

# The disjoint corpus's own sentences for its kinds of sub-task (pick-and-place and the
# retract). They use the study's words ("pick", "place", "retract", "arms", "gripper", ...:
# a real VLM knows them) in other sentences.
TEMPLATES: dict[str, tuple[str, ...]] = {
    "grasp": ("grasp the {target}", "take hold of the {target} with both fingers",
              "pick the {target} up from the table", "reach for the {target} and lift it up",
              "close the gripper around the {target}",
              "keep the gripper closed on the {target} and lift it",
              "turn the gripper towards the {target} and pick it up"),
    "put_in": ("lower the {target} into the {place}", "set the {target} down inside the {place}",
               "carry the {target} over to the {place} and let go of it inside",
               "move the {target} into the {place} and open the gripper",
               "find a place for the {target} inside the {place}",
               "press the {target} down into the {place} and withdraw the gripper",
               "drop the {target} gently into the {place} and leave it behind",
               "carry the {target} over and put it in the {place}"),
    "put_on": ("set the {target} down on the {place}", "rest the {target} on top of the {place}",
               "carry the {target} over to the {place} and set it down there",
               "move the {target} onto the {place} and open the gripper",
               "find a place for the {target} on top of the {place}",
               "press the {target} down gently on the {place} and leave it behind",
               "lower the {target} until it stands on the {place}",
               "lift the {target} over and put it on the {place}"),
    "put_right_of": ("set the {target} down just right of the {place}",
                     "rest the {target} on the table right of the {place}",
                     "carry the {target} past the {place} and put it down on its right side",
                     "find a place for the {target} beside the {place} on its right"),
    "rest": ("retract the arm to its rest pose", "bring the arms back to where they started",
             "withdraw the arm and turn back to the home position",
             "retract and return the arms to their rest pose",
             "move the arm back to where it started", "push the arm back to its rest pose"),
}

# The in_domain corpus's (today's corpus before issue 31, kept as `data.corpus=in_domain`):
# one kind per study fine stage, the fixture sub-tasks' included.
IN_DOMAIN_TEMPLATES: dict[str, tuple[str, ...]] = {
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

# (no form starts with a preposition: "... the yellow and white mug. in the scene: ..." would
# read as "the yellow and white mug in the", 7 words of a stage phrase, once formalised)
CONTEXT_FORMS = ("the scene has {items}", "you can see {items}")
CONTEXT_PROB = 0.75  # share of episodes whose prompt has a context clause
BEFORE_PROB = 0.5  # of those, share with the clause before the sentence
MAX_WORDS = ModelConfig().max_prompt_len  # the encoder refuses longer prompts
TASK_TABLE = corpus_registry.TASK_TABLE  # task id -> record (the sim's default task table)


# ----------------------------------------------------------------------------- which tasks


def corpus_task_ids(data_cfg) -> tuple[int, ...]:
    """The task ids a config's corpus records: the study's `data.tasks` for `in_domain`,
    the named corpus sub-tasks (`data.corpus_tasks`, default all) for `disjoint`."""
    if data_cfg.corpus == "in_domain":
        return tuple(int(t) for t in data_cfg.tasks)
    if data_cfg.corpus != "disjoint":
        raise ConfigError(f"data.corpus={data_cfg.corpus!r}: choose one of {', '.join(CORPORA)}")
    try:
        chosen = corpus_registry.by_name(data_cfg.corpus_tasks)
    except ConfigError as e:
        raise ConfigError(f"data.corpus_tasks: {e}") from None
    return tuple(corpus_registry.task_id(t.name) for t in chosen)


def is_study_task(task_id: int) -> bool:
    return 0 <= int(task_id) < len(task_registry.TASKS)


def subtasks(task_id: int) -> tuple[Subtask, ...]:
    """One Subtask per fine stage of the task (one-based stage k: entry k - 1); InputError
    for a record whose stages do not say what they do (`Stage.does`)."""
    spec = TASK_TABLE[int(task_id)]
    out = tuple(s.does for s in spec.fine_stages)
    if None in out:
        raise InputError(f"task {task_id} ({spec.name or spec.language!r}): fine stage "
                         f"{out.index(None) + 1} has no Stage.does, so no corpus prompt")
    return out


def templates_for(task_id: int) -> dict[str, tuple[str, ...]]:
    return IN_DOMAIN_TEMPLATES if is_study_task(task_id) else TEMPLATES


def scene_items(task_id: int) -> tuple[str, ...]:
    return SCENES[TASK_TABLE[int(task_id)].layout].items


def subtask_prompts(subtask: Subtask, templates=TEMPLATES) -> tuple[str, ...]:
    """Every sentence of one sub-task (a prompt without its context clause)."""
    return tuple(t.format(target=subtask.target, place=subtask.place)
                 for t in templates[subtask.kind])


def stage_sentences(task_id: int, stage: int) -> tuple[str, ...]:
    """The sentences of a task's one-based fine stage, in template order."""
    return subtask_prompts(subtasks(task_id)[int(stage) - 1], templates_for(task_id))


# ----------------------------------------------------------------------------- context


@functools.lru_cache(maxsize=None)  # corpus_prompts measures the same texts many times
def _n_words(text: str) -> int:
    return len(split_words(text))


def _listing(items) -> str:
    """"the a", "the a, the b", ...: never "and" between two items."""
    return ", ".join(f"the {x}" for x in items)


def _join(sentence: str, clause: str, before: bool) -> str:
    return f"{clause}. {sentence}" if before else f"{sentence}. {clause}"


def with_context(sentence: str, items, form: int, start: int, target_len: int,
                 before: bool = False) -> str:
    """`sentence` with a context clause (CONTEXT_FORMS[form]) before or after it, naming
    `items` from `start` on (cyclically), each added while the prompt stays within
    `target_len` words (one that does not fit is skipped); the sentence alone when none fits."""
    chosen: list[str] = []

    def text(names):
        return _join(sentence, CONTEXT_FORMS[form].format(items=_listing(names)), before)

    for j in range(len(items)):
        name = items[(start + j) % len(items)]
        if _n_words(text(chosen + [name])) <= target_len:
            chosen.append(name)
    return text(chosen) if chosen else sentence


def _shortest_with_context(sentence: str, items) -> int:
    """Words of the shortest prompt with a context clause (one item) for this sentence."""
    return min(_n_words(f"{sentence} {form.format(items=_listing([item]))}")
               for form in CONTEXT_FORMS for item in items)


def _prompts_of(sentence: str, items) -> set[str]:
    out = {sentence}
    for form in range(len(CONTEXT_FORMS)):
        for start in range(len(items)):
            for length in range(_n_words(sentence), MAX_WORDS + 1):
                for before in (False, True):
                    out.add(with_context(sentence, items, form, start, length, before))
    return out


def corpus_prompts(task_ids=None) -> tuple[str, ...]:
    """Every prompt the corpus of `task_ids` (default: every disjoint corpus sub-task) can
    hold, sorted, without the sim: each sentence alone and with every context clause
    `episode_prompts` can draw."""
    if task_ids is None:
        task_ids = [corpus_registry.task_id(t.name) for t in corpus_registry.CORPUS_TASKS]
    return tuple(sorted(set().union(*(_task_prompts(int(t)) for t in task_ids))))


@functools.lru_cache(maxsize=None)  # the tests and the benchmark list the same tasks often
def _task_prompts(task_id: int) -> frozenset[str]:
    out = set()
    for k in range(1, len(subtasks(task_id)) + 1):
        for sentence in stage_sentences(task_id, k):
            out |= _prompts_of(sentence, scene_items(task_id))
    return frozenset(out)


# ----------------------------------------------------------------------------- draws


def _draws(corpus_seed: int, task_id: int, demos, stages) -> dict[str, np.ndarray]:
    """Each (source demo, one-based stage) episode's prompt draws, from the episode's own key
    (so they depend on nothing but (seed, task, demo, stage)): `template`, whether it has a
    context clause (`context`), whether before the sentence (`before`), its `form`, first
    scene item (`start`) and the prompt's length as a fraction of the room left (`length`)."""
    task_id = int(task_id)
    kinds = subtasks(task_id)
    stages = np.asarray(stages, np.int32)
    if stages.size and (stages.min() < 1 or stages.max() > len(kinds)):
        raise InputError(f"task {task_id}: corpus stages {sorted(set(stages.tolist()))} outside "
                         f"1..{len(kinds)}")
    templates = templates_for(task_id)
    counts = np.asarray([len(templates[s.kind]) for s in kinds], np.int32)
    if stages.size == 0:
        return {"template": np.zeros(0, np.int32), "context": np.zeros(0, bool),
                "before": np.zeros(0, bool), "form": np.zeros(0, np.int32),
                "start": np.zeros(0, np.int32), "length": np.zeros(0, np.float32)}
    # padded to a power of two: one compile serves every task and most episode counts
    n = stages.size
    size = max(256, 1 << (n - 1).bit_length())

    def pad(x):
        return np.concatenate([np.asarray(x, np.int32), np.ones(size - n, np.int32)])

    out = _draw(int(corpus_seed), task_id, pad(demos), pad(stages), pad(counts[stages - 1]),
                len(scene_items(task_id)))
    return {k: np.asarray(v)[:n] for k, v in out.items()}


@jax.jit
def _draw(corpus_seed, task_id, demos, stages, n_templates, n_items):
    base = jax.random.fold_in(jax.random.key(corpus_seed), _PROMPT_STREAM)
    base = jax.random.fold_in(base, task_id)

    def one(demo, stage, n):
        key = jax.random.fold_in(jax.random.fold_in(base, demo), stage)
        k = jax.random.split(key, 6)
        return {"template": jax.random.randint(k[0], (), 0, n),
                "context": jax.random.bernoulli(k[1], CONTEXT_PROB),
                "form": jax.random.randint(k[2], (), 0, len(CONTEXT_FORMS)),
                "start": jax.random.randint(k[3], (), 0, n_items),
                "length": jax.random.uniform(k[4]),
                "before": jax.random.bernoulli(k[5], BEFORE_PROB)}

    return jax.vmap(one)(demos, stages, n_templates)


def template_choices(corpus_seed: int, task_id: int, demos, stages) -> np.ndarray:
    """Template index of each (source demo, one-based stage) episode of a task."""
    return _draws(corpus_seed, task_id, demos, stages)["template"].astype(np.int32)


def episode_prompts(corpus_seed: int, task_id: int, demos, stages) -> list[str]:
    """The prompt of each (source demo, one-based stage) episode of a task: its sentence and,
    with chance CONTEXT_PROB, a context clause before or after it; the prompt's length is
    then drawn between the shortest such prompt's and MAX_WORDS."""
    d = _draws(corpus_seed, task_id, demos, stages)
    items = scene_items(task_id)
    out = []
    for i, stage in enumerate(np.asarray(stages, np.int32)):
        sentence = stage_sentences(task_id, int(stage))[int(d["template"][i])]
        lo = _shortest_with_context(sentence, items)
        if d["context"][i] and lo <= MAX_WORDS:
            length = lo + int(float(d["length"][i]) * (MAX_WORDS - lo + 1))
            sentence = with_context(sentence, items, int(d["form"][i]), int(d["start"][i]),
                                    min(length, MAX_WORDS), bool(d["before"][i]))
        out.append(sentence)
    return out


# ----------------------------------------------------------------------------- the study's words


def study_prompts(tasks=None, sets=None) -> tuple[str, ...]:
    """The prompts the study's models read for `tasks` (default every study task), under the annotation
    sets named in `sets` (default every set): the instructions, and the TaskCtx / progress
    prompts (instruction + stage phrase)."""
    tasks = range(len(task_registry.TASKS)) if tasks is None else tasks
    sets = list(ANNOTATION_SETS) if sets is None else sets
    languages = [t.language for t in task_registry.TASKS]
    out = {languages[int(t)] for t in tasks}
    for name in sets:
        out |= {stage_prompt(languages[int(t)], p) for t in tasks
                for p in ANNOTATION_SETS[name].phrases[int(t)]}
    return tuple(sorted(out))


def study_quotes() -> tuple[str, ...]:
    """What no disjoint prompt may quote: every instruction, every stage phrase of every
    annotation set, and every TaskCtx / progress prompt built from them (every study task)."""
    phrases = {p for s in ANNOTATION_SETS.values() for task in s.phrases for p in task}
    return tuple(sorted({t.language for t in task_registry.TASKS} | phrases | set(study_prompts())))


def longest_shared_run(prompts, quotes) -> dict:
    """The longest run of consecutive words (after formalisation) that a prompt shares with
    a quote: {"words": its length, "run", "prompt", "quote"} (words 0 when none share any)."""
    grams: dict[tuple, str] = {}
    for q in quotes:
        w = tuple(split_words(q))
        for i in range(len(w)):
            for j in range(i + 1, len(w) + 1):
                grams.setdefault(w[i:j], q)
    best = {"words": 0, "run": "", "prompt": "", "quote": ""}
    for p in prompts:
        w = tuple(split_words(p))
        for i in range(len(w)):
            j = i + best["words"] + 1  # only a longer run than the best so far matters
            while j <= len(w) and w[i:j] in grams:
                best = {"words": j - i, "run": " ".join(w[i:j]), "prompt": p,
                        "quote": grams[w[i:j]]}
                j += 1
    return best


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
