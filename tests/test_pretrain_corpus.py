"""Contract: the pretraining corpus's prompts are its own (issue 14, item 4), teach the frozen
stub the study's words and positions (issue 24, item 1), and the default corpus has never done
a study sub-task nor near-quotes the study's text (issue 31, items 1 and 2).

The study's source checkpoint (GR00T's pretrained one) never saw the LIBERO-10 instructions
or the stage phrases as training prompts, nor did it do LIBERO-10's sub-tasks. So:

- no disjoint-corpus sub-task's (object kind, target kind) pair is a study pair, the study's
  pairs read off LIBERO's own BDDL goals (the kit's reference.json), and each corpus record's
  expert moves the object its goal names;
- no disjoint-corpus prompt shares more than B = MAX_SHARED_RUN (5) consecutive words with a
  LIBERO-10 instruction, a stage phrase of any annotation set `data.stages` exposes, or a
  TaskCtx prompt built from them, all read as GR00T reads them (lowercased, punctuation
  removed: a formaliser of the test's own, GR00T's regex);
- the in_domain corpus (the study's tasks cut into stages) keeps the earlier rule: no prompt
  equals or contains a study instruction or phrase;
- the prompts reach the model formalised: no "." or "," token, and the context clause sits
  before or after the sentence.

The corpus's whole prompt vocabulary is listed without the sim (`corpus_prompts`); the
episode-level labelling on recorded demos is
`tests/test_demos.py::test_pretrain_corpus_is_single_stage_subtasks`, the experts' success on
the corpus's sub-tasks `benchmarks/experts.py --corpus` (benchmarks/results/corpus_experts.json).
"""

import dataclasses
import json
import re

import numpy as np
import pytest

from kit import kit_file
from stagejax import corpus_registry
from stagejax.config import ModelConfig, get_preset, override
from stagejax.data import corpus_prompts as C
from stagejax.data import pretrain_corpus as P
from stagejax.data import stages
from stagejax.errors import ConfigError
from stagejax.model.interfaces import stage_prompt
from stagejax.model.tokenizer import UNK_ID, Tokenizer, split_words
from step_fakes import step_key

REFERENCE = kit_file("libero10", "reference.json")
B = 5  # the bound the corpus promises (pretrain_corpus.MAX_SHARED_RUN): an object's full name


def _libero() -> list[dict]:
    """LIBERO-10's tasks in benchmark order: the kit's reference (an independent source), else
    the sim's own copy of LIBERO's files."""
    if REFERENCE is not None:
        tasks = json.loads(REFERENCE.read_text())["tasks"]
    else:
        from stagejax.sim.tasks import _LIBERO as tasks
    return sorted(tasks, key=lambda t: t.get("index", 0))


def _libero_instructions() -> tuple[str, ...]:
    return tuple(t["language"] for t in _libero())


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


def _formalize(text: str) -> tuple[str, ...]:
    """GR00T N1.6's formalize_language (lowercase, then `[^\\w\\s]` -> ""), split at whitespace."""
    return tuple(re.sub(r"[^\w\s]", "", text.lower()).split())


def _words(text: str) -> tuple[str, ...]:
    return tuple(split_words(text))


def _contains(seq: tuple, sub: tuple) -> bool:
    return any(seq[i:i + len(sub)] == sub for i in range(len(seq) - len(sub) + 1))


def _study_texts() -> tuple[set, set, set]:
    """(instructions, phrases of every set, TaskCtx prompts of every set)."""
    instructions = _libero_instructions()
    sets = _annotation_sets()
    phrases = {p for table in sets.values() for task in table for p in task}
    taskctx = {stage_prompt(instructions[t], p) for table in sets.values()
               for t, task in enumerate(table) for p in task}
    return set(instructions), phrases, taskctx


def _disjoint_ids():
    return [corpus_registry.task_id(t.name) for t in corpus_registry.CORPUS_TASKS]


def test_every_annotation_set_is_found():
    sets = _annotation_sets()
    assert "STAGE_PHRASES" in sets
    if hasattr(stages, "ANNOTATION_SETS"):
        assert {f"ANNOTATION_SETS[{k!r}]" for k in stages.ANNOTATION_SETS} <= set(sets)


# ----------------------------------------------------------------------------- the pairs


def _kind(name: str) -> str:
    """A LIBERO instance or site name without its instance numbers ("plate_2" -> "plate",
    "basket_1_contain_region" -> "basket_contain_region")."""
    return re.sub(r"_\d+", "", name)


