"""Contract: the CLI (`python -m stagejax.run`) — user errors print `error: ...`, no traceback,
exit status 2; options parse to the config they name."""

import dataclasses
import json
import os
import subprocess
import sys

from pathlib import Path

import pytest

from stagejax import config as C
from stagejax import run
from stagejax.experiment import artifacts as art
from stagejax.experiment.runner import RunOptions, Runner


def _cli(*args, tmp_path):
    root = str(Path(__file__).resolve().parents[1])  # works without `pip install -e .` too
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": "off",
           "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "stagejax.run", *args], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=120)


def _assert_user_error(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    assert proc.stderr.startswith("error: "), proc.stderr
    for f in fragments:
        assert f in proc.stderr, (f, proc.stderr)


def test_unknown_task_is_a_clear_error(tmp_path):
    proc = _cli("direct", "--preset", "smoke", "--tasks", "0,12", "--out", "o", tmp_path=tmp_path)
    _assert_user_error(proc, "unknown task 12", "0..9")
    assert not (tmp_path / "o").exists()  # nothing was started


def test_unknown_preset_suggests_a_name(tmp_path):
    proc = _cli("demos", "--preset", "papr", tmp_path=tmp_path)
    _assert_user_error(proc, "unknown preset 'papr'", "'paper'")


def test_unknown_interface_suggests_a_name(tmp_path):
    proc = _cli("continuation", "--preset", "smoke", "--interfaces", "taskcxt",
                tmp_path=tmp_path)
    _assert_user_error(proc, "unknown interface 'taskcxt'", "'taskctx'")


def _annotation_file(path, n_stages):
    from stagejax.model.tokenizer import task_languages

    stages, phrases, b = [], [], 0
    for k in range(1, n_stages + 1):
        phrase = f"Do step {k}"
        phrases.append({"index": k, "phrase": phrase})
        stages.append({"index": k, "phrase": phrase, "frames": [b, b + 10],
                       "seconds": [b / 20, (b + 10) / 20]})
        b += 10
    doc = {"format": "stagejax-annotations/1", "k_max": 6, "fps": 20,
           "tasks": [{"task_id": 0, "task": task_languages()[0], "phrases": phrases,
                      "demos": [{"demo": 0, "length": b, "stages": stages}]}]}
    path.write_text(json.dumps(doc))
    return path


def test_annotation_with_more_than_k_max_stages(tmp_path):
    bad = _annotation_file(tmp_path / "ann.json", n_stages=7)
    proc = _cli("direct", "--preset", "smoke", "--annotations", str(bad), "--out", "o",
                tmp_path=tmp_path)
    _assert_user_error(proc, "ann.json", "task 0", "exceeds K_max = 6")


def test_unknown_annotation_set_names_the_choices(tmp_path):
    proc = _cli("direct", "--preset", "smoke", "--annotations", "coarse", "--out", "o",
                tmp_path=tmp_path)
    _assert_user_error(proc, "--annotations 'coarse'", "study, subgoal, fine", "annotation file")
    assert not (tmp_path / "o").exists()  # nothing was started


def test_folder_made_by_another_config_is_refused(tmp_path):
    """A demos folder made with other data settings: the CLI names the file and field."""
    cfg = C.get_preset("smoke")
    other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, demos_generated=5))
    out = tmp_path / "o"
    folder = Runner(other, RunOptions(out=out)).folder("demos")
    folder.mkdir(parents=True)
    art.write_config(folder, other)
    art.mark_done(folder, Runner(other, RunOptions(out=out)).key("demos"), step="demos")
    proc = _cli("demos", "--preset", "smoke", "--out", "o", tmp_path=tmp_path)
    _assert_user_error(proc, "o/demos/DONE.json", "data.demos_generated: 5 -> 2",
                       "--force")


def test_too_many_devices(tmp_path):
    proc = _cli("direct", "--preset", "smoke", "--devices", "64", "--out", "o",
                tmp_path=tmp_path)
    _assert_user_error(proc, "--devices 64", "visible")


def test_report_without_results(tmp_path, capsys):
    assert run.main(["report", "--out", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "episodes.csv" in err


def test_options_become_config_overrides():
    args = run.build_parser().parse_args(
        ["direct", "--preset", "smoke", "--seeds", "7, 3", "--interfaces", "stage-state,original",
         "--tasks", "9,1", "--episodes", "3", "--n-envs", "5", "--eval-group", "seed"])
    cfg = run.resolve_config(args)
    assert cfg.train.seeds == (7, 3)  # the user's order: it numbers the runs
    assert cfg.interfaces == ("original", "stage_state")  # the study's order
    assert cfg.rollout.tasks == (1, 9)
    assert (cfg.rollout.episodes_per_task, cfg.rollout.n_envs) == (3, 5)
    assert cfg.rollout.eval_group == "seed" != C.get_preset("smoke").rollout.eval_group
    assert cfg.train.direct_steps == C.get_preset("smoke").train.direct_steps
    with pytest.raises(C.ConfigError, match="repeats"):
        run.parse_seeds("1,1")
    with pytest.raises(C.ConfigError, match="50 evaluation init states"):
        run.resolve_config(run.build_parser().parse_args(
            ["eval", "--preset", "smoke", "--ckpt", "x", "--interface", "original",
             "--episodes", "51"]))


def test_compilation_cache_stays_outside_out(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", str(tmp_path / "out" / "cache"))
    with pytest.raises(C.ConfigError, match="inside --out"):
        run.enable_compilation_cache(tmp_path / "out")
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    assert run.enable_compilation_cache(tmp_path / "out") is None
    monkeypatch.delenv("STAGEJAX_JAX_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert run.compilation_cache_dir() == tmp_path / "xdg" / "stagejax" / "jax"
