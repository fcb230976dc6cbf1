"""Contract: rollout.csv (the study's episode CSV columns, atomic writes, strict reading)."""

import json

import numpy as np
import pytest

from stagejax.config import get_preset
from stagejax.errors import InputError
from stagejax.rollout import csv as ecsv
from stagejax.rollout.evaluation import EpisodeRecords

STUDY_COLUMNS = ["arrangement", "interface", "run", "train_seed", "task_id", "task", "episode",
                 "init_state", "success", "steps", "final_stage", "K", "advance_steps",
                 "rollout_seed", "goal_terms", "failed_terms", "pointer"]
SOUP = "In(alphabet_soup_1,basket_1_contain_region)"  # LIBERO's BDDL goal of task 0
SAUCE = "In(tomato_sauce_1,basket_1_contain_region)"


def _records():
    return EpisodeRecords(
        task_id=np.array([0, 0, 9], np.int32), episode=np.array([0, 51, 3], np.int32),
        init_state=np.array([0, 1, 3], np.int32), success=np.array([True, False, True]),
        steps=np.array([212, 520, 77], np.int32), final_stage=np.array([3, 1, 6], np.int32),
        num_stages=np.array([5, 5, 6], np.int32),
        advance_steps=np.array([[16, 88, -1, -1, -1], [-1] * 5, [16, 32, 48, 56, 72]], np.int32),
        progress=np.zeros((3, 65), np.float32), stage=np.ones((3, 65), np.int32),
        interface=2, rollout_seed=7001,
        # task 0: both terms (success); the sauce missing; task 9: both (the pad stays True)
        goal_terms=np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], bool))


def test_rows_have_the_studys_columns_in_order(tmp_path):
    names = [f"instruction {t}" for t in range(10)]
    rows = ecsv.records_to_rows(_records(), arrangement="direct", run=2, train_seed=202,
                                task_names=names)
    path = ecsv.write_rows(tmp_path / "eval" / "episodes.csv", rows)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(STUDY_COLUMNS)
    assert lines[1] == (f'direct,stage_state,2,202,0,instruction 0,0,0,1,212,3,5,16;88,7001,'
                        f'"{SOUP}=1;{SAUCE}=1",,learned')
    assert lines[2] == (f'direct,stage_state,2,202,0,instruction 0,51,1,0,520,1,5,,7001,'
                        f'"{SOUP}=1;{SAUCE}=0","{SAUCE}",learned')
    assert lines[3].endswith(',9,instruction 9,3,3,1,77,6,6,16;32;48;56;72,7001,'
                             '"In(white_yellow_mug_1,microwave_1_heating_region)=1;'
                             'Close(microwave_1)=1",,learned')
    assert [p.name for p in path.parent.iterdir()] == ["episodes.csv"]  # no temp files left
    back = ecsv.read_rows(path)
    assert back[0]["advance_steps"] == [16, 88] and back[1]["advance_steps"] == []
    assert back[2]["K"] == 6 and back[2]["success"] == 1 and back[0]["interface"] == "stage_state"
    assert back[1]["goal_terms"] == {SOUP: 1, SAUCE: 0} and back[1]["failed_terms"] == [SAUCE]
    assert back[0]["failed_terms"] == [] and list(back[0]["goal_terms"]) == [SOUP, SAUCE]


def test_goal_term_names_are_libero_bddl_goals():
    """Every task's names, in order, are the clauses of its BDDL `:goal` (the kit's text)."""
    import re

    from kit import kit_file

    ref = kit_file("libero10", "reference.json")
    if ref is None:
        pytest.skip("no LIBERO reference kit")
    from stagejax.sim.tasks import libero_goal_names

    for t in json.loads(ref.read_text())["tasks"]:
        goal = t["bddl"][t["bddl"].index("(:goal"):]
        clauses = re.findall(r"\((\w+) ([\w ]+?)\)", goal.replace("(And", ""))
        expected = tuple(f"{p}({','.join(a.split())})" for p, a in clauses)
        assert libero_goal_names(t["index"]) == expected, t["index"]


