"""Contract: data.annotations — the study's annotation format, its rules, and p_t."""

import copy
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from stagejax.data import annotations as A
from stagejax.data.stages import STAGE_PHRASES
from stagejax.errors import AnnotationError

# LIBERO-10's instructions (benchmark order), an independent fact from the LIBERO suite.
LIBERO10 = (
    "put both the alphabet soup and the tomato sauce in the basket",
    "put both the cream cheese box and the butter in the basket",
    "turn on the stove and put the moka pot on it",
    "put the black bowl in the bottom drawer of the cabinet and close it",
    "put the white mug on the left plate and put the yellow and white mug on the right plate",
    "pick up the book and place it in the back compartment of the caddy",
    "put the white mug on the plate and put the chocolate pudding to the right of the plate",
    "put both the alphabet soup and the cream cheese box in the basket",
    "put both moka pots on the stove",
    "put the yellow and white mug in the microwave and close it",
)


def valid_dict():
    """Task 2 (3 phrases as in the paper's Table 1, at 10 fps) and task 0 (reordered demo)."""
    return {
        "format": "stagejax-annotations/1", "k_max": 6, "fps": 10,
        "tasks": [
            {"task_id": 2, "task": LIBERO10[2],
             "phrases": [{"index": 1, "phrase": "Press the stove button"},
                         {"index": 2, "phrase": "Place the moka pot on the stove"},
                         {"index": 3, "phrase": "Retract arms"}],
             "demos": [{"demo": 0, "length": 272, "stages": [
                 {"index": 1, "phrase": "Press the stove button", "frames": [0, 105], "seconds": [0, 10.5]},
                 {"index": 2, "phrase": "Place the moka pot on the stove", "frames": [105, 250],
                  "seconds": [10.5, 25.0]},
                 {"index": 3, "phrase": "Retract arms", "frames": [250, 272], "seconds": [25.0, 27.2]}]}]},
            {"task_id": 0, "task": LIBERO10[0],
             "phrases": [{"index": i + 1, "phrase": p} for i, p in enumerate(STAGE_PHRASES[0])],
             "demos": [{"demo": 0, "length": 50, "stages": [
                 {"index": i + 1, "phrase": STAGE_PHRASES[0][c], "frames": [10 * i, 10 * i + 10],
                  "seconds": [i, i + 1]} for i, c in enumerate([2, 3, 0, 1, 4])]}]},
        ]}


