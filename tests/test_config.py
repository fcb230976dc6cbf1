"""Contract: stagejax.config presets (frozen, hashable, round-trippable, the study's numbers)."""

import dataclasses
import json
import re
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stagejax import config as C
from stagejax.errors import ConfigError
from step_fakes import step_key

PRESET_NAMES = ("smoke", "cpu", "paper")


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_presets_are_frozen(name):
    cfg = C.get_preset(name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.direct_steps = 1


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_round_trip_through_json(name):
    cfg = C.get_preset(name)
    d = json.loads(json.dumps(C.to_dict(cfg)))  # what config.json on disk holds
    assert C.from_dict(d) == cfg
    assert C.config_hash(C.from_dict(d)) == C.config_hash(cfg)


def test_hash_is_stable_across_processes_and_sensitive_to_fields():
    here = {n: C.config_hash(C.get_preset(n)) for n in PRESET_NAMES}
    code = ("import json; from stagejax import config as C; "
            "print(json.dumps({n: C.config_hash(C.get_preset(n)) for n in "
            "('smoke', 'cpu', 'paper')}))")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    other = json.loads(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                      capture_output=True, text=True).stdout)
    assert other == here
    assert len(set(here.values())) == 3  # presets differ
    cfg = C.get_preset("smoke")
    changed = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, direct_steps=5))
    assert C.config_hash(changed) != C.config_hash(cfg)
    assert C.config_hash(changed.rollout) == C.config_hash(cfg.rollout)  # sections hash alone


@settings(max_examples=25, deadline=None)
@given(steps=st.integers(1, 10**6), seeds=st.lists(st.integers(0, 10**6), min_size=1,
                                                   max_size=5, unique=True),
       tasks=st.lists(st.integers(0, 9), min_size=1, max_size=10, unique=True),
       threshold=st.floats(0.0, 1.0, allow_nan=False))
def test_round_trip_of_variants(steps, seeds, tasks, threshold):
    base = C.get_preset("cpu")
    cfg = dataclasses.replace(
        base,
        train=dataclasses.replace(base.train, direct_steps=steps, seeds=tuple(seeds)),
        rollout=dataclasses.replace(base.rollout, tasks=tuple(sorted(tasks)),
                                    progress_threshold=threshold))
    back = C.from_dict(json.loads(json.dumps(C.to_dict(cfg))))
    assert back == cfg
    assert isinstance(back.train.seeds, tuple) and isinstance(back.rollout.tasks, tuple)


def test_unknown_preset_suggests_the_closest_name():
    with pytest.raises(ConfigError, match="(?i)did you mean .smoke."):
        C.get_preset("smok")
    with pytest.raises(ConfigError, match="unknown preset 'gpu'"):
        C.get_preset("gpu")


def test_unknown_fields_are_rejected():
    d = C.to_dict(C.get_preset("smoke"))
    d["train"]["direct_stepz"] = 3
    with pytest.raises(ConfigError, match="direct_stepz"):
        C.from_dict(d)
    with pytest.raises(ConfigError, match="interface"):
        dataclasses.replace(C.get_preset("smoke"), interfaces=("original", "bogus"))


def test_auto_is_cpu_without_a_gpu():
    if C.has_gpu():
        assert C.get_preset("auto").name == "paper"
    else:
        assert C.get_preset("auto").name == "cpu"


def test_paper_preset_carries_the_study_protocol():
    # Numbers from the study / LIBERO-10 (issue 6, paper): 3 paired seeds, 5k direct and 1k
    # continuation steps, 10k progress steps, 10 tasks x 50 episodes, 520-step horizon,
    # pointer threshold 0.8 after 15 frames, rollout seed 7001, chunk 16 with stride 8.
    cfg = C.get_preset("paper")
    assert cfg.train.seeds == (101, 202, 303)
    assert (cfg.train.direct_steps, cfg.train.continuation_steps, cfg.train.progress.steps) == (
        5000, 1000, 10000)
    assert cfg.rollout.tasks == tuple(range(10)) and cfg.rollout.episodes_per_task == 50
    assert cfg.rollout.max_steps == 520 and cfg.sim.max_episode_steps == 520
    assert cfg.rollout.progress_threshold == 0.8 and cfg.rollout.min_stage_frames == 15
    assert cfg.rollout.rollout_seed == 7001
    assert cfg.model.horizon == 16 and cfg.rollout.action_stride == 8
    assert cfg.data.k_max == 6 and cfg.data.demos_per_task == 30
    assert cfg.interfaces == ("original", "taskctx", "stage_state")


def test_set_overrides_one_field_by_type_and_names_bad_ones():
    from stagejax import config as C

    base = C.get_preset("smoke")
    cfg = C.override(base, ["train.direct_steps=7", "rollout.tasks=3,4", "sim.physics_dt=0.01",
                            "model.compute_dtype=bfloat16"])
    assert cfg.train.direct_steps == 7 and cfg.rollout.tasks == (3, 4)
    assert cfg.sim.physics_dt == 0.01 and cfg.model.compute_dtype == "bfloat16"
    assert cfg.data == base.data and C.config_hash(cfg) != C.config_hash(base)
    for bad, named in (("train.direct_step=5", "train.direct_steps"), ("trian.lr=1", "'train'"),
                       ("train.direct_steps=five", "int"), ("direct_steps", "section.field=value")):
        with pytest.raises(ConfigError, match=re.escape(named)):
            C.override(base, [bad])


def test_state_dropout_is_checked_and_enters_only_the_fine_tune_keys():
    from stagejax.experiment import artifacts as art

    base = C.get_preset("smoke")
    assert base.train.finetune.state_dropout == 0.0  # the study does not state one
    with pytest.raises(ConfigError, match="state_dropout"):
        C.override(base, ["train.state_dropout=1.5"])
    dropped = C.override(base, ["train.state_dropout=0.8"])  # the flat name of before
    assert dropped == C.override(base, ["train.finetune.state_dropout=0.8"])
    assert C.from_dict(C.to_dict(dropped)) == dropped

    def key(cfg, step, **cell):
        return art.hash_key(step_key(cfg, step, **cell))

    cell = {"seed": 101, "interface": "stage_state"}
    for step in ("demos", "corpus", "pretrain", "progress"):  # the shared steps are reused
        assert key(dropped, step) == key(base, step), step
    for arrangement in ("direct", "continuation", "matched"):
        assert key(dropped, arrangement, **cell) != key(base, arrangement, **cell)
        assert (key(dropped, "eval", arrangement=arrangement, **cell)
                != key(base, "eval", arrangement=arrangement, **cell))
    # at the default the keys hold no trace of the field: checkpoints made before it stay valid
    assert "state_dropout" not in json.dumps(step_key(base, "direct", **cell))


def test_expert_pace_is_checked_when_set():
    from stagejax import config as C

    base = C.get_preset("paper")
    cfg = C.override(base, ["data.expert_speed_range=0.3,0.4", "data.expert_dwell_scale=2"])
    assert cfg.data.expert_speed_range == (0.3, 0.4) and cfg.data.expert_dwell_scale == 2.0
    for bad, named in (("data.expert_speed_range=0.3", "two values"),
                       ("data.expert_speed_range=0.4,0.3", "lo <= hi"),
                       ("data.expert_rot_speed=0", "> 0")):
        with pytest.raises(ConfigError, match=re.escape(named)):
            C.override(base, [bad])
