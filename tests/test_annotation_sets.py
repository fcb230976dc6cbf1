"""Contract: named annotation sets (data.stages.ANNOTATION_SETS) — by default a set that meets
both of the paper's granularity facts (Table 1's task 2, K_max = 6), the all-subgoal grouping
and the experts' fine split by name; what each set writes and what the dataset reads."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from stagejax import config as C
from stagejax.data import annotations as A
from stagejax.data import stages as S
from stagejax.errors import AnnotationError, ConfigError

from kit import kit_file
from test_annotations import LIBERO10

PAPER = kit_file("paper", "stage-interfaces.tex")
# The study's Table 1 (task 2), verbatim, spelling included.
TABLE1_PHRASES = ("PressButton the stove", "Place the moka pot on the stove", "Retract arms")
TABLE1_FRAMES = ((0, 105), (105, 250), (250, 272))


def _table1_from_paper():
    """(phrase, index, frames) rows of the paper's Table 1, read from the paper's source."""
    rows = re.findall(r"^Stage & (.+?) & (\d+) & [\d.]+--[\d.]+ / (\d+)--(\d+)",
                      PAPER.read_text(), flags=re.M)
    return [(p.strip(), int(i), (int(b), int(e))) for p, i, b, e in rows]


PAPER_K_MAX = 6  # "for LIBERO-10, K_max = 6" (paper, Sec. Stage-State)


def _k_max_from_paper() -> int:
    found = re.findall(r"for LIBERO-10, \$K_\{\\max\}=(\d+)\$", PAPER.read_text())
    assert len(found) == 1, found
    return int(found[0])


@pytest.mark.parametrize("name", ["study", "subgoal"])
def test_task2_phrases_are_the_papers_table1(name):
    phrases = S.annotation_set(name).phrases[2]
    assert phrases == TABLE1_PHRASES
    if PAPER is not None:  # the paper's own text, where the shared folder has it
        rows = _table1_from_paper()
        assert [r[0] for r in rows] == list(phrases)
        assert [r[1] for r in rows] == [1, 2, 3]
        assert tuple(r[2] for r in rows) == TABLE1_FRAMES


def test_default_set_meets_both_of_the_papers_granularity_facts():
    """Table 1 (task 2 in three stages) and K_max = max_tau K_tau = 6: the default set meets
    both; each alternative breaks one (which is why neither is the default)."""
    k_max = _k_max_from_paper() if PAPER is not None else PAPER_K_MAX
    assert k_max == PAPER_K_MAX
    default = S.annotation_set(C.DataConfig().annotations)

    def meets(s):
        return (s.phrases[2] == TABLE1_PHRASES, max(s.stages_per_task) == k_max)

    assert meets(default) == (True, True)
    assert meets(S.annotation_set("subgoal")) == (True, False)
    assert meets(S.annotation_set("fine")) == (False, True)
    # K_max is the stage count of the longest task, so a six-stage task exists; none has more
    assert all(1 <= k <= k_max for k in default.stages_per_task)


def test_the_default_set_is_the_studys_and_fine_is_the_experts_split():
    assert C.DataConfig().annotations == S.DEFAULT_ANNOTATION_SET == "study"
    for preset in ("smoke", "cpu", "paper"):
        assert C.get_preset(preset).data.annotations == "study"
    assert set(S.ANNOTATION_SETS) == {"study", "subgoal", "fine"}
    assert S.annotation_set("fine").phrases == S.STAGE_PHRASES
    # today's fine split: task 2 has four stages, the two-object tasks five
    assert S.annotation_set("fine").stages_per_task == (5, 5, 4, 4, 5, 3, 5, 5, 5, 6)
    # one stage per subgoal plus the retract
    assert S.annotation_set("subgoal").stages_per_task == (3, 3, 3, 3, 3, 2, 3, 3, 3, 3)
    # ... but task 9 in its experts' six phases (README: the rule, a reconstruction)
    assert S.STUDY.stages_per_task == (3, 3, 3, 3, 3, 2, 3, 3, 3, 6)
    with pytest.raises(ConfigError, match="study, subgoal, fine"):
        S.annotation_set("coarse")


@pytest.mark.parametrize("name", sorted(S.ANNOTATION_SETS))
def test_every_set_obeys_k_tau_at_most_k_max_for_every_task(name):
    s = S.annotation_set(name)
    assert S.K_MAX == 6  # the study's K_max for LIBERO-10, whatever the set
    assert len(s.phrases) == 10
    for t in range(10):
        assert 1 <= s.num_stages(t) <= 6
        assert s.phrases[t][-1] == "Retract arms"
        assert all(p.strip() for p in s.phrases[t]) and len(set(s.phrases[t])) == len(s.phrases[t])
        # the set's stage of every fine stage: a non-decreasing onto map 1..K_tau
        table = s.fine_to_stage(t)[1:]
        assert table[0] == 1 and table[-1] == s.num_stages(t)
        assert np.all(np.diff(table) >= 0) and np.all(np.diff(table) <= 1)


def test_subgoal_phrases_follow_each_tasks_subgoals():
    sub = S.annotation_set("subgoal")
    # two objects: one "Place" stage each, named as in the instruction
    assert sub.phrases[0] == ("Place the alphabet soup in the basket",
                              "Place the tomato sauce in the basket", "Retract arms")
    assert sub.phrases[9] == ("Place the yellow and white mug in the microwave",
                              "Close the microwave door", "Retract arms")
    # fine stages each subgoal stage covers (by hand, from the experts' phase plans)
    assert [sub.fine_to_stage(0)[f] for f in range(1, 6)] == [1, 1, 2, 2, 3]
    assert [sub.fine_to_stage(2)[f] for f in range(1, 5)] == [1, 2, 2, 3]
    assert [sub.fine_to_stage(3)[f] for f in range(1, 5)] == [1, 1, 2, 3]
    assert [sub.fine_to_stage(5)[f] for f in range(1, 4)] == [1, 1, 2]
    assert [sub.fine_to_stage(9)[f] for f in range(1, 7)] == [1, 1, 1, 2, 2, 3]


def test_study_is_subgoal_but_for_the_six_phase_microwave_task():
    sub = S.annotation_set("subgoal")
    for t in range(9):
        assert S.STUDY.phrases[t] == sub.phrases[t] and S.STUDY.groups[t] == sub.groups[t], t
    # task 9: the mug's pick, its place, the withdrawal, behind the door, the push, the retract
    assert S.STUDY.phrases[9] == ("Pick up the yellow and white mug",
                                  "Place the mug in the microwave",
                                  "Withdraw the gripper from the microwave",
                                  "Move behind the microwave door",
                                  "Push the microwave door closed", "Retract arms")
    assert [S.STUDY.fine_to_stage(9)[f] for f in range(1, 7)] == [1, 2, 3, 4, 5, 6]


def _reference_progress(spans, length):
    """p_t = clip((t - b_k) / (e_k - b_k), 0, 1), float64, from hand-written spans."""
    p = np.full(length, np.nan)
    for b, e in spans:
        for t in range(b, e):
            p[t] = min(max((t - b) / (e - b), 0.0), 1.0)
    return p


def test_table1_demo_under_both_sets():
    """Task 2 with Table 1's boundaries (272 frames at 10 fps); the pick/place split at 180 is
    ours (the study does not annotate it)."""
    fine = np.repeat([1, 2, 3, 4], [105, 75, 70, 22])
    inputs = {2: (LIBERO10[2], [fine])}
    study = A.build_set(inputs, "study", fps=10).task(2)
    assert study.phrases == TABLE1_PHRASES
    d = study.demo(0)
    assert tuple((s.begin, s.end) for s in d.stages) == TABLE1_FRAMES
    raw = A.to_dict(A.build_set(inputs, "study", fps=10))
    assert raw["set"] == "study"
    assert [s["seconds"] for s in raw["tasks"][0]["demos"][0]["stages"]] == [
        [0, 10.5], [10.5, 25.0], [25.0, 27.2]]  # the table's times
    fine_ann = A.build_set(inputs, "fine", fps=10).task(2).demo(0)
    assert [(s.begin, s.end) for s in fine_ann.stages] == [(0, 105), (105, 180), (180, 250),
                                                          (250, 272)]
    p_study = A.progress_targets(d.stages, 272)
    np.testing.assert_allclose(p_study, _reference_progress(TABLE1_FRAMES, 272), atol=1e-6)
    assert p_study[180] == pytest.approx(75 / 145)  # mid-"Place": not reset at the pick's end
    p_fine = A.progress_targets(fine_ann.stages, 272)
    assert p_fine[180] == 0.0


@pytest.mark.parametrize("name,spans,canonical", [
    ("study", [(0, 10), (10, 15), (15, 20)], [1, 2, 3]),
    ("subgoal", [(0, 10), (10, 15), (15, 20)], [1, 2, 3]),
    ("fine", [(0, 4), (4, 10), (10, 12), (12, 15), (15, 20)], [1, 2, 3, 4, 5]),
])
def test_hand_made_fine_sequence_gives_each_sets_spans_and_targets(name, spans, canonical):
    fine = np.repeat([1, 2, 3, 4, 5], [4, 6, 2, 3, 5])  # task 0, 20 frames
    ann = A.build_set({0: (LIBERO10[0], [fine])}, name, fps=20)
    assert ann.set_name == name
    d = ann.task(0).demo(0)
    assert [(s.begin, s.end) for s in d.stages] == spans
    assert [s.canonical_index for s in d.stages] == canonical
    assert [s.phrase for s in d.stages] == list(S.annotation_set(name).phrases[0])
    np.testing.assert_allclose(A.progress_targets(d.stages, 20), _reference_progress(spans, 20),
                               atol=1e-6)


def test_swapped_subgoals_map_to_the_sets_phrase_order():
    # tomato sauce first (fine 3, 4), then the alphabet soup (1, 2), then the retract
    fine = np.repeat([3, 4, 1, 2, 5], [3, 1, 2, 4, 2])
    d = A.build_set({0: (LIBERO10[0], [fine])}, "study").task(0).demo(0)
    assert [(s.index, s.canonical_index, s.begin, s.end) for s in d.stages] == [
        (1, 2, 0, 4), (2, 1, 4, 10), (3, 3, 10, 12)]
    assert d.stages[0].phrase == "Place the tomato sauce in the basket"


def test_fine_indices_out_of_range_are_refused():
    with pytest.raises(AnnotationError, match="1..3"):
        S.STUDY.stage_sequence(5, [1, 2, 4])


def test_set_name_round_trips_and_a_users_file_may_omit_it(tmp_path):
    fine = np.repeat([1, 2, 3], [2, 2, 2])
    ann = A.build_set({5: (LIBERO10[5], [fine])}, "study")
    A.save(tmp_path / "a.json", ann)
    back = A.load(tmp_path / "a.json")
    assert back == ann and back.set_name == "study"
    raw = json.loads((tmp_path / "a.json").read_text())
    del raw["set"]
    (tmp_path / "b.json").write_text(json.dumps(raw))
    assert A.load(tmp_path / "b.json").set_name is None
    raw["set"] = 3
    (tmp_path / "c.json").write_text(json.dumps(raw))
    with pytest.raises(AnnotationError, match="field 'set'"):
        A.load(tmp_path / "c.json")


def test_dataset_progress_and_stage_follow_the_selected_set(tmp_path):
    """The same demo files, annotated by each set: the dataset's stage k and p_t are the set's."""
    from stagejax.data import dataset as D

    fine = np.repeat([1, 2, 3, 4, 5, 6], [3, 4, 2, 2, 3, 2])  # task 9, 16 frames
    n = len(fine)
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "task9.npz", images=rng.integers(0, 256, (n, 2, 4, 4, 3), dtype=np.uint8),
             state=rng.normal(size=(n, 8)).astype(np.float32),
             action=rng.uniform(-1, 1, (n, 7)).astype(np.float32), stage=fine.astype(np.int32),
             episode_start=np.array([0]), episode_length=np.array([n]))
    expected = {  # by hand: subgoal {1,2,3} {4,5} {6}; study and fine one stage each
        "subgoal": [(0, 9), (9, 14), (14, 16)],
        "study": [(0, 3), (3, 7), (7, 9), (9, 11), (11, 14), (14, 16)],
        "fine": [(0, 3), (3, 7), (7, 9), (9, 11), (11, 14), (14, 16)],
    }
    for name, spans in expected.items():
        path = tmp_path / f"ann_{name}.json"
        A.save(path, A.build_set({9: (LIBERO10[9], [fine])}, name))
        ds, _ = D.load_dataset(tmp_path, annotations_path=path, demos_per_task=1, tasks=[9])
        k_ref = np.concatenate([np.full(e - b, j + 1) for j, (b, e) in enumerate(spans)])
        np.testing.assert_array_equal(np.asarray(ds.stage), k_ref)
        np.testing.assert_allclose(np.asarray(ds.progress), _reference_progress(spans, n),
                                   atol=1e-6)
        assert int(np.asarray(ds.stage).max()) == len(spans)


def test_tokenizer_covers_every_sets_phrases_in_a_fixed_order():
    from stagejax.model.tokenizer import UNK_ID, Tokenizer, split_words

    tok = Tokenizer.build()
    assert Tokenizer.build() == tok
    base = tok.words[2:]
    assert list(base) == sorted(base)
    for s in S.ANNOTATION_SETS.values():
        for phrases in s.phrases:
            for p in phrases:
                ids = tok.encode(p, 32)
                assert UNK_ID not in ids.tolist(), p
                assert tok.decode(ids) == " ".join(split_words(p))
    assert "pressbutton" in tok.words  # Table 1's spelling, one word


def test_cli_accepts_a_set_name_a_file_and_names_the_choices(tmp_path):
    from stagejax import run

    parse = run.build_parser().parse_args
    cfg = run.resolve_config(parse(["direct", "--preset", "smoke", "--annotations", "fine"]))
    assert cfg.data.annotations == "fine"
    assert run.default_out(cfg) == Path("runs") / "smoke-fine"
    assert run.default_out(C.get_preset("smoke")) == Path("runs") / "smoke"
    cfg = run.resolve_config(parse(["demos", "--preset", "smoke", "--annotations", "study"]))
    assert cfg.data.annotations == "study"
    f = tmp_path / "mine.json"
    f.write_text("{}")
    assert run.parse_annotations(str(f)) == (None, f)
    assert run.parse_annotations("fine") == ("fine", None)
    with pytest.raises(ConfigError, match=r"'fien'.*study, subgoal, fine.*Did you mean 'fine'"):
        run.parse_annotations("fien")
    with pytest.raises(ConfigError, match="unknown annotation set 'coarse'"):
        run.resolve_config(parse(["direct", "--preset", "smoke", "--set",
                                  "data.annotations=coarse"]))
    assert run.main(["demos", "--preset", "smoke", "--annotations", str(f),
                     "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_annotation_set_enters_the_demos_cache_key():
    from stagejax.data import demos
    from stagejax.experiment.runner import RunOptions, Runner

    cfg = C.get_preset("smoke")
    fine = C.override(cfg, ["data.annotations=fine"])
    assert demos.demo_config_hash(cfg) != demos.demo_config_hash(fine)
    a, b = Runner(cfg, RunOptions(out=Path("x"))), Runner(fine, RunOptions(out=Path("x")))
    assert a.key("demos") != b.key("demos")
    assert a.key("progress") != b.key("progress")


def test_assembled_run_names_its_annotation_set_in_the_report(tmp_path):
    import os

    from stagejax.experiment import report
    from stagejax.experiment.jobs import ANNOTATION_INFO
    from stagejax.experiment.runner import RunOptions, Runner
    from test_runner import _write_cell

    cfg = C.override(C.get_preset("smoke"), ["data.annotations=fine"])
    r = Runner(cfg, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
    for seed in cfg.train.seeds:
        for interface in C.INTERFACES:
            _write_cell(r, "direct", seed, interface, [1, 0])
    csv_path = r.make("assemble", ("direct",))[0] / "episodes.csv"
    info = json.loads((csv_path.parent / ANNOTATION_INFO).read_text())
    assert info["set"] == "fine" and info["file"] is None
    assert info["stages_per_task"]["9"] == 6
    report.build(csv_path.parent, resamples=50, plots=False)
    note = ("Stage annotations: set `fine` (K_tau per task 0:5 1:5 2:4 3:4 4:5 5:3 6:5 7:5 "
            "8:5 9:6; K_max 6).")
    assert note in (csv_path.parent / "table.md").read_text()
    # the header's paragraphs: the preset's note (smoke has no learning target), then the
    # annotations
    head = (csv_path.parent / "report.md").read_text().split("\n\n")[1:3]
    assert head[0].startswith("Preset `smoke`")
    assert head[1] == note
