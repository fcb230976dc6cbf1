"""Contract: the source check, step 0 of the direct fine-tune with every interface
(experiment.source_quality, its runner step and report section), and the report's
learning-target line (issue 15: Original's direct mean in 40-90% with no task at 0%)."""

import copy
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax import task_registry
from stagejax.errors import InputError
from stagejax.experiment import artifacts as art
from stagejax.experiment import jobs, report, source_quality
from stagejax.experiment.runner import RunOptions, Runner
from step_fakes import fake_job, skip_steps

from kit import kit_file
from test_report import IFACES, SEEDS, _rows

ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- the mapping

# Each task's first subgoal, from its LIBERO instruction's own order ("turn on the stove and
# put the moka pot on it": the stove; "put the black bowl in the bottom drawer ... and close
# it": the bowl; "put both X and Y": X), as (BDDL predicate, object). Task 8 ("put both moka
# pots") is the study's "left" pot first, checked against LIBERO's init poses below.
FIRST_SUBGOAL = {0: ("In", "alphabet_soup_1"), 1: ("In", "cream_cheese_1"),
                 2: ("Turnon", "flat_stove_1"), 3: ("In", "akita_black_bowl_1"),
                 4: ("On", "porcelain_mug_1"), 5: ("In", "black_book_1"),
                 6: ("On", "porcelain_mug_1"), 7: ("In", "alphabet_soup_1"),
                 8: ("On", "moka_pot_2"), 9: ("In", "white_yellow_mug_1")}


def _bddl_goal(task: dict) -> list[tuple[str, str]]:
    """(predicate, first argument) of each clause of a task's BDDL `:goal`, in order."""
    goal = task["bddl"][task["bddl"].index("(:goal"):].replace("(And", "")
    return [(p, a.split()[0]) for p, a in re.findall(r"\((\w+) ([\w ]+?)\)", goal)]


def test_first_subgoal_terms_are_the_instructions_first_goal_clause():
    ref = kit_file("libero10", "reference.json")
    if ref is None:
        pytest.skip("no LIBERO reference kit")
    tasks = json.loads(ref.read_text())["tasks"]
    for t, expected in FIRST_SUBGOAL.items():
        clauses = _bddl_goal(tasks[t])
        assert source_quality.first_subgoal_terms(task_registry.TASKS[t]) == (
            clauses.index(expected),), t
    # the brief's two examples: task 3's bowl in the drawer is term 1, task 2's stove term 0
    assert source_quality.first_subgoal_terms(task_registry.TASKS[3]) == (1,)
    assert source_quality.first_subgoal_terms(task_registry.TASKS[2]) == (0,)
    # task 8: the first phrase names the left pot, and moka_pot_2 is the left one (-y,
    # as seen from agentview) in LIBERO's init state
    y = {b["body"].removesuffix("_main"): b["pos"][1] for b in tasks[8]["bodies"]
         if b["body"].startswith("moka_pot")}
    assert y["moka_pot_2"] < y["moka_pot_1"]
    assert "left" in task_registry.TASKS[8].subgoal_stages[0].phrase


def test_task_2s_first_subgoal_is_the_papers_first_stage():
    """The paper's Table 1: task 2's stage 1 is "PressButton the stove" (frames 0-105)."""
    tex = kit_file("paper", "stage-interfaces.tex")
    if tex is None:
        pytest.skip("no paper in the reference kit")
    stage1 = re.search(r"Stage & (.+?) & 1 &", tex.read_text()).group(1)
    assert stage1 == "PressButton the stove"
    assert task_registry.TASKS[2].subgoal_stages[0].phrase == stage1


def test_a_first_subgoal_without_a_goal_term_is_an_error():
    spec = task_registry.TASKS[5]
    bare = dataclasses.replace(spec, subgoal=(task_registry.Stage("Hold the book",
                                                                   (("held", "black_book_1"),)),))
    with pytest.raises(ValueError, match="names no goal term"):
        source_quality.first_subgoal_terms(bare)


def test_first_subgoal_done_reads_each_tasks_own_term():
    # task 2's first subgoal is term 0, task 3's term 1 (padded terms are True)
    task_ids = np.array([2, 2, 3, 3])
    ever = np.array([[True, False, True], [False, True, True],
                     [True, False, True], [False, True, True]])
    assert source_quality.first_subgoal_done(task_ids, ever).tolist() == [
        True, False, False, True]
    with pytest.raises(InputError, match="goal_terms_ever"):
        source_quality.first_subgoal_done(task_ids, np.ones((4, 0), bool))