def _bddl_pairs(bddl: str) -> set[tuple[str, str]]:
    """LIBERO's goal clauses as (object kind, target kind), one-argument ones as
    (predicate, target kind)."""
    goal = bddl[bddl.index("(:goal"):]
    out = set()
    for clause in re.findall(r"\((In|On|Open|Close|Turnon|Turnoff) ([^()]*?)\)", goal):
        args = clause[1].split()
        out.add((_kind(args[0]), _kind(args[1])) if len(args) == 2 else (clause[0], _kind(args[0])))
    return out


# The study's pairs as the brief names them, in LIBERO's kinds: an independent statement of
# what _bddl_pairs must read off LIBERO-10's goals.
STUDY_PAIRS = {
    ("alphabet_soup", "basket_contain_region"), ("tomato_sauce", "basket_contain_region"),
    ("cream_cheese", "basket_contain_region"), ("butter", "basket_contain_region"),
    ("moka_pot", "flat_stove_cook_region"), ("akita_black_bowl", "white_cabinet_bottom_region"),
    ("porcelain_mug", "plate"), ("white_yellow_mug", "plate"),
    ("black_book", "desk_caddy_back_contain_region"),
    ("chocolate_pudding", "living_room_table_plate_right_region"),
    ("white_yellow_mug", "microwave_heating_region"),
    ("Turnon", "flat_stove"), ("Close", "white_cabinet_bottom_region"), ("Close", "microwave"),
}


def _corpus_pairs(tasks) -> dict[str, tuple[str, str]]:
    """name -> the (object kind, target kind) of each corpus record, from its goal as LIBERO
    names it (`sim.tasks.libero_goal_name`); a record must have one pick-and-place goal."""
    from stagejax.sim import tasks as sim_tasks

    out = {}
    for task in tasks:
        assert len(task.goal) == 1, task.name
        call = sim_tasks.libero_goal_name(task, task.goal[0])  # "In(ketchup_1,basket_1_...)"
        pred, args = call[:call.index("(")], call[call.index("(") + 1:-1].split(",")
        assert pred in ("In", "On") and len(args) == 2, (task.name, call)
        out[task.name] = (_kind(args[0]), _kind(args[1]))
    return out


def test_no_corpus_subtask_is_a_study_subtask():
    from stagejax.sim import tasks as sim_tasks

    study = set().union(*(_bddl_pairs(t["bddl"]) for t in _libero()))
    assert study == STUDY_PAIRS
    corpus = _corpus_pairs(sim_tasks.CORPUS_TASKS)
    assert len(corpus) >= 8
    assert {n: p for n, p in corpus.items() if p in study} == {}
    # the expert carries the object its goal names (so the pair is what the source does)
    for task in sim_tasks.CORPUS_TASKS:
        moved = [o for st in task.spec.plan for o in st.objects[:1]]
        assert moved == [task.objects[task.slots.index(task.goal[0][1])]], task.name
        assert [s.does.kind for s in task.spec.fine_stages][0::2] == ["grasp", "rest"]
    # the registry's own reading of the pairs agrees (what benchmarks/experts.py reports)
    assert not set().union(*map(corpus_registry.goal_pairs, corpus_registry.CORPUS_TASKS)) \
        & corpus_registry.STUDY_PAIRS
    # every scene holds a corpus sub-task (scene 8's goes to a table region of our own)
    assert {t.layout for t in sim_tasks.CORPUS_TASKS} == set(range(10))


def test_the_pair_check_can_fail():
    from stagejax.sim import tasks as sim_tasks
    from stagejax.task_registry import step

    sauce = corpus_registry._record(
        "sauce", 0, "tomato_sauce_1", "tomato sauce", "put_in", "basket",
        ("In", "tomato_sauce_1", "basket_contain"), step("into_basket", "tomato_sauce_1"))
    pairs = _corpus_pairs([sim_tasks.place_task(sauce, 99)])
    assert pairs == {"sauce": ("tomato_sauce", "basket_contain_region")}
    assert pairs["sauce"] in STUDY_PAIRS
    assert corpus_registry.goal_pairs(sauce) <= corpus_registry.STUDY_PAIRS


# ----------------------------------------------------------------------------- the words