def write(tmp_path, d, name="ann.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def test_valid_file_loads_with_canonical_indices(tmp_path):
    ann = A.load(write(tmp_path, valid_dict()))
    t2 = ann.task(2)
    assert t2.phrases[0] == "Press the stove button"
    assert [(s.begin, s.end) for s in t2.demo(0).stages] == [(0, 105), (105, 250), (250, 272)]
    # task 0's demo does the tomato sauce first: ordinal 1 is canonical phrase 3
    s0 = ann.task(0).demo(0).stages
    assert [s.index for s in s0] == [1, 2, 3, 4, 5]
    assert [s.canonical_index for s in s0] == [3, 4, 1, 2, 5]
    assert s0[0].phrase == "Pick up the tomato sauce"


def test_save_load_round_trip_and_atomic(tmp_path):
    seqs = [np.repeat([1, 2, 3], [4, 7, 2]), np.repeat([1, 2, 3], [1, 1, 9])]
    phrases = ("Press the stove button", "Place the moka pot on the stove", "Retract arms")
    ann = A.build({2: (LIBERO10[2], phrases, seqs)}, fps=20)
    path = tmp_path / "sub" / "annotations.json"
    A.save(path, ann)
    assert list((tmp_path / "sub").iterdir()) == [path]  # no temp file left behind
    back = A.load(path)
    assert back == ann
    d = back.task(2).demo(1)
    assert d.length == 11 and [(s.begin, s.end) for s in d.stages] == [(0, 1), (1, 2), (2, 11)]
    raw = json.loads(path.read_text())
    assert raw["tasks"][0]["demos"][0]["stages"][1]["seconds"] == [4 / 20, 11 / 20]


def test_build_rejects_revisited_stage():
    with pytest.raises(AnnotationError, match="revisits"):
        A.build({2: (LIBERO10[2], ("a", "b", "c"), [[1, 1, 2, 1, 3]])})


def test_build_rejects_k_over_kmax():
    phrases = tuple(f"p{i}" for i in range(7))
    with pytest.raises(AnnotationError, match="K_max"):
        A.build({9: (LIBERO10[9], phrases, [list(range(1, 8))])})


def _stage(d, t=0, demo=0, s=0):
    return d["tasks"][t]["demos"][demo]["stages"][s]


# (mutation, substring naming the field, substring naming the location)
BREAKS = {
    "first_stage_not_zero": (lambda d: _stage(d).update(frames=[1, 105], seconds=[0.1, 10.5]),
                             "stages.frames", "demo 0, stages[0]"),
    "gap_between_stages": (lambda d: _stage(d, s=1).update(frames=[106, 250], seconds=[10.6, 25.0]),
                           "stages.frames", "stages[1]"),
    "overlap_between_stages": (lambda d: _stage(d, s=1).update(frames=[100, 250], seconds=[10.0, 25.0]),
                               "stages.frames", "stages[1]"),
    "last_not_length": (lambda d: d["tasks"][0]["demos"][0].update(length=300),
                        "stages.frames", "stages[2]"),
    "empty_stage": (lambda d: (_stage(d, s=1).update(frames=[105, 105], seconds=[10.5, 10.5]),
                               _stage(d, s=2).update(frames=[105, 272], seconds=[10.5, 27.2])),
                    "stages.frames", "stages[1]"),
    "k_over_kmax": (lambda d: d["tasks"][1]["demos"][0]["stages"].extend(
        [{"index": 6, "phrase": "Retract arms", "frames": [50, 51], "seconds": [5, 5.1]},
         {"index": 7, "phrase": "Retract arms", "frames": [51, 52], "seconds": [5.1, 5.2]}]),
        "stages", "task 0, demo 0"),
    "task_phrases_over_kmax": (lambda d: d["tasks"][1]["phrases"].extend(
        [{"index": 6, "phrase": "x"}, {"index": 7, "phrase": "y"}]), "phrases", "task 0"),
    "no_stages": (lambda d: _stage(d) and d["tasks"][0]["demos"][0].update(stages=[]),
                  "stages", "task 2, demo 0"),
    "no_phrases": (lambda d: d["tasks"][0].update(phrases=[]), "phrases", "task 2"),
    "empty_stage_phrase": (lambda d: _stage(d).update(phrase="  "), "stages.phrase", "stages[0]"),
    "empty_task_phrase": (lambda d: d["tasks"][0]["phrases"][0].update(phrase=""),
                          "phrases.phrase", "phrases[0]"),
    "unknown_stage_phrase": (lambda d: _stage(d).update(phrase="Do a dance"), "stages.phrase", "stages[0]"),
    "stage_index_zero_based": (lambda d: [s.update(index=i) for i, s in
                                          enumerate(d["tasks"][0]["demos"][0]["stages"])],
                               "stages.index", "stages[0]"),
    "stage_index_skips": (lambda d: _stage(d, s=2).update(index=4), "stages.index", "stages[2]"),
    "phrase_index_skips": (lambda d: d["tasks"][0]["phrases"][1].update(index=3), "phrases.index", "phrases[1]"),
    "seconds_wrong": (lambda d: _stage(d, s=1).update(seconds=[10.5, 26.0]), "stages.seconds", "stages[1]"),
    "seconds_missing": (lambda d: _stage(d, s=1).pop("seconds"), "stages.seconds", "stages[1]"),
    "frames_missing": (lambda d: _stage(d, s=2).pop("frames"), "stages.frames", "stages[2]"),
    "frames_not_pair": (lambda d: _stage(d).update(frames=[0]), "stages.frames", "stages[0]"),
    "unknown_task_id": (lambda d: d["tasks"][0].update(task_id=10), "task_id", "tasks[0]"),
    "duplicate_task_id": (lambda d: d["tasks"][1].update(task_id=2), "task_id", "tasks[1]"),
    "task_id_string": (lambda d: d["tasks"][0].update(task_id="2"), "task_id", "tasks[0]"),
    "empty_task": (lambda d: d["tasks"][0].update(task=" "), "task", "task 2"),
    "demo_id_repeated": (lambda d: d["tasks"][0]["demos"].append(copy.deepcopy(d["tasks"][0]["demos"][0])),
                         "demo", "demos[1]"),
    "length_missing": (lambda d: d["tasks"][0]["demos"][0].pop("length"), "length", "demo 0"),
    "stages_missing": (lambda d: d["tasks"][1]["demos"][0].pop("stages"), "stages", "task 0, demo 0"),
    "demos_missing": (lambda d: d["tasks"][0].pop("demos"), "demos", "task 2"),
    "wrong_format": (lambda d: d.update(format="other/2"), "format", ""),
    "wrong_kmax": (lambda d: d.update(k_max=5), "k_max", ""),
    "bad_fps": (lambda d: d.update(fps=0), "fps", ""),
    "no_tasks": (lambda d: d.update(tasks=[]), "tasks", ""),
}


@pytest.mark.parametrize("name", sorted(BREAKS))
def test_every_rule_has_a_breaking_file(tmp_path, name):
    mutate, field, where = BREAKS[name]
    d = valid_dict()
    mutate(d)
    path = write(tmp_path, d, f"{name}.json")
    with pytest.raises(AnnotationError) as err:
        A.load(path)
    msg = str(err.value)
    assert str(path) in msg and f"field {field!r}" in msg and where in msg, msg


def test_task_text_must_match_the_task_id(tmp_path):
    d = valid_dict()
    d["tasks"][0]["task"] = LIBERO10[3]
    try:
        from stagejax.sim import TASKS  # noqa: F401
    except Exception:
        pytest.skip("sim package not importable; only the id range is checked")
    with pytest.raises(AnnotationError, match="field 'task'"):
        A.load(write(tmp_path, d))


def test_malformed_json_and_missing_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"format": "stagejax-annotations/1", "tasks": [')
    with pytest.raises(AnnotationError, match="not valid JSON") as e:
        A.load(p)
    assert str(p) in str(e.value)
    with pytest.raises(AnnotationError, match=r"missing \(the annotation file\)"):
        A.load(tmp_path / "nope.json")


@st.composite
def stage_runs(draw):
    k = draw(st.integers(1, 6))
    lens = draw(st.lists(st.integers(1, 40), min_size=k, max_size=k))
    return lens


@settings(max_examples=60, deadline=None)
@given(stage_runs())
def test_progress_matches_the_papers_equation(lens):
    seq = np.repeat(np.arange(1, len(lens) + 1), lens)
    spans = A.spans_from_sequence(seq, [f"p{i}" for i in range(6)])
    length = int(sum(lens))
    p = A.progress_targets(spans, length)
    # independent float64 reference: b_k, e_k from cumulative run lengths
    e = np.cumsum(lens, dtype=np.float64)
    b = e - np.asarray(lens, np.float64)
    ref = np.empty(length)
    for t in range(length):
        k = int(np.searchsorted(e, t, side="right"))  # b_k <= t < e_k
        ref[t] = min(max((t - b[k]) / (e[k] - b[k]), 0.0), 1.0)
    assert p.dtype == np.float32
    np.testing.assert_allclose(p, ref, rtol=0, atol=1e-6)
    k_frames, _ = A.frame_stages(spans, length)
    np.testing.assert_array_equal(k_frames, seq)
    assert p[0] == 0.0 and np.all(p < 1.0) and np.all(p >= 0.0)