# ----------------------------------------------------------------------------- config, programs


def test_check_is_the_runs_evaluation_with_the_learned_pointer():
    cfg = C.override(C.get_preset("paper"), ["rollout.pointer=oracle", "rollout.max_steps=720"])
    ccfg = source_quality.check_config(cfg)
    assert ccfg.rollout.pointer == "learned"  # the study's pointer, whatever the cells use
    assert ccfg.rollout.max_steps == 720 and ccfg.rollout.tasks == cfg.rollout.tasks
    assert ccfg.rollout.rollout_seed == cfg.rollout.rollout_seed
    assert ccfg.rollout.episodes_per_task == cfg.rollout.source_check_episodes


def test_presets_measure_step_0_in_one_batch_of_the_cells_shape():
    for name in ("smoke", "cpu", "paper"):
        r = C.get_preset(name).rollout
        assert r.source_check_episodes > 0, name  # on in every preset
        assert r.source_check_episodes * len(r.tasks) <= r.n_envs, name  # one batch


def test_programs_are_the_cells_eval_groups_with_the_source_in_them():
    smoke = C.get_preset("smoke")  # seeds 101, 202
    o, t, s = C.INTERFACES
    assert source_quality.check_programs(smoke) == [(o,), (t,), (s,)]
    assert source_quality.check_programs(C.override(smoke, ["rollout.eval_group=seed"])) == [
        (o, t, s)]
    assert source_quality.check_programs(C.override(smoke, ["rollout.eval_group=all"])) == [
        (o, t, s, o, t, s)]  # the cells' nine-member shape (here six), run once
    capped = C.override(smoke, ["rollout.eval_group=all", "train.eval_group_size=3"])
    assert source_quality.check_programs(capped) == [(o, t, s)]
    narrow = dataclasses.replace(smoke, interfaces=(s, o))
    assert source_quality.check_interfaces(narrow) == [o, s]  # the registry's order


def test_a_config_with_the_retired_sub_task_budget_still_loads():
    """Checkpoints of older code carry rollout.source_check_steps (the old check's budget)."""
    d = C.to_dict(C.get_preset("smoke"))
    d["rollout"]["source_check_steps"] = 160
    assert C.from_dict(d) == C.get_preset("smoke")
    d["rollout"]["source_check_stepz"] = 1
    with pytest.raises(C.ConfigError, match="source_check_stepz"):
        C.from_dict(d)


# ----------------------------------------------------------------------------- the file


def _check_cfg():
    return source_quality.check_config(C.override(C.get_preset("cpu"), []))  # tasks 2, 5


def _synthetic():
    """Tasks 2 and 5, five episodes each. Original: whole task in episodes 2/0 and 2/1,
    first subgoal there and in 2/2, 5/0, 5/3; TaskCtx: nothing whole, first subgoal in 5/4;
    Stage-State: whole task in 5/0 and 5/1 (so first subgoal too), first subgoal also 2/4."""
    task_ids = np.repeat([2, 5], 5)

    def flags(pos):
        out = np.zeros(10, bool)
        out[list(pos)] = True
        return out

    o, t, s = C.INTERFACES
    return task_ids, {o: (task_ids, flags([0, 1]), flags([0, 1, 2, 5, 8])),
                      t: (task_ids, flags([]), flags([9])),
                      s: (task_ids, flags([5, 6]), flags([4, 5, 6]))}


NAMES = {2: ("Turnon(flat_stove_1)", "On(moka_pot_1,flat_stove_1_cook_region)"),
         5: ("In(black_book_1,desk_caddy_1_back_contain_region)",)}


def _result():
    return source_quality.result(_check_cfg(), _synthetic()[1], NAMES)


def test_result_counts_per_task_and_in_total():
    res = _result()
    o, t, s = C.INTERFACES
    assert res["format"] == source_quality.FORMAT and res["interfaces"] == [o, t, s]
    assert res["tasks"] == [2, 5] and res["episodes_per_task"] == 5
    assert res["max_steps"] == 520 and res["pointer"] == "learned"
    assert res["first_subgoal"]["2"] == {"phrase": "PressButton the stove", "goal_terms": [0],
                                         "goal_names": ["Turnon(flat_stove_1)"]}
    # hand-counted from _synthetic's docstring
    assert res["results"][o]["per_task"] == {
        "2": {"episodes": 5, "whole_task": 2, "first_subgoal": 3},
        "5": {"episodes": 5, "whole_task": 0, "first_subgoal": 2}}
    assert res["results"][o]["whole_task"] == {"successes": 2, "episodes": 10}
    assert res["results"][o]["first_subgoal"] == {"successes": 5, "episodes": 10}
    assert res["results"][t]["first_subgoal"] == {"successes": 1, "episodes": 10}
    assert res["results"][s]["per_task"]["5"] == {"episodes": 5, "whole_task": 2,
                                                   "first_subgoal": 2}
    assert res["results"][s]["whole_task"]["successes"] == 2
    assert res["results"][s]["first_subgoal"]["successes"] == 3
    assert source_quality.summary_line(o, res["results"][o], "Original") == (
        "Original: whole task 2/10 (20.0%), first subgoal 5/10 (50.0%)")