def _longest_run(prompts, quotes) -> tuple[int, str, str]:
    """(length, prompt, quote) of the longest run of consecutive formalised words a prompt
    shares with a quote (the test's own n-gram search)."""
    grams = {}
    for q in quotes:
        w = _formalize(q)
        for n in range(1, len(w) + 1):
            for i in range(len(w) - n + 1):
                grams.setdefault(w[i:i + n], q)
    best = (0, "", "")
    for p in prompts:
        w = _formalize(p)
        for i in range(len(w)):
            n = best[0] + 1
            while i + n <= len(w) and w[i:i + n] in grams:
                best = (n, p, grams[w[i:i + n]])
                n += 1
    return best


def test_no_disjoint_prompt_shares_more_than_B_words_with_the_studys_text():
    instructions, phrases, taskctx = _study_texts()
    corpus = P.corpus_prompts(_disjoint_ids())
    assert len(corpus) >= 1000  # every template, with its context clauses
    n, prompt, quote = _longest_run(corpus, instructions | phrases | taskctx)
    assert P.MAX_SHARED_RUN == B and n <= B, (n, prompt, quote)
    # the module's figure (printed and written by benchmarks/corpus_coverage.py) is the same
    assert P.longest_shared_run(corpus, P.study_quotes())["words"] == n
    # no prompt equals a study prompt either
    forbidden = {_formalize(s) for s in instructions | phrases | taskctx}
    assert [p for p in corpus if _formalize(p) in forbidden] == []


def test_the_word_run_check_can_fail():
    instructions, phrases, taskctx = _study_texts()
    quoting = ["set the book down in the back compartment of the caddy",  # 7 words of task 5
               "the scene has the cream cheese box, the butter. grasp the butter"]
    n, prompt, _ = _longest_run(quoting[:1], phrases)
    assert (n, prompt) == (7, quoting[0])
    # a listing joined by "and" would quote an instruction: "the cream cheese box and the butter"
    assert _longest_run(["the scene has the cream cheese box and the butter"],
                        instructions)[0] == 7
    assert _longest_run(quoting[1:], instructions)[0] == 4  # commas vanish, no "and"
    assert P.longest_shared_run(quoting[:1], phrases)["words"] == 7


def test_in_domain_prompts_are_disjoint_from_the_studys_prompts():
    instructions, phrases, taskctx = _study_texts()
    forbidden = {_formalize(s) for s in instructions | phrases | taskctx}
    corpus = P.corpus_prompts(range(10))
    assert len(corpus) >= 60  # ten kinds of sub-task, several templates each
    assert [p for p in corpus if _formalize(p) in forbidden] == []
    # Stronger than equality: no corpus prompt quotes a stage phrase or an instruction.
    assert _quoting(corpus, (*instructions, *phrases)) == []


def _quoting(prompts, quotes) -> list[tuple[str, str]]:
    """(prompt, quote) for every prompt whose word sequence contains a quote's (each prompt's
    runs of each quote length looked up in a set: the corpus has ~10^4 prompts)."""
    by_len: dict[int, dict[tuple, str]] = {}
    for q in quotes:
        by_len.setdefault(len(_formalize(q)), {})[_formalize(q)] = q
    out = []
    for p in prompts:
        w = _formalize(p)
        out += [(p, table[w[i:i + n]]) for n, table in by_len.items()
                for i in range(len(w) - n + 1) if w[i:i + n] in table]
    return out


def test_the_disjointness_check_can_fail():
    # The same checks flag today's old labels (a stage phrase, lowercased), and a prompt
    # that quotes a phrase or an instruction inside a longer sentence.
    old = stages.STAGE_PHRASES[5][0].lower()
    forbidden = {_formalize(p) for task in stages.STAGE_PHRASES for p in task}
    assert _formalize(old) in forbidden
    inst = _libero_instructions()
    quote = f"first {stages.STAGE_PHRASES[3][2].lower()}. the scene has the cabinet"
    assert _quoting([quote, "grasp the book", f"{inst[8]} now"], [stages.STAGE_PHRASES[3][2],
                                                                   inst[8]]) == [
        (quote, stages.STAGE_PHRASES[3][2]), (f"{inst[8]} now", inst[8])]
    assert _contains(_formalize(quote), _formalize(stages.STAGE_PHRASES[3][2]))


# ----------------------------------------------------------------------------- formalisation


