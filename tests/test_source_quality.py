"""Contract: the source checkpoint's own check (experiment.source_quality) and the report's
learning-target line (issue 15: Original's direct mean in 40-90% with no task at 0%)."""

import json

import pytest

from stagejax.errors import InputError
from stagejax.experiment import report, source_quality

from test_report import IFACES, SEEDS, _rows


def test_first_subtask_prompt_is_the_most_frequent_stage_one_instruction():
    meta = {"instructions": ["grasp the book", "take hold of the book", "lower the book",
                             "reach for the soup"],
            "episodes": [
                {"task_id": 5, "stage": 1, "instruction_id": 0},
                {"task_id": 5, "stage": 1, "instruction_id": 1},
                {"task_id": 5, "stage": 1, "instruction_id": 1},
                {"task_id": 5, "stage": 2, "instruction_id": 2},  # not stage 1
                {"task_id": 5, "stage": 2, "instruction_id": 2},
                {"task_id": 0, "stage": 1, "instruction_id": 3},
            ]}
    assert source_quality.first_subtask_prompts(meta, [5, 0]) == {
        5: "take hold of the book", 0: "reach for the soup"}
    # the disjoint corpus has no episode of a study task: a sub-task in its scene, else any
    disjoint = {"instructions": ["grasp the ketchup", "lower the milk", "grasp the milk"],
                "episodes": [{"task_id": 10, "layout": 0, "stage": 1, "instruction_id": 0},
                             {"task_id": 11, "layout": 1, "stage": 1, "instruction_id": 2},
                             {"task_id": 11, "layout": 1, "stage": 2, "instruction_id": 1},
                             {"task_id": 11, "layout": 1, "stage": 2, "instruction_id": 1}]}
    assert source_quality.first_subtask_prompts(disjoint, [0, 1, 3]) == {
        0: "grasp the ketchup", 1: "grasp the milk", 3: "grasp the ketchup"}
    with pytest.raises(InputError, match="task 3"):
        source_quality.first_subtask_prompts({"instructions": [], "episodes": []}, [3])


def test_check_config_uses_the_fine_oracle_and_its_own_budget():
    from stagejax import config as C

    cfg = C.get_preset("paper")
    ccfg = source_quality.check_config(cfg)
    assert ccfg.data.annotations == "fine"
    assert ccfg.rollout.max_steps == cfg.rollout.source_check_steps < cfg.rollout.max_steps
    assert ccfg.rollout.episodes_per_task == cfg.rollout.source_check_episodes
    assert ccfg.rollout.pointer == "learned"


def test_step0_is_the_runs_own_evaluation_at_the_checks_episodes():
    # the direct fine-tune's start, judged as its cells are: the run's tasks, LIBERO's
    # 520-step horizon and goal, not the sub-task check's budget or oracle
    from stagejax import config as C

    cfg = C.get_preset("paper")
    scfg = source_quality.step0_config(cfg)
    assert scfg.rollout.max_steps == 520 and scfg.rollout.tasks == cfg.rollout.tasks
    assert scfg.data.annotations == cfg.data.annotations
    assert scfg.rollout.episodes_per_task == cfg.rollout.source_check_episodes


def _original_rates(per_task_successes, per_task=10):
    """successes[iface][run]: Original gets per_task_successes[t] of task t in every run."""
    flat = set()
    for t, k in enumerate(per_task_successes):
        flat |= {t * per_task + e for e in range(k)}
    return {i: [flat if i == "original" else set() for _ in SEEDS] for i in IFACES}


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


def test_report_shows_the_source_check_and_target(tmp_path):
    from stagejax.rollout.csv import write_rows

    run = tmp_path / "run"
    (run / "direct").mkdir(parents=True)
    write_rows(run / "direct" / "episodes.csv", _rows("direct", _original_rates((5, 5))))
    q = run / "pretrain" / "quality"
    q.mkdir(parents=True)
    result = {"format": source_quality.FORMAT, "mean_success": 0.25, "episodes_per_task": 4,
              "max_steps": 160, "per_task": {"0": {"prompt": "reach for the soup",
                                                   "episodes": 4, "successes": 1,
                                                   "success_rate": 0.25}},
              "step0": {"max_steps": 520, "episodes_per_task": 4, "mean_success": 0.25,
                        "per_task": {"0": {"episodes": 4, "successes": 1},
                                     "2": {"episodes": 4, "successes": 1}}}}
    (q / source_quality.FILE).write_text(json.dumps(result))
    report.build(run / "direct", plots=False)
    text = (run / "direct" / "report.md").read_text()
    assert "Learning target met" in text
    assert "## Source checkpoint" in text and "reach for the soup" in text and "1/4" in text
    assert "Step 0 of the direct fine-tune" in text and "within 520 steps" in text
    assert "25% (task 0 1/4, task 2 1/4)" in text
    (q / source_quality.FILE).write_text(json.dumps({"format": source_quality.FORMAT}))
    with pytest.raises(InputError, match="source_quality.json.*per_task"):
        report.build(run / "direct", plots=False)
