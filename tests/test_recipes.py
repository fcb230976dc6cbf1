"""Training recipes (issue 33 item 3) and GR00T's defaults (issue 31 item 3): one record per
phase, every field in its phase's cache key and in no other, the keys of today's settings
unchanged, configs saved before the records still read, the named recipes' values against
NVIDIA's published ones, and the evaluation horizon apart from the checkpoints."""

import dataclasses
import json
import os
from pathlib import Path

import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax import recipes, run
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import jobs
from stagejax.experiment.runner import RunOptions, Runner
from step_fakes import fake_job, skip_steps, step_key
from stagejax.experiment import steps

SMOKE = C.get_preset("smoke")
CELL = {"seed": 101, "interface": "stage_state"}
STEPS = ("pretrain", "progress", "direct", "continuation", "matched")
PHASE_OF = {"pretrain": "pretrain", "progress": "progress", "direct": "finetune",
            "continuation": "finetune", "matched": "finetune"}


def _key(cfg, step):
    cell = CELL if step not in ("pretrain", "progress") else {}
    return art.hash_key(step_key(cfg, step, **cell))


def _other(value):
    """A valid value of a recipe field other than `value`."""
    if isinstance(value, tuple):
        return (0.1, 0.0, 0.2, 0.05)
    if isinstance(value, str):
        return {"pretrain": "finetune", "finetune": "pretrain"}.get(value, value)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 3
    return 0.5 if value in (0.0, 1.0) else value / 2


@pytest.mark.parametrize("phase", recipes.PHASES)
def test_every_recipe_field_enters_its_phase_key_and_no_other(phase):
    base = {s: _key(SMOKE, s) for s in STEPS}
    rec = getattr(SMOKE.train, phase)
    for f in recipes.FIELDS:
        if (phase, f) in (("finetune", "steps"), ("progress", "loss"), ("progress", "trainable"),
                          ("pretrain", "loss"), ("finetune", "loss")):
            continue  # fixed by the phase (TrainConfig refuses a change)
        if f == "state_dropout" and rec.loss != "flow":
            continue
        changed = dataclasses.replace(SMOKE, train=dataclasses.replace(
            SMOKE.train, **{phase: dataclasses.replace(rec, **{f: _other(getattr(rec, f))})}))
        for step in STEPS:
            # the pretrain and progress models feed every fine-tune's key through their hash
            expect = (PHASE_OF[step] == phase or (phase == "pretrain" and step != "pretrain"))
            assert (_key(changed, step) != base[step]) == expect, (phase, f, step)


def test_todays_keys_name_the_flat_fields_of_before():
    # the train part of each key exactly as the keys of before the records: checkpoints and
    # folders made by older code are reused, not rebuilt
    t = SMOKE.train
    opt = {"weight_decay": 1e-5, "warmup_ratio": 0.05, "grad_clip": 1.0, "batch_size": 8,
           "log_every": 2}
    assert step_key(SMOKE, "pretrain")["config"]["train"] == {
        **opt, "pretrain_lr": 3e-4, "pretrain_steps": 6, "pretrain_seed": 0}
    assert step_key(SMOKE, "progress")["config"]["train"] == {
        **opt, "lr": 1e-4, "progress_steps": 4, "progress_seed": 1}
    assert step_key(SMOKE, "continuation", **CELL)["config"]["train"] == {
        **opt, "lr": 1e-4, "continuation_steps": t.continuation_steps}