def test_prompts_reach_the_model_as_groot_formalises_them():
    """GR00T N1.6 lowercases and strips punctuation before tokenising: so do the tokenizer and
    the corpus's word counts, for every kind of prompt, and "." is no token any more."""
    tok = Tokenizer.build(P.corpus_prompts())
    assert "." not in tok.words and "," not in tok.words and not tok.legacy
    inst = _libero_instructions()[5]
    taskctx = stage_prompt(inst, "Place the book in the back compartment of the caddy")
    corpus = "the scene has the book, the caddy. Grasp the book!"
    for text in (inst, taskctx, corpus, "PressButton the stove"):
        assert _words(text) == _formalize(text)
        ids = tok.encode(text, 40)
        assert tok.decode(ids) == " ".join(_formalize(text)) and UNK_ID not in ids.tolist()
    assert len(_words(taskctx)) == len(_words(inst)) + 10  # no "." between them
    # a tokenizer saved before formalisation ("." in its words) keeps its own reading
    old = Tokenizer(words=Tokenizer.build().words + (".", ","))
    assert old.legacy and old.words_of("a b. c") == ["a", "b", ".", "c"]


def test_the_context_clause_has_no_position_of_its_own():
    demos = np.repeat(np.arange(60), 3)
    stage = np.tile(np.arange(1, 4), 60)
    t = corpus_registry.task_id("s5_book_in_right_compartment")
    prompts = P.episode_prompts(1, t, demos, stage)
    picks = P.template_choices(1, t, demos, stage)
    where = []
    for p, s, k in zip(prompts, stage, picks):
        sentence = P.stage_sentences(t, int(s))[int(k)]
        where.append("alone" if p == sentence else "first" if p.startswith(sentence + ". ")
                     else "last" if p.endswith(". " + sentence) else "?")
    counts = {w: where.count(w) for w in set(where)}
    assert "?" not in counts and min(counts.get(w, 0) for w in ("alone", "first", "last")) >= 10


# ----------------------------------------------------------------------------- the records


def test_one_subtask_per_expert_stage_naming_the_tasks_objects():
    instructions = _libero_instructions()
    for t in range(10):  # the in_domain corpus: the study's fine stages
        subtasks = P.subtasks(t)
        assert len(subtasks) == stages.NUM_STAGES[t]  # the experts' fine stage count
        assert subtasks[-1].kind == "rest"
        for s in subtasks:
            assert s.kind in C.IN_DOMAIN_TEMPLATES
            for noun in (s.target, s.place):
                # each object / fixture is one the task's own instruction mentions
                head = noun.split()[-1] if noun else ""
                assert head.rstrip("s") in instructions[t] or head == "door", (t, s)
        for k, s in enumerate(subtasks):  # pick / place pairs name the phrase's object
            if s.kind in ("grasp", "put_in", "put_on", "put_right_of"):
                assert s.target.split()[-1] in split_words(stages.STAGE_PHRASES[t][k]), (t, k, s)
    for t in _disjoint_ids():  # the disjoint corpus: grasp X, put X somewhere, rest
        grasp, put, rest = P.subtasks(t)
        assert (grasp.kind, rest.kind) == ("grasp", "rest") and put.kind.startswith("put_")
        assert grasp.target == put.target and put.place
        assert all(s.kind in P.TEMPLATES for s in (grasp, put, rest))


def test_several_distinct_prompts_per_subtask_that_fit_the_model():
    limit = ModelConfig().max_prompt_len
    for t in [*range(10), *_disjoint_ids()]:
        for k in range(1, len(P.subtasks(t)) + 1):
            prompts = P.stage_sentences(t, k)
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
    counts = np.array([len(C.IN_DOMAIN_TEMPLATES[P.subtasks(0)[k - 1].kind]) for k in stage])
    assert np.all((a >= 0) & (a < counts))
    for k in range(1, 6):  # 40 episodes of each sub-task use more than one template
        assert len(set(a[stage == k].tolist())) >= 2
    assert not np.array_equal(a, P.template_choices(2, 0, demos, stage))  # the seed matters
    prompts = P.episode_prompts(1, 0, demos[:5], stage[:5])
    assert all(p in P.corpus_prompts([0]) for p in prompts)
    with pytest.raises(Exception, match="outside 1..5"):
        P.template_choices(1, 0, [0], [6])
    ketchup = corpus_registry.task_id("s0_ketchup_in_basket")
    assert all(p in P.corpus_prompts([ketchup])
               for p in P.episode_prompts(1, ketchup, [0, 0, 0, 1], [1, 2, 3, 1]))


