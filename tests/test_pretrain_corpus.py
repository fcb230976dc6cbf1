"""Contract: data.pretrain_corpus's prompts are its own (issue 14, item 4), yet teach the
frozen stub every word and position the study's prompts use (issue 24, item 1).

The study's source checkpoint (GR00T's pretrained one) never saw the LIBERO-10 instructions
or the stage phrases as training prompts, so no corpus prompt may equal or contain (as the
model reads it: the tokenizer's word sequence) a LIBERO-10 instruction, a stage phrase of any
annotation set that `data.stages` exposes, or equal a TaskCtx prompt built from them. But a
real VLM knows those words, at any position: in the `paper` preset's corpus every word and
every token position of every study prompt (instructions, TaskCtx / progress prompts of every
set) occurs in at least 20 episodes. The corpus's whole prompt vocabulary is listed without
the sim (`corpus_prompts`); the episode-level labelling on recorded demos is
`tests/test_demos.py::test_pretrain_corpus_is_single_stage_subtasks`.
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
    assert _quoting(corpus, (*instructions, *phrases)) == []


def _quoting(prompts, quotes) -> list[tuple[str, str]]:
    """(prompt, quote) for every prompt whose word sequence contains a quote's (each prompt's
    runs of each quote length looked up in a set: the corpus has ~10^4 prompts)."""
    by_len: dict[int, dict[tuple, str]] = {}
    for q in quotes:
        by_len.setdefault(len(_words(q)), {})[_words(q)] = q
    out = []
    for p in prompts:
        w = _words(p)
        out += [(p, table[w[i:i + n]]) for n, table in by_len.items()
                for i in range(len(w) - n + 1) if w[i:i + n] in table]
    return out


def test_the_disjointness_check_can_fail():
    # The same checks flag today's old labels (a stage phrase, lowercased), and a prompt
    # that quotes a phrase or an instruction inside a longer sentence.
    old = stages.STAGE_PHRASES[5][0].lower()
    forbidden = {_words(p) for task in stages.STAGE_PHRASES for p in task}
    assert _words(old) in forbidden
    inst = _libero_instructions()
    quote = f"first {stages.STAGE_PHRASES[3][2].lower()}. the scene has the cabinet"
    assert _quoting([quote, "grasp the book", f"{inst[8]} now"], [stages.STAGE_PHRASES[3][2],
                                                                   inst[8]]) == [
        (quote, stages.STAGE_PHRASES[3][2]), (f"{inst[8]} now", inst[8])]
    assert _contains(_words(quote), _words(stages.STAGE_PHRASES[3][2]))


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


# ----------------------------------------------------------------------------- coverage

MIN_EPISODES = 20  # issue 24: every study word and position in >= 20 corpus episodes


def _study_prompts() -> set[str]:
    """The ten instructions and every TaskCtx / progress prompt of every set."""
    instructions = _libero_instructions()
    sets = _annotation_sets()
    return set(instructions) | {stage_prompt(instructions[t], p) for table in sets.values()
                                for t, task in enumerate(table) for p in task}


def _preset_episode_prompts(preset: str) -> list[str]:
    """One prompt per episode of the corpus `preset` builds: (task, source demo, stage) for
    its tasks, pretrain_demos_per_stage demos each, every expert stage (all demos succeed)."""
    from stagejax.config import get_preset

    cfg = get_preset(preset)
    n = cfg.data.pretrain_demos_per_stage
    out = []
    for t in cfg.data.tasks:
        demos = np.repeat(np.arange(n), stages.NUM_STAGES[t])
        stage = np.tile(np.arange(1, stages.NUM_STAGES[t] + 1), n)
        out += P.episode_prompts(cfg.data.corpus_seed, t, demos, stage)
    assert len(out) == n * sum(stages.NUM_STAGES[t] for t in cfg.data.tasks)
    return out


def test_paper_corpus_covers_every_study_word_and_position():
    from stagejax.config import get_preset

    assert get_preset("paper").data.tasks == tuple(range(10))
    episodes = [_words(p) for p in _preset_episode_prompts("paper")]
    study = [_words(p) for p in _study_prompts()]
    assert max(len(p) for p in study) == 30  # task 4 + its longest phrase
    words = {w for p in study for w in p}
    per_word = {w: sum(w in e for e in episodes) for w in words}
    assert {w: c for w, c in per_word.items() if c < MIN_EPISODES} == {}
    per_pos = {i: sum(len(e) > i for e in episodes) for i in range(max(map(len, study)))}
    assert {i: c for i, c in per_pos.items() if c < MIN_EPISODES} == {}
    assert max(map(len, episodes)) <= ModelConfig().max_prompt_len
    # the figures the pretrain step reports say the same
    cov = P.coverage([" ".join(e) for e in episodes], sorted(_study_prompts()))
    assert cov["words"]["covered"] == cov["words"]["needed"] == len(words)
    assert cov["positions"]["covered"] == cov["positions"]["needed"] == 30
    assert cov["words"]["min"] == min(per_word.values())


def test_coverage_counts_episodes_per_word_and_position_and_names_the_shortfall():
    # by hand: "a" in 3 episodes, "b" in 1, "c" in none; positions 0, 1, 2 reached by 3, 2, 0
    cov = P.coverage(["a b", "a", "x a"], ["a b c"], min_count=2)
    assert cov["episodes"] == 3
    assert cov["words"] == {"needed": 3, "covered": 1, "min": 0, "below": {"b": 1, "c": 0}}
    assert cov["positions"] == {"needed": 3, "covered": 2, "min": 0, "below": {"2": 0}}
    assert "1/3 study words" in P.coverage_line(cov) and "below: b, c" in P.coverage_line(cov)


def test_context_clauses_name_only_what_the_tasks_scene_holds():
    """A clause is a true description: each scene item is one of the task's LIBERO objects
    or fixtures (sim.tasks), and every object and fixture of the scene can be named."""
    from stagejax.sim.tasks import TASKS

    function_words = {"the", "with", "its", "and", "of", "on", "two", "back"}
    for t, items in enumerate(P.SCENE_ITEMS):
        names = [n.lower() for n in (*TASKS[t].objects, *TASKS[t].fixtures)]
        for item in items:
            content = [w for w in split_words(item) if w not in function_words]
            assert any(w.rstrip("s") in n or w in n for w in content for n in names), (t, item)
        for n in names:
            assert any(w.rstrip("s") in n for item in items for w in split_words(item)
                       if w not in function_words), (t, n)
    # most prompts of a long enough corpus have a clause, some do not
    prompts = _preset_episode_prompts("paper")
    with_clause = sum(". " in p for p in prompts) / len(prompts)
    assert 0.5 < with_clause < 0.95


def test_pretrain_step_logs_and_writes_the_coverage_of_its_actual_corpus(tmp_path, monkeypatch):
    """train_pretrain reads corpus.json's episodes (not a recomputation) and the run's tasks'
    study prompts; training and saving are stubbed out (their own tests cover them)."""
    from types import SimpleNamespace

    from stagejax.config import get_preset
    from stagejax.experiment import jobs
    from stagejax.model import policy, train

    cfg = get_preset("smoke")  # tasks 0 and 2
    instructions = ["grasp the moka pot", "press the pressbutton on the stove. the scene has "
                    "the frying pan, the moka pot and the stove with its pressbutton"]
    rows = [{"task_id": 2, "instruction_id": i} for i in (0, 1, 1)]
    (tmp_path / "corpus").mkdir()
    (tmp_path / "corpus" / "corpus.json").write_text(json.dumps(
        {"instructions": instructions, "episodes": rows}))
    monkeypatch.setattr(P, "load_corpus", lambda *a, **k: SimpleNamespace(
        instructions=tuple(instructions), phrases=((), ()), dataset=None, norm_stats=None))
    monkeypatch.setattr(policy, "init", lambda *a, **k: {})
    monkeypatch.setattr(policy, "trainable_mask", lambda *a, **k: {})
    monkeypatch.setattr(train, "train", lambda *a, **k: "result")
    monkeypatch.setattr(jobs.training, "save_checkpoint", lambda *a, **k: {"train_steps": 6})
    logs = []
    (tmp_path / "ckpt").mkdir()
    info = jobs.train_pretrain(cfg, tmp_path / "corpus", tmp_path / "ckpt", snapshot=None,
                               logs={}, log=logs.append)
    assert info == {"train_steps": 6}
    summary = json.loads((tmp_path / "ckpt" / jobs.PRETRAIN_SUMMARY).read_text())
    cov = summary["corpus_coverage"]
    assert summary["train_steps"] == 6 and cov["episodes"] == 3 and cov["tasks"] == [0, 2]
    assert cov["annotation_sets"] == list(stages.ANNOTATION_SETS)
    # by hand: "moka" in all three episodes, "pressbutton" in two, "soup" (task 0) in none;
    # the study's longest prompt of tasks 0 and 2 is task 0's instruction + "Place the
    # alphabet soup in the basket" (20 words); positions 0-3 are in three episodes, 4-19 in
    # the two 23-word ones
    below = cov["words"]["below"]
    assert below["moka"] == 3 and below["pressbutton"] == 2 and below["soup"] == 0
    assert cov["positions"]["needed"] == 20
    assert cov["positions"]["below"] == {str(i): 3 if i < 4 else 2 for i in range(20)}
    assert cov["min_count"] == 20 and cov["words"]["covered"] == 0
    assert any(line.startswith("[pretrain] corpus coverage: 0/") for line in logs)