def test_a_config_saved_before_the_records_reads_as_it_meant():
    old = {"lr": 3e-4, "weight_decay": 1e-5, "warmup_ratio": 0.05, "grad_clip": 1.0,
           "batch_size": 32, "pretrain_steps": 3000, "pretrain_lr": 2e-4,
           "progress_steps": 200, "direct_steps": 1200, "continuation_steps": 240,
           "seeds": [101, 202, 303], "pretrain_seed": 0, "progress_seed": 1, "log_every": 50,
           "group": "cell", "group_size": 0, "eval_group_size": 0, "state_dropout": 0.0}
    d = C.to_dict(SMOKE)
    d["train"] = old
    t = C.from_dict(d).train
    assert (t.pretrain.lr, t.progress.lr, t.finetune.lr) == (2e-4, 3e-4, 3e-4)
    assert {getattr(t, p).batch_size for p in recipes.PHASES} == {32}
    assert (t.pretrain.steps, t.progress.steps, t.direct_steps) == (3000, 200, 1200)
    assert t.finetune.dropout == 0.0 and t.finetune.crop_scale == 1.0
    d["train"] = {**old, "learning_rate": 1}
    with pytest.raises(ConfigError, match="learning_rate"):
        C.from_dict(d)


def test_paper_takes_gr00t_defaults_in_every_phase_cpu_and_smoke_none():
    # gr00t_n1d6.py: diffusion_model_cfg dropout 0.2, attn_dropout 0.2, crop_fraction 0.95,
    # no colour jitter, state_dropout_prob 0.0
    paper = C.get_preset("paper")
    for phase in recipes.PHASES:
        rec = getattr(paper.train, phase)
        assert (rec.dropout, rec.attention_dropout, rec.crop_scale) == (0.2, 0.2, 0.95), phase
        assert rec.color_jitter == (0.0, 0.0, 0.0, 0.0) and rec.state_dropout == 0.0
        for preset in ("cpu", "smoke"):
            other = getattr(C.get_preset(preset).train, phase)
            assert (other.dropout, other.attention_dropout, other.crop_scale,
                    other.color_jitter, other.state_dropout) == tuple(recipes.OFF.values())
    assert paper == C.apply_recipe(paper, "gr00t")  # the named recipe is what paper uses


def test_libero10_is_nvidias_recipe_with_one_flag_and_keeps_the_shared_steps():
    # examples/LIBERO/finetune_libero_10.sh: global batch 640, lr 1e-4, state dropout 0.8,
    # colour jitter 0.3/0.4/0.5/0.08; its evaluation 720 max_episode_steps
    args = run.build_parser().parse_args(["direct", "--preset", "smoke", "--recipe", "libero10"])
    cfg = run.resolve_config(args)
    ft = cfg.train.finetune
    assert (ft.batch_size, ft.lr, ft.state_dropout) == (640, 1e-4, 0.8)
    assert ft.color_jitter == (0.3, 0.4, 0.5, 0.08) and cfg.rollout.max_steps == 720
    assert (ft.dropout, ft.attention_dropout, ft.crop_scale) == (0.2, 0.2, 0.95)
    assert run.default_out(cfg, "libero10") == Path("runs/smoke-libero10")
    for step in ("demos", "corpus", "pretrain", "progress"):  # reused from a smoke run
        assert _key(cfg, step) == _key(SMOKE, step), step
    assert _key(cfg, "direct") != _key(SMOKE, "direct")
    # --set still changes one of its fields, after the recipe
    cfg2 = run.resolve_config(run.build_parser().parse_args(
        ["direct", "--preset", "smoke", "--recipe", "libero10", "--set",
         "train.finetune.batch_size=64"]))
    assert cfg2.train.finetune.batch_size == 64 and cfg2.train.finetune.state_dropout == 0.8
    sub = run.build_parser()._subparsers._group_actions[0].choices["direct"]
    assert "libero10" in sub.format_help() and "finetune_libero_10.sh" in sub.format_help()
    with pytest.raises(SystemExit):
        run.build_parser().parse_args(["direct", "--recipe", "libero1O"])