def test_tokenizer_covers_the_corpus_within_the_models_vocabulary():
    # the pretrain path: Tokenizer.build(tuple(corpus.instructions))
    corpus = P.corpus_prompts() + P.corpus_prompts(range(10))
    tok = Tokenizer.build(corpus)
    base = Tokenizer.build()
    assert tok.vocab_size <= ModelConfig().vocab_size
    assert tok.words[:base.vocab_size] == base.words  # fine-tuning ids unchanged
    for p in corpus[::7]:
        assert UNK_ID not in tok.encode(p, ModelConfig().max_prompt_len).tolist()
    # ... and the prompt table the pretrain step builds from it (one row per instruction)
    from stagejax.model.interfaces import PromptTable

    table = PromptTable.build(tok, ModelConfig(), list(corpus[:50]), [()] * 50)
    assert np.asarray(table.task_tokens).shape == (50, ModelConfig().max_prompt_len)
    assert tok.decode(np.asarray(table.task_tokens)[0]) == " ".join(_formalize(corpus[0]))


# ----------------------------------------------------------------------------- the config


def test_the_corpus_is_a_config_field_in_the_corpus_and_pretrain_keys():
    from stagejax.experiment import artifacts as art

    cfg = get_preset("smoke")
    assert cfg.data.corpus == "disjoint" and get_preset("paper").data.corpus_tasks == ()
    old = override(cfg, ["data.corpus=in_domain"])
    assert old.data.corpus == "in_domain"
    assert P.corpus_task_ids(old.data) == tuple(cfg.data.tasks)
    assert all(t >= 10 for t in P.corpus_task_ids(cfg.data))
    for step in ("corpus", "pretrain"):
        assert art.hash_key(step_key(cfg, step)) != art.hash_key(step_key(old, step))
    assert art.formats()["corpus"] == P.FORMAT == "stagejax-corpus/5"
    with pytest.raises(ConfigError, match="data.corpus 'mixed'"):
        override(cfg, ["data.corpus=mixed"])
    with pytest.raises(ConfigError, match="data.corpus_tasks: unknown corpus sub-task"):
        override(cfg, ["data.corpus_tasks=s0_ketchup_in_basket,teleport"])
    one = override(cfg, ["data.corpus_tasks=s0_ketchup_in_basket"])
    assert P.corpus_task_ids(one.data) == (corpus_registry.task_id("s0_ketchup_in_basket"),)


# ----------------------------------------------------------------------------- coverage

MIN_EPISODES = 20  # issue 24: every study word and position in >= 20 corpus episodes


def _study_prompts() -> set[str]:
    """The ten instructions and every TaskCtx / progress prompt of every set."""
    instructions, _, taskctx = _study_texts()
    return instructions | taskctx


def _preset_episode_prompts(preset: str, corpus: str = "disjoint") -> list[str]:
    """One prompt per episode of the corpus `preset` builds: (task, source demo, stage) for
    its corpus tasks, pretrain_demos_per_stage demos each, every fine stage (all demos
    succeed)."""
    cfg = override(get_preset(preset), [f"data.corpus={corpus}"])
    n = cfg.data.pretrain_demos_per_stage
    out, stages_in_all = [], 0
    for t in P.corpus_task_ids(cfg.data):
        k = len(P.subtasks(t))
        stages_in_all += k
        out += P.episode_prompts(cfg.data.corpus_seed, t, np.repeat(np.arange(n), k),
                                 np.tile(np.arange(1, k + 1), n))
    assert len(out) == n * stages_in_all
    return out


def test_paper_corpus_covers_every_study_word_and_position():
    assert get_preset("paper").data.tasks == tuple(range(10))
    study = [_formalize(p) for p in _study_prompts()]
    assert max(len(p) for p in study) == 29  # task 4 + its longest phrase, no "."
    words = {w for p in study for w in p}
    for corpus in ("disjoint", "in_domain"):
        episodes = [_formalize(p) for p in _preset_episode_prompts("paper", corpus)]
        per_word = {w: sum(w in e for e in episodes) for w in words}
        assert {w: c for w, c in per_word.items() if c < MIN_EPISODES} == {}, corpus
        per_pos = {i: sum(len(e) > i for e in episodes) for i in range(max(map(len, study)))}
        assert {i: c for i, c in per_pos.items() if c < MIN_EPISODES} == {}
        assert max(map(len, episodes)) <= ModelConfig().max_prompt_len
        # the figures the pretrain step reports say the same
        cov = P.coverage([" ".join(e) for e in episodes], sorted(_study_prompts()))
        assert cov["words"]["covered"] == cov["words"]["needed"] == len(words)
        assert cov["positions"]["covered"] == cov["positions"]["needed"] == 29
        assert cov["words"]["min"] == min(per_word.values())


