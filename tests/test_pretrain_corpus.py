"""Contract: data.pretrain_corpus's prompts are its own (issue 14, item 4).

The study's source checkpoint (GR00T's pretrained one) never saw the LIBERO-10 instructions
or the stage phrases as training prompts, so no corpus prompt may equal (as the model reads
it: the tokenizer's word sequence) a LIBERO-10 instruction, a stage phrase of any annotation
set that `data.stages` exposes, or a TaskCtx prompt built from them. The corpus's whole
prompt vocabulary is listed without the sim (`corpus_prompts`); the episode-level labelling
on recorded demos is `tests/test_demos.py::test_pretrain_corpus_is_single_stage_subtasks`.
"""

import json

import numpy as np
import pytest

from kit import kit_file
from stagejax.config import ModelConfig
from stagejax.data import pretrain_corpus as P
from stagejax.data import stages
from stagejax.model.interfaces import stage_prompt
from stagejax.model.tokenizer import UNK_ID, Tokenizer, split_words

REFERENCE = kit_file("libero10", "reference.json")


def _libero_instructions() -> tuple[str, ...]:
    if REFERENCE is not None:  # the independent source: LIBERO's own strings
        tasks = json.loads(REFERENCE.read_text())["tasks"]
        return tuple(t["language"] for t in sorted(tasks, key=lambda t: t["index"]))
    from stagejax.sim.tasks import TASKS

    return tuple(t.language for t in TASKS)


def _is_phrase_table(x) -> bool:
    return (isinstance(x, (tuple, list)) and len(x) == 10 and all(
        isinstance(p, (tuple, list)) and p and all(isinstance(s, str) for s in p) for p in x))


def _annotation_sets() -> dict[str, tuple[tuple[str, ...], ...]]:
    """Every per-task phrase table `data.stages` exposes, found by shape so that a new set
    (or a registry of sets) is covered without editing this test."""
    found = {}
    for name in dir(stages):
        value = getattr(stages, name)
        if _is_phrase_table(value):
            found[name] = tuple(tuple(p) for p in value)
        elif isinstance(value, dict):  # a registry: name -> set (or its phrase table)
            for key, item in value.items():
                table = getattr(item, "phrases", item)
                if _is_phrase_table(table):
                    found[f"{name}[{key!r}]"] = tuple(tuple(p) for p in table)
    return found


def _words(text: str) -> tuple[str, ...]:
    return tuple(split_words(text))


def _contains(seq: tuple, sub: tuple) -> bool:
    return any(seq[i:i + len(sub)] == sub for i in range(len(seq) - len(sub) + 1))


def test_every_annotation_set_is_found():
    sets = _annotation_sets()
    assert "STAGE_PHRASES" in sets
    if hasattr(stages, "ANNOTATION_SETS"):
        assert {f"ANNOTATION_SETS[{k!r}]" for k in stages.ANNOTATION_SETS} <= set(sets)


def test_corpus_prompts_are_disjoint_from_the_studys_prompts():
    instructions = _libero_instructions()
    sets = _annotation_sets()
    phrases = {p for table in sets.values() for task in table for p in task}
    taskctx = {stage_prompt(instructions[t], p) for table in sets.values()
               for t, task in enumerate(table) for p in task}
    forbidden = {_words(s) for s in (*instructions, *phrases, *taskctx)}
    corpus = P.corpus_prompts()
    assert len(corpus) >= 60  # ten kinds of sub-task, several templates each
    clashes = [p for p in corpus if _words(p) in forbidden]
    assert clashes == []
    # Stronger than equality: no corpus prompt quotes a stage phrase or an instruction.
    quoted = [(p, f) for p in corpus for f in (*instructions, *phrases)
              if _contains(_words(p), _words(f))]
    assert quoted == []