def test_the_evaluation_horizon_is_outside_the_checkpoint_keys():
    longer = run.resolve_config(run.build_parser().parse_args(
        ["direct", "--preset", "smoke", "--max-steps", "nvidia"]))
    assert longer.rollout.max_steps == 720
    assert recipes.parse_max_steps("libero", 520) == 520 and recipes.parse_max_steps("300", 1) == 300
    with pytest.raises(ConfigError, match="--max-steps"):
        recipes.parse_max_steps("0", 520)
    for step in STEPS:
        assert _key(longer, step) == _key(SMOKE, step), step  # no checkpoint is retrained
    for a in ("direct", "continuation"):
        assert (art.hash_key(step_key(longer, "eval", arrangement=a, **CELL))
                != art.hash_key(step_key(SMOKE, "eval", arrangement=a, **CELL)))
    assert art.eval_horizon(SMOKE) is None and art.eval_horizon(longer) == 720
    cell = At("direct", 101, "taskctx")
    assert steps.folder("o", longer, "eval", cell) == Path("o/direct/101/taskctx/eval-720")
    oracle = C.override(longer, ["rollout.pointer=oracle"])
    assert steps.folder("o", oracle, "eval", cell) == Path("o/direct/101/taskctx/eval-oracle-720")
    assert art.arrangement_folder("o", "direct", 720) == Path("o/direct/eval-720")
    assert steps.folder("o", longer, "source_quality") == Path("o/pretrain/quality-720")


def test_bad_recipe_values_are_named(tmp_path):
    for bad, named in (("train.finetune.dropout=1", "dropout"),
                       ("train.finetune.crop_scale=0", "crop_scale"),
                       ("train.finetune.color_jitter=0.1,0.2", "color_jitter"),
                       ("train.finetune.color_jitter=0,0,0,0.7", "hue"),
                       ("train.progress.state_dropout=0.5", "state_dropout"),
                       ("train.progress.trainable=finetune", "train.progress"),
                       ("train.finetune.steps=10", "budget"),
                       ("train.finetune.dropuot=0.1", "Did you mean train.finetune.dropout"),
                       ("train.fine.lr=1", "Did you mean 'finetune'")):
        with pytest.raises(ConfigError, match=bad.split("=")[0].replace(".", r"\.")) as e:
            C.override(SMOKE, [bad])
        assert named in str(e.value), (bad, str(e.value))
    with pytest.raises(ConfigError, match="unknown recipe"):
        C.apply_recipe(SMOKE, "libero")


def _quiet(cfg, out):
    return Runner(cfg, RunOptions(out=out), stream=open(os.devnull, "w"))


def test_a_720_evaluation_reuses_the_checkpoint_and_goes_beside_eval(tmp_path, monkeypatch):
    """Existing checkpoints re-evaluated at 720 steps: no training step runs, the evaluation
    is published in eval-720/ beside the 520-step eval/, and the arrangement's CSV and
    report for it go to OUT/direct/eval-720/ with a note saying the horizon."""
    base = _quiet(SMOKE, tmp_path)
    ckpt = base.folder("finetune", At("direct", 101, "original"))
    ckpt.mkdir(parents=True)
    art.mark_done(ckpt, base.key("finetune", At("direct", 101, "original")), step="direct")
    longer = _quiet(C.override(SMOKE, ["rollout.max_steps=720", "interfaces=original",
                                       "train.seeds=101"]), tmp_path)
    skip_steps(monkeypatch, "demos", "corpus", "pretrain", "progress")

    def no_training(*a, **k):
        raise AssertionError("a training step ran")

    evaluated = []

    def run_eval(run, call):
        evaluated.append((call.inputs[0]["ckpt"], run.cfg.rollout.max_steps))
        for dest in call.dest.values():
            (Path(dest) / "episodes.csv").write_text("x")
            (Path(dest) / "summary.json").write_text(json.dumps({"successes": 1, "episodes": 2}))

    fake_job(monkeypatch, "finetune", no_training)
    fake_job(monkeypatch, "eval", run_eval)
    folder, sec = longer.make("eval", At("direct", 101, "original"))
    assert evaluated == [(ckpt, 720)]
    assert folder == ckpt.parent / "eval-720" and (folder / art.DONE).is_file()
    assert not (ckpt.parent / "eval").exists()
    assert longer.folder("finetune", At("direct", 101, "original")) == ckpt