def test_records_without_goal_terms_and_old_csvs_still_read(tmp_path):
    rec = _records()
    bare = EpisodeRecords(**{k: getattr(rec, k) for k in (
        "task_id", "episode", "init_state", "success", "steps", "final_stage", "num_stages",
        "advance_steps", "progress", "stage", "interface", "rollout_seed")})
    assert bare.goal_terms.shape == (3, 0) and bare.select([2]).goal_terms.shape == (1, 0)
    rows = ecsv.records_to_rows(bare, arrangement="direct", run=1, train_seed=1,
                                task_names=["t"] * 10)
    assert {(r["goal_terms"], r["failed_terms"]) for r in rows} == {("", "")}
    back = ecsv.read_rows(ecsv.write_rows(tmp_path / "bare.csv", rows))
    assert back[1]["goal_terms"] == {} and back[1]["failed_terms"] == []
    # A CSV of the 14 columns before goal terms (committed results) reads, terms None.
    old = tmp_path / "old.csv"
    old.write_text(",".join(STUDY_COLUMNS[:14]) + "\n"
                   "direct,original,1,101,0,t,0,0,0,520,1,5,,7001\n")
    (row,) = ecsv.read_rows(old)
    assert row["goal_terms"] is None and row["failed_terms"] is None and row["success"] == 0


def test_goal_terms_that_contradict_success_are_rejected(tmp_path):
    rows = ecsv.records_to_rows(_records(), arrangement="direct", run=1, train_seed=101,
                                task_names=["t"] * 10)
    for change, match in (({"success": 1}, "success 1 but goal_terms"),
                          ({"failed_terms": SOUP}, "failed_terms"),
                          ({"goal_terms": f"{SOUP}=2;{SAUCE}=0"}, "goal_terms must be"),
                          ({"goal_terms": f"{SAUCE}=1;{SAUCE}=0"}, "goal_terms must be")):
        path = ecsv.write_rows(tmp_path / "bad.csv", [rows[0], {**rows[1], **change}])
        with pytest.raises(InputError, match=rf"bad.csv:3: {match}"):
            ecsv.read_rows(path)


def test_task_column_is_libero_language_by_default():
    sim = pytest.importorskip("stagejax.sim")
    if not hasattr(sim, "TASKS"):
        pytest.skip("stagejax.sim.TASKS not built yet")
    rows = ecsv.records_to_rows(_records(), arrangement="direct", run=1, train_seed=101)
    assert rows[0]["task"] == "put both the alphabet soup and the tomato sauce in the basket"
    assert rows[2]["task"] == "put the yellow and white mug in the microwave and close it"


def test_commas_and_quotes_in_text_round_trip(tmp_path):
    rows = ecsv.records_to_rows(_records(), arrangement="direct", run=1, train_seed=101,
                                task_names=['put "a", then b'] * 10)
    back = ecsv.read_rows(ecsv.write_rows(tmp_path / "e.csv", rows))
    assert back[0]["task"] == 'put "a", then b'


def test_bad_rows_and_files_raise_clear_errors(tmp_path):
    rows = ecsv.records_to_rows(_records(), arrangement="direct", run=1, train_seed=101,
                                task_names=["t"] * 10)
    with pytest.raises(InputError, match="missing columns \\['K'\\]"):
        ecsv.format_rows([{k: v for k, v in rows[0].items() if k != "K"}])
    with pytest.raises(InputError, match="unknown columns \\['extra'\\]"):
        ecsv.format_rows([{**rows[0], "extra": 1}])
    path = ecsv.write_rows(tmp_path / "e.csv", rows)
    text = path.read_text().replace(",212,", ",twelve,")
    path.write_text(text)
    with pytest.raises(InputError, match=r"e.csv:2: column 'steps'"):
        ecsv.read_rows(path)
    with pytest.raises(InputError, match="cannot read"):
        ecsv.read_rows(tmp_path / "missing.csv")


def test_provenance_json(tmp_path):
    cfg = get_preset("smoke")
    p = ecsv.write_provenance(tmp_path / "provenance.json", cfg, n_envs=4)
    d = json.loads(p.read_text())
    from stagejax.config import config_hash

    assert d["config_hash"] == config_hash(cfg)
    for key in ("jax", "mujoco", "xla_flags", "platform", "device_kind"):
        assert key in d
    assert d["n_envs"] == 4