def test_markdown_step0_table_and_per_task_table():
    md = source_quality.markdown(_result())
    assert "| Interface | Whole task | First subgoal |" in md
    assert "| Original | 2/10 (20.0%) | 5/10 (50.0%) |" in md
    assert "| TaskCtx | 0/10 (0.0%) | 1/10 (10.0%) |" in md
    assert "| Ordinal Stage-State | 2/10 (20.0%) | 3/10 (30.0%) |" in md
    # per task: Original whole, first; TaskCtx whole, first; Stage-State whole, first
    assert "| 2: turn on the stove and put the moka pot on it | 2/5 | 3/5 | 0/5 | 0/5 | 0/5 | 1/5 |" in md
    assert "Turnon(flat_stove_1) (\"PressButton the stove\")" in md
    assert "Per task" not in source_quality.markdown(_result(), per_task=False)


def _write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


@pytest.mark.parametrize("damage, words", [
    (lambda d: "not json{", "not valid JSON"),
    (lambda d: {**d, "format": "stagejax-source-quality/2"}, "field 'format'.*older code"),
    (lambda d: {k: v for k, v in d.items() if k != "results"}, "missing field 'results'"),
    (lambda d: d["results"]["taskctx"].pop("per_task") and d, "results.taskctx.per_task"),
    (lambda d: d["results"]["original"]["per_task"]["5"].update(first_subgoal=9) or d,
     r"results.original.per_task.5.'first_subgoal'.*more than its 5"),
    (lambda d: d["results"]["original"]["whole_task"].update(successes=3) or d,
     "results.original.whole_task.*3/10.*2/10"),
    (lambda d: d["results"]["stage_state"]["per_task"]["2"].update(episodes="5") or d,
     "results.stage_state.per_task.2.episodes.*non-negative integer"),
    (lambda d: {**d, "tasks": [2, 11]}, "field 'tasks'"),
    (lambda d: d["first_subgoal"].pop("5") and d, "first_subgoal.5"),
])
def test_loader_names_the_file_and_the_field(tmp_path, damage, words):
    path = tmp_path / "q" / source_quality.FILE
    assert source_quality.load(path) is None  # absent: no check was run
    _write(path, _result())
    assert source_quality.load(path) == json.loads(json.dumps(_result()))
    _write(path, damage(copy.deepcopy(_result())))
    with pytest.raises(InputError, match=f"{re.escape(str(path))}.*{words}"):
        source_quality.load(path)


def _original_rates(per_task_successes, per_task=10):
    """successes[iface][run]: Original gets per_task_successes[t] of task t in every run."""
    flat = set()
    for t, k in enumerate(per_task_successes):
        flat |= {t * per_task + e for e in range(k)}
    return {i: [flat if i == "original" else set() for _ in SEEDS] for i in IFACES}