def test_the_disjointness_check_can_fail():
    # The same check flags today's old labels (a stage phrase, lowercased).
    old = stages.STAGE_PHRASES[5][0].lower()
    forbidden = {_words(p) for task in stages.STAGE_PHRASES for p in task}
    assert _words(old) in forbidden


def test_one_subtask_per_expert_stage_naming_the_tasks_objects():
    instructions = _libero_instructions()
    assert len(P.SUBTASKS) == 10
    for t, subtasks in enumerate(P.SUBTASKS):
        assert len(subtasks) == stages.NUM_STAGES[t]  # the experts' fine stage count
        assert subtasks[-1].kind == "rest"
        for s in subtasks:
            assert s.kind in P.TEMPLATES
            for noun in (s.target, s.place):
                # each object / fixture is one the task's own instruction mentions
                head = noun.split()[-1] if noun else ""
                assert head.rstrip("s") in instructions[t] or head == "door", (t, s)
    # The fine stage phrases name the same object at the same index (pick / place pairs).
    for t, subtasks in enumerate(P.SUBTASKS):
        for k, s in enumerate(subtasks):
            if s.kind in ("grasp", "put_in", "put_on", "put_right_of"):
                head = s.target.split()[-1]  # "mug" of "yellow and white mug"
                assert head in split_words(stages.STAGE_PHRASES[t][k]), (t, k, s)


def test_several_distinct_prompts_per_subtask_that_fit_the_model():
    limit = ModelConfig().max_prompt_len
    for subtasks in P.SUBTASKS:
        for s in subtasks:
            prompts = P.subtask_prompts(s)
            assert len(set(prompts)) == len(prompts) >= 3
            assert all("{" not in p and len(split_words(p)) <= limit for p in prompts)


def test_template_choice_is_keyed_per_episode_and_varied():
    demos = np.repeat(np.arange(40), 5)
    stage = np.tile(np.arange(1, 6), 40)
    a = P.template_choices(1, 0, demos, stage)
    b = P.template_choices(1, 0, demos[::-1], stage[::-1])[::-1]  # order does not matter
    np.testing.assert_array_equal(a, b)
    # an episode's choice depends only on (seed, task, demo, stage)
    np.testing.assert_array_equal(P.template_choices(1, 0, demos[7:9], stage[7:9]), a[7:9])
    counts = np.array([len(P.TEMPLATES[P.SUBTASKS[0][k - 1].kind]) for k in stage])
    assert np.all((a >= 0) & (a < counts))
    for k in range(1, 6):  # 40 episodes of each sub-task use more than one template
        assert len(set(a[stage == k].tolist())) >= 2
    assert not np.array_equal(a, P.template_choices(2, 0, demos, stage))  # the seed matters
    prompts = P.episode_prompts(1, 0, demos[:5], stage[:5])
    assert all(p in P.corpus_prompts([0]) for p in prompts)
    with pytest.raises(Exception, match="outside 1..5"):
        P.template_choices(1, 0, [0], [6])


def test_tokenizer_covers_the_corpus_within_the_models_vocabulary():
    # the pretrain path: Tokenizer.build(tuple(corpus.instructions))
    corpus = P.corpus_prompts()
    tok = Tokenizer.build(corpus)
    base = Tokenizer.build()
    assert tok.vocab_size <= ModelConfig().vocab_size
    assert tok.words[:base.vocab_size] == base.words  # fine-tuning ids unchanged
    for p in corpus:
        assert UNK_ID not in tok.encode(p, ModelConfig().max_prompt_len).tolist()
    # ... and the prompt table the pretrain step builds from it (one row per instruction)
    from stagejax.model.interfaces import PromptTable

    table = PromptTable.build(tok, ModelConfig(), list(corpus), [()] * len(corpus))
    assert np.asarray(table.task_tokens).shape == (len(corpus), ModelConfig().max_prompt_len)
    assert tok.decode(np.asarray(table.task_tokens)[0]) == " ".join(split_words(corpus[0]))