def test_checkpoints_load_with_or_without_the_mask_token_and_know_their_crop(tmp_path):
    """The param tree gains GR00T's mask token only in models trained with state dropout:
    the reader loads a checkpoint with it or without it (old checkpoints: without), refuses
    a malformed one naming the entry, and each checkpoint says the crop it was trained with
    (what it sees at evaluation), 1 for one saved before the recipe records."""
    import jax
    import numpy as np
    from safetensors.numpy import load_file, save_file

    from stagejax.errors import CheckpointError
    from stagejax.model import checkpoint, policy

    params = policy.init(jax.random.PRNGKey(0), SMOKE.model)
    token = policy.add_mask_token(params, jax.random.PRNGKey(1), SMOKE.model)
    cropped = C.override(SMOKE, ["train.finetune.crop_scale=0.95"])
    extra = {"phase": "finetune", "interface": "original"}
    checkpoint.save(tmp_path / "a", token, None, 3, cropped, extra)
    checkpoint.save(tmp_path / "b", params, None, 3, SMOKE, extra)
    a, b = checkpoint.load(tmp_path / "a", SMOKE), checkpoint.load(tmp_path / "b", SMOKE)
    np.testing.assert_array_equal(np.asarray(a.params[policy.MASK_TOKEN]),
                                  np.asarray(token[policy.MASK_TOKEN]))
    assert policy.MASK_TOKEN not in b.params
    assert checkpoint.view_crop(tmp_path / "a") == 0.95 and checkpoint.view_crop(tmp_path / "b") == 1.0
    doc = json.loads((tmp_path / "b" / "config.json").read_text())
    doc["train"] = {"lr": 3e-4, "batch_size": 32, "pretrain_steps": 3000, "state_dropout": 0.0}
    (tmp_path / "b" / "config.json").write_text(json.dumps(doc))  # as saved before the records
    assert checkpoint.view_crop(tmp_path / "b") == 1.0
    assert checkpoint.trained_recipe(checkpoint.read_meta(tmp_path / "b")).lr == 3e-4
    flat = load_file(str(tmp_path / "a" / checkpoint.PARAMS_FILE))
    flat[policy.MASK_TOKEN] = np.zeros(3, np.float32)
    save_file(flat, str(tmp_path / "a" / checkpoint.PARAMS_FILE))
    with pytest.raises(CheckpointError, match="state_mask_token"):
        checkpoint.load(tmp_path / "a", SMOKE)


def test_the_report_of_a_720_evaluation_says_its_horizon(tmp_path):
    from stagejax.experiment import report
    from stagejax.rollout import csv as rollout_csv

    longer = C.override(SMOKE, ["rollout.max_steps=720"])
    rows = [{"arrangement": "direct", "interface": i, "run": r + 1, "train_seed": s,
             "task_id": 0, "task": "t", "episode": e, "init_state": e, "success": (e + r) % 2,
             "steps": 700, "final_stage": 1, "K": 3, "advance_steps": "", "rollout_seed": 7001,
             "goal_terms": "", "failed_terms": "", "pointer": "learned"}
            for r, s in enumerate((101, 202)) for i in C.INTERFACES for e in range(4)]
    for cfg, folder in ((SMOKE, art.arrangement_folder(tmp_path, "direct")),
                        (longer, art.arrangement_folder(tmp_path, "direct", 720))):
        rollout_csv.write_rows(folder / "episodes.csv", rows)
        art.write_config(folder, cfg)
    report.build_report(tmp_path, plots=False, resamples=200)
    assert "720 control steps" in (tmp_path / "direct" / "eval-720" / "table.md").read_text()
    assert "720 control steps" in (tmp_path / "direct" / "eval-720" / "report.md").read_text()
    assert "control steps" not in (tmp_path / "direct" / "table.md").read_text()