def test_report_shows_step_0_from_the_json_alone_without_jax(tmp_path):
    from stagejax.rollout.csv import write_rows

    run = tmp_path / "run"
    for arrangement in ("direct", "continuation"):
        write_rows(run / arrangement / "episodes.csv", _rows(arrangement, _original_rates((5, 5))))
    _write(run / "pretrain" / "quality" / source_quality.FILE, _result())
    code = ("import sys; from stagejax.experiment import report; "
            f"report.build_report({str(run)!r}, resamples=50, plots=False); "
            "assert 'jax' not in sys.modules, 'report imported jax'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    text = (run / "direct" / "report.md").read_text()
    assert "Learning target met" in text
    assert "## Step 0: the source checkpoint" in text
    assert "| Original | 2/10 (20.0%) | 5/10 (50.0%) |" in text and "Per task" in text
    # continuation starts from Original's direct checkpoints, not from the source
    assert "Step 0" not in (run / "continuation" / "report.md").read_text()
    _write(run / "pretrain" / "quality" / source_quality.FILE, {"format": source_quality.FORMAT})
    with pytest.raises(InputError, match="source_quality.json.*missing field"):
        report.build(run / "direct", plots=False)


@pytest.mark.parametrize("counts, met, words", [
    ((5, 5), True, "50.0%"),          # 50%: in range
    ((9, 0), False, "task id(s) 1"),  # 45% but task 1 never succeeds
    ((1, 2), False, "below"),         # 15%
    ((10, 10), False, "above"),       # 100%
])
def test_learning_target_line(counts, met, words):
    res = report.Results(_rows("direct", _original_rates(counts)))
    line = report.learning_target_note(res)
    assert ("Learning target met" in line) == met
    assert words in line


def test_learning_target_per_preset():
    res = report.Results(_rows("direct", _original_rates((3, 4))))  # 35%
    assert "Learning target not met" in report.learning_target_note(res, "paper")
    assert "Learning target met" in report.learning_target_note(res, "cpu")  # >= 20%
    assert report.learning_target_note(res, "smoke") == ""


# ----------------------------------------------------------------------------- the runner


def _key(cfg):
    return Runner(cfg, RunOptions(out=Path("x"))).key("source_quality")


def test_check_key_follows_its_inputs_and_only_them():
    cfg = C.get_preset("smoke")
    base = _key(cfg)
    changed = {  # what the check reads: the source, progress model, demos, evaluation
        "progress model": ["train.progress_steps=5"],
        "source": ["train.pretrain_steps=7"],
        "demos (norm stats, prompts)": ["data.demos_per_task=1"],
        "horizon": ["rollout.max_steps=40"],
        "rollout seed": ["rollout.rollout_seed=1"],
        "episodes": ["rollout.source_check_episodes=1"],
        "pointer threshold": ["rollout.progress_threshold=0.7"],
        "grouped program": ["rollout.eval_group=seed"],
    }
    for what, sets in changed.items():
        assert _key(C.override(cfg, sets)) != base, what
    assert _key(dataclasses.replace(cfg, interfaces=("original", "taskctx"))) != base
    same = {"fine-tune budget": ["train.direct_steps=9"], "batch": ["rollout.n_envs=7"],
            "cells' episodes": ["rollout.episodes_per_task=5"],
            "cells' pointer": ["rollout.pointer=oracle"]}
    for what, sets in same.items():
        assert _key(C.override(cfg, sets)) == base, what


def _fake_steps(monkeypatch, calls):
    """Steps that only record their order (their folders published empty)."""
    skip_steps(monkeypatch, "corpus")
    skip_steps(monkeypatch, "demos", "pretrain", "progress", calls=calls)


def test_check_runs_after_the_progress_model_and_a_new_one_redoes_it(tmp_path, monkeypatch):
    calls, built = [], []

    def fake_check(src, source, progress_ckpt, dest, *, log, devices=None):
        calls.append("check")
        built.append((Path(source).name, Path(progress_ckpt).parts[-2:]))
        (Path(dest) / source_quality.FILE).write_text("{}")

    _fake_steps(monkeypatch, calls)
    monkeypatch.setattr(jobs, "check_source", fake_check)
    cfg = C.get_preset("smoke")
    r = Runner(cfg, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
    folder, _ = r.make("source_quality")
    assert calls == ["demos", "pretrain", "progress", "check"]
    assert built == [("ckpt", ("progress", "ckpt"))]
    assert art.check_complete(folder, r.key("source_quality"), force=False)
    r.make("source_quality")
    assert calls.count("check") == 1  # reused
    other = C.override(cfg, ["train.progress_steps=5"])
    with pytest.raises(C.ConfigError, match="built from a different .*progress"):
        Runner(other, RunOptions(out=tmp_path), stream=open(os.devnull, "w")).make("source_quality")
    retrained = Runner(other, RunOptions(out=tmp_path, force=True), stream=open(os.devnull, "w"))
    retrained.make("source_quality")
    assert calls.count("check") == 2  # another progress model: the check is redone


def test_arrangement_order_puts_the_check_between_progress_and_the_cells(tmp_path, monkeypatch):
    calls = []
    _fake_steps(monkeypatch, calls)
    skip_steps(monkeypatch, "finetune", calls=calls)
    fake_job(monkeypatch, "source_quality", lambda run, call: calls.append("check"))

    def evaluate(run, call):
        calls.append("eval")
        for folder in call.dest.values():
            _write(folder / "summary.json", {"successes": 0, "episodes": 1})

    fake_job(monkeypatch, "eval", evaluate)
    cfg = C.get_preset("smoke")
    devnull = open(os.devnull, "w")
    Runner(cfg, RunOptions(out=tmp_path, report=False), stream=devnull).run_arrangement("direct")
    assert calls[:5] == ["demos", "pretrain", "progress", "check", "finetune"]
    assert calls.count("check") == 1
    calls.clear()  # --only train evaluates nothing, so no check; 0 episodes: none either
    Runner(cfg, RunOptions(out=tmp_path, only="train"), stream=devnull).run_arrangement("direct")
    off = C.override(cfg, ["rollout.source_check_episodes=0"])
    Runner(off, RunOptions(out=tmp_path, report=False), stream=devnull).run_arrangement("direct")
    assert "check" not in calls


# ----------------------------------------------------------------------------- the job


def _records(code, whole, first):
    """Records of tasks 2 and 5, one episode each: `whole` / `first` per episode (task 2's
    first subgoal is term 0, task 5's term 0 too)."""
    from stagejax.rollout.evaluation import EpisodeRecords

    n = len(whole)
    ever = np.ones((n, 3), bool)
    ever[:, 0] = first
    return EpisodeRecords(
        task_id=np.array([2, 5][:n], np.int32), episode=np.zeros(n, np.int32),
        init_state=np.zeros(n, np.int32), success=np.asarray(whole, bool),
        steps=np.full(n, 9, np.int32), final_stage=np.ones(n, np.int32),
        num_stages=np.full(n, 3, np.int32), advance_steps=np.full((n, 5), -1, np.int32),
        progress=np.zeros((n, 2), np.float32), stage=np.ones((n, 2), np.int32), interface=code,
        rollout_seed=7001, goal_terms_ever=ever)


@pytest.mark.parametrize("group", ["cell", "all"])
def test_job_runs_each_program_once_and_logs_a_line_per_interface(tmp_path, monkeypatch, group):
    from stagejax import rollout
    from stagejax.experiment.jobs import source_check
    from stagejax.model.interfaces import interface_code

    cfg = C.override(C.get_preset("cpu"), [f"rollout.eval_group={group}",
                                           "rollout.source_check_episodes=1"])
    calls = []

    def evaluate(scene, agent, ecfg, tasks, episodes, **kw):
        if len(agent.interface) == 1:  # a group of one
            (name,) = agent.interface
            calls.append((name, episodes, ecfg.rollout.pointer))
            return [_records(interface_code(name), [name == "taskctx", False],
                             [True, name == "stage_state"])]
        calls.append((tuple(agent.interface), episodes, ecfg.rollout.pointer))
        # a duplicate member (the second seed's) must not overwrite the first one's records
        return [_records(interface_code(i), [j < 3, False], [j < 3, False])
                for j, i in enumerate(agent.interface)]

    inputs = jobs.EvalInputs(None, None, {"w": np.zeros((1, 2))}, {}, [])  # one checkpoint
    monkeypatch.setattr(rollout, "evaluate", evaluate)
    monkeypatch.setattr(source_check, "cell_inputs", lambda src, ckpts, p: inputs)
    lines = []
    src = jobs.Sources(cfg, tmp_path / "demos")
    monkeypatch.setattr(jobs.Sources, "scene", lambda self: "scene")
    info = source_check.check_source(src, tmp_path / "src", tmp_path / "prog", tmp_path,
                                     log=lines.append)
    res = source_quality.load(tmp_path / source_quality.FILE)
    o, t, s = C.INTERFACES
    if group == "cell":
        assert calls == [(o, 1, "learned"), (t, 1, "learned"), (s, 1, "learned")]
        assert res["results"][t]["whole_task"] == {"successes": 1, "episodes": 2}
        assert res["results"][s]["first_subgoal"] == {"successes": 2, "episodes": 2}
        assert res["results"][o]["per_task"]["5"] == {"episodes": 1, "whole_task": 0,
                                                       "first_subgoal": 0}
    else:  # the cells' one program of 3 seeds x 3 interfaces, run once
        assert calls == [((o, t, s) * 3, 1, "learned")]
        assert [res["results"][i]["whole_task"]["successes"] for i in (o, t, s)] == [1, 1, 1]
    assert info["programs"] == [list(m) for m in source_quality.check_programs(cfg)]
    per_interface = [x for x in lines if x.startswith("[source check]")]
    assert len(per_interface) == 3 and "1/3 step 0, Original: whole task" in per_interface[0]
    assert "| Interface | Whole task | First subgoal |" in lines[-1]
    assert (tmp_path / source_quality.MARKDOWN).read_text() == source_quality.markdown(res)