def test_coverage_counts_episodes_per_word_and_position_and_names_the_shortfall():
    # by hand: "a" in 3 episodes, "b" in 1, "c" in none; positions 0, 1, 2 reached by 3, 2, 0
    cov = P.coverage(["a b", "a", "x a"], ["a b c"], min_count=2)
    assert cov["episodes"] == 3
    assert cov["words"] == {"needed": 3, "covered": 1, "min": 0, "below": {"b": 1, "c": 0}}
    assert cov["positions"] == {"needed": 3, "covered": 2, "min": 0, "below": {"2": 0}}
    assert "1/3 study words" in P.coverage_line(cov) and "below: b, c" in P.coverage_line(cov)


def test_context_clauses_name_only_what_the_tasks_scene_holds():
    """A clause is a true description: each scene item is one of the scene row's LIBERO
    objects or fixtures (sim.tasks), and every object and fixture of the row can be named."""
    from stagejax.sim.tasks import SCENE_ROWS
    from stagejax.task_registry import SCENES

    function_words = {"the", "with", "its", "and", "of", "on", "two", "back", "door"}
    for row, scene in zip(SCENE_ROWS, SCENES):
        names = [n.lower() for n in (*row.objects, *row.fixtures)]
        for item in scene.items:
            content = [w for w in split_words(item) if w not in function_words]
            assert any(w.rstrip("s") in n or w in n for w in content for n in names), (row.layout, item)
        for n in names:
            assert any(w.rstrip("s") in n for item in scene.items for w in split_words(item)
                       if w not in function_words), (row.layout, n)
    # most prompts of a long enough corpus have a clause, some do not
    prompts = _preset_episode_prompts("paper")
    with_clause = sum(". " in p for p in prompts) / len(prompts)
    assert 0.5 < with_clause < 0.95


def test_pretrain_step_logs_and_writes_the_coverage_of_its_actual_corpus(tmp_path, monkeypatch):
    """train_pretrain reads corpus.json's episodes (not a recomputation) and the run's tasks'
    study prompts; training and saving are stubbed out (their own tests cover them)."""
    from types import SimpleNamespace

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
    monkeypatch.setattr(jobs.training, "_member_result", lambda result, j: result)
    monkeypatch.setattr(jobs.training, "save_checkpoint", lambda *a, **k: {"train_steps": 6})
    logs = []
    (tmp_path / "ckpt").mkdir()
    info = jobs.train_pretrain(jobs.Sources(cfg, tmp_path / "demos"), tmp_path / "corpus",
                               tmp_path / "ckpt", snapshot=None, logs={}, log=logs.append)
    assert info == {"train_steps": 6}
    summary = json.loads((tmp_path / "ckpt" / jobs.PRETRAIN_SUMMARY).read_text())
    cov = summary["corpus_coverage"]
    assert summary["train_steps"] == 6 and cov["episodes"] == 3 and cov["tasks"] == [0, 2]
    assert cov["annotation_sets"] == list(stages.ANNOTATION_SETS)
    # by hand: "moka" in all three episodes, "pressbutton" in two, "soup" (task 0) in none;
    # the study's longest prompt of tasks 0 and 2 is task 0's instruction + "Place the
    # alphabet soup in the basket" (19 words, formalised: no "."); positions 0-3 are in three
    # episodes, 4-18 in the two 23-word ones
    below = cov["words"]["below"]
    assert below["moka"] == 3 and below["pressbutton"] == 2 and below["soup"] == 0
    assert cov["positions"]["needed"] == 19
    assert cov["positions"]["below"] == {str(i): 3 if i < 4 else 2 for i in range(19)}
    assert cov["min_count"] == 20 and cov["words"]["covered"] == 0
    assert any(line.startswith("[pretrain] corpus coverage: 0/") for line in logs)


def test_the_cpu_and_smoke_corpora_are_subsets_of_the_registry():
    for preset in ("cpu", "smoke"):
        cfg = get_preset(preset)
        names = cfg.data.corpus_tasks
        assert names and set(names) <= set(corpus_registry.names()), preset
        assert len(P.corpus_task_ids(cfg.data)) == len(names)
    dataclasses.replace(get_preset("cpu").data)  # valid as it stands
