"""Contract: checkpoints that stand alone (issue 16, item 2).

A checkpoint folder holds model.safetensors, config.json (model + interface), tokenizer.json
and norm_stats.json, with the optimizer state apart in training_state/;
`checkpoint.load_pretrained(dir)` rebuilds the policy from the folder alone and
`python -m stagejax.run eval --ckpt DIR` evaluates it with no run folder around it. Every
missing or malformed piece is an error naming the file (and the field).
"""

import csv
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax import run
from stagejax.data.dataset import NormStats
from stagejax.data.stages import annotation_set
from stagejax.errors import CheckpointError
from stagejax.experiment import artifacts as art
from stagejax.experiment.runner import RunOptions, Runner
from stagejax.model import checkpoint, policy, tokenizer, train

SMOKE = C.get_preset("smoke")
ROOT = Path(__file__).resolve().parents[1]
TOP_FILES = {"model.safetensors", "config.json", "tokenizer.json", "norm_stats.json"}
# LIBERO-range stats (state: eef pos, axis-angle, finger q; action: [-1, 1]), as a run's
NORM = NormStats(np.array([-0.5, -0.5, 0.5, -3.2, -3.2, -3.2, 0.0, -0.04], np.float32),
                 np.array([0.5, 0.5, 1.5, 3.2, 3.2, 3.2, 0.04, 0.0], np.float32),
                 np.full(7, -1, np.float32), np.ones(7, np.float32))


def _libero_instructions():
    ref = json.loads(Path("/work/shared/libero10/reference.json").read_text())["tasks"]
    return [t["language"] for t in sorted(ref, key=lambda t: t["index"])]


def _save(folder, interface="taskctx", seed=3, with_opt=True):
    """A smoke-model checkpoint as the runner writes one (random-init weights)."""
    params = policy.init(jax.random.PRNGKey(seed), SMOKE.model)
    opt = None
    if with_opt:
        tx, _ = train.make_optimizer(SMOKE.train.recipe("finetune", steps=10),
                                     policy.trainable_mask(params, "finetune"))
        opt = tx.init(params)
    spec = checkpoint.InterfaceSpec(interface, SMOKE.data.k_max,
                                    tuple(tokenizer.task_languages()),
                                    annotation_set("study").phrases, "study")
    checkpoint.save(folder, params, opt, 7, SMOKE, {"phase": "finetune", "seed": 101,
                                                     "interface": interface},
                    key=jax.random.PRNGKey(1), tokenizer=tokenizer.Tokenizer.build(),
                    norm_stats=NORM, interface=spec)
    return params


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """(folder, params) of a checkpoint saved in one place, to be copied elsewhere."""
    folder = tmp_path_factory.mktemp("made") / "run" / "direct" / "101" / "taskctx" / "ckpt"
    return folder, _save(folder)


def _copy(src, tmp_path, name="ckpt"):
    """The checkpoint's own files, copied to an empty folder far from any run folder."""
    dest = tmp_path / "elsewhere" / name
    shutil.copytree(src, dest)
    return dest


def test_folder_layout_keeps_the_optimizer_state_apart(saved):
    folder, params = saved
    assert {p.name for p in folder.iterdir()} == TOP_FILES | {"training_state"}
    assert {p.name for p in (folder / "training_state").iterdir()} == {
        "optimizer.safetensors", "state.json"}
    from safetensors.numpy import load_file
    # the weights file holds exactly the parameters: one entry per leaf, no optimizer moments
    assert len(load_file(str(folder / "model.safetensors"))) == len(jax.tree_util.tree_leaves(params))
    doc = json.loads((folder / "config.json").read_text())
    assert doc["model"] == C.to_dict(SMOKE.model) and doc["interface"]["name"] == "taskctx"
    assert doc["checkpoint"]["format"] == checkpoint.FORMAT == "stagejax-checkpoint/2"
    # the optimizer state still restores (what a resumed training run would need)
    tx, _ = train.make_optimizer(SMOKE.train.recipe("finetune", steps=10),
                                 policy.trainable_mask(params, "finetune"))
    ck = checkpoint.load(folder, SMOKE, opt_template=tx.init(params))
    assert ck.step == 7 and ck.meta["key"] == np.asarray(jax.random.PRNGKey(1)).tolist()
    assert jax.tree_util.tree_structure(ck.opt_state) == jax.tree_util.tree_structure(
        tx.init(params))


def test_load_pretrained_rebuilds_the_policy_from_a_copied_folder(saved, tmp_path):
    folder, params = saved
    copy = _copy(folder, tmp_path)
    # not needed to run the policy: damaged, the key is unknown; gone, the same
    (copy / "training_state" / "state.json").write_text('{"step": 7, "key": [')
    assert checkpoint.read_meta(copy)["key"] is None
    shutil.rmtree(copy / "training_state")
    assert checkpoint.read_meta(copy)["key"] is None
    b = checkpoint.load_pretrained(copy)
    assert b.model == SMOKE.model and b.config.camera == SMOKE.camera and b.step == 7
    assert b.phase == "finetune" and b.interface.name == "taskctx" and b.interface.k_max == 6
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))  # bit-exact weights
    # min-max to [-1, 1]: the stats' own extremes map to the ends
    np.testing.assert_allclose(np.asarray(b.norm_stats.normalize_state(NORM.state_max)), 1.0,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(b.norm_stats.normalize_state(NORM.state_min)), -1.0,
                               atol=1e-6)
    # the prompts it runs with are LIBERO's instructions (reference file, not our tables)
    prompts = b.prompts()
    for t, text in enumerate(_libero_instructions()):
        assert b.tokenizer.decode(np.asarray(prompts.task_tokens[t])) == " ".join(
            tokenizer.split_words(text))
    assert list(np.asarray(prompts.num_stages)) == [len(p) for p in annotation_set("study").phrases]
    # and the rebuilt policy runs
    images = np.zeros((1, 2, 16, 16, 3), np.uint8)
    tokens = prompts.task_tokens[:1]
    state = np.zeros((1, SMOKE.model.max_state_dim), np.float32)
    chunk = policy.sample_actions(b.params, b.model, images, tokens, state, jax.random.key(0)[None])
    assert chunk.shape == (1, 16, 7) and np.all(np.isfinite(np.asarray(chunk)))


@pytest.mark.parametrize("name", sorted(TOP_FILES))
def test_a_missing_file_is_named(saved, tmp_path, name):
    copy = _copy(saved[0], tmp_path)
    (copy / name).unlink()
    with pytest.raises(CheckpointError, match=name.replace(".", r"\.")) as e:
        checkpoint.load_pretrained(copy)
    assert "missing" in str(e.value)


def _edit_json(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


@pytest.mark.parametrize("file, edit, fragment", [
    ("config.json", lambda d: d["interface"].pop("stage_phrases"), "interface.stage_phrases"),
    ("config.json", lambda d: d["interface"].update(name="ordinal"), "interface.name"),
    ("config.json", lambda d: d["model"].pop("width"), "model.width"),
    # found by the fuzz suite: a null or fractional size reached JAX's shape check
    ("config.json", lambda d: d["model"].update(vocab_size=None), "model.vocab_size"),
    ("config.json", lambda d: d["model"].update(max_prompt_len=32.5), "model.max_prompt_len"),
    ("config.json", lambda d: d["model"].update(dit_layers=0), "model.dit_layers"),
    ("config.json", lambda d: d.pop("interface"), "interface"),
    ("config.json", lambda d: d["checkpoint"].update(format="stagejax-checkpoint/9"),
     "checkpoint.format"),
    ("norm_stats.json", lambda d: d.pop("action_max"), "action_max"),
    ("tokenizer.json", lambda d: d["words"].append("zzz"), "fingerprint"),
])
def test_a_malformed_field_is_named_with_its_file(saved, tmp_path, file, edit, fragment):
    copy = _copy(saved[0], tmp_path)
    _edit_json(copy / file, edit)
    with pytest.raises(CheckpointError) as e:
        checkpoint.load_pretrained(copy)
    assert file in str(e.value) and fragment in str(e.value)


def test_a_wrong_weights_file_is_named(saved, tmp_path):
    copy = _copy(saved[0], tmp_path)
    _edit_json(copy / "config.json", lambda d: d["model"].update(width=64))
    with pytest.raises(CheckpointError, match=r"model\.safetensors.*shape"):
        checkpoint.load_pretrained(copy)


def test_an_older_checkpoint_says_what_is_missing(tmp_path):
    """A stagejax-checkpoint/1 folder as the runner published it: params.safetensors,
    meta.json, opt_state.safetensors, tokenizer.json and the study config.json."""
    old = tmp_path / "old"
    old.mkdir()
    (old / "params.safetensors").write_bytes(b"")
    (old / "meta.json").write_text(json.dumps({"format": "stagejax-checkpoint/1"}))
    (old / "config.json").write_text(json.dumps(C.to_dict(SMOKE)))
    with pytest.raises(CheckpointError) as e:
        checkpoint.load_pretrained(old)
    msg = str(e.value)
    for fragment in ("stagejax-checkpoint/1", "meta.json", "model.safetensors",
                     "norm_stats.json", "--force"):
        assert fragment in msg, (fragment, msg)


def test_checkpoint_keys_carry_the_format():
    """Folders written by an older checkpoint format are rebuilt, and evaluations of them
    redone (the eval key holds the checkpoint's key's hash)."""
    r = Runner(SMOKE, RunOptions(out=Path("x")))
    for step, cell in (("pretrain", ()), ("progress", ()),
                       ("finetune", At("direct", 101, "taskctx")),
                       ("finetune", At("continuation", 101, "taskctx"))):
        assert r.key(step, cell)["extra"]["format"] == checkpoint.FORMAT


def _cli(*args, cwd):
    env = {"JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": "off", "PATH": "/usr/bin:/bin",
           "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "stagejax.run", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=120)


def test_eval_of_an_incomplete_checkpoint_is_a_clear_cli_error(saved, tmp_path):
    copy = _copy(saved[0], tmp_path)
    (copy / "norm_stats.json").unlink()
    proc = _cli("eval", "--preset", "smoke", "--ckpt", str(copy), "--out", str(tmp_path / "o"),
                cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith("error: ") and "norm_stats.json" in proc.stderr


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class _FakeRollout:
    """Stands in for rollout.evaluate (whose compile is minutes on 2 cores; the slow tests
    run the real one): keeps what the evaluation was handed, returns failed episodes."""

    def __init__(self, monkeypatch):
        from stagejax import rollout
        from stagejax.experiment import jobs

        self.calls = []
        monkeypatch.setattr(rollout, "evaluate", self)
        monkeypatch.setattr(jobs.Sources, "scene", lambda src: "scene")

    def __call__(self, scene, agent, cfg, tasks, episodes, **kw):
        from stagejax.rollout.evaluation import EpisodeRecords

        (interface,) = agent.interface  # one checkpoint: the group of one
        self.calls.append(dict(params=jax.tree_util.tree_map(lambda x: x[0], agent.policy_params),
                               progress_params=agent.progress_params,
                               interface=interface, prompts=agent.prompts,
                               norm=agent.norm_stats, cfg=cfg, tasks=tuple(tasks),
                               episodes=episodes))
        n = len(tasks) * episodes
        z = np.zeros(n, np.int32)
        return [EpisodeRecords(
            task_id=np.repeat(np.asarray(tasks, np.int32), episodes),
            episode=np.tile(np.arange(episodes, dtype=np.int32), len(tasks)), init_state=z,
            success=np.zeros(n, bool), steps=z + cfg.rollout.max_steps, final_stage=z + 1,
            num_stages=z + 3, advance_steps=np.full((n, 5), -1, np.int32),
            progress=np.zeros((n, 2), np.float32), stage=np.ones((n, 2), np.int32),
            interface=C.INTERFACES.index(interface), rollout_seed=cfg.rollout.rollout_seed,
            pointer=cfg.rollout.pointer)]


def _same_tree(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_eval_ckpt_takes_everything_from_the_folder(saved, tmp_path, capsys, monkeypatch):
    """`eval --ckpt` on a copy in an empty folder: the checkpoint's weights, stats, prompts
    and interface, the preset's rollout settings, the oracle pointer (no progress model
    anywhere), results under --out and nothing else built."""
    fake = _FakeRollout(monkeypatch)
    copy = _copy(saved[0], tmp_path)
    out = tmp_path / "out"
    argv = ["eval", "--preset", "smoke", "--ckpt", str(copy), "--out", str(out),
            "--tasks", "2", "--episodes", "1", "--set", "model.compute_dtype=bfloat16"]
    assert run.main(argv) == 0
    printed = capsys.readouterr().out
    assert "oracle" in printed and "--progress-ckpt" in printed
    (call,) = fake.calls
    _same_tree(call["params"], saved[1])
    _same_tree(call["progress_params"], saved[1])  # (never run by the oracle pointer)
    assert call["interface"] == "taskctx" and call["tasks"] == (2,) and call["episodes"] == 1
    for f in dataclasses.fields(NORM):
        np.testing.assert_array_equal(getattr(call["norm"], f.name), getattr(NORM, f.name))
    tok = tokenizer.Tokenizer.build()
    assert tok.decode(np.asarray(call["prompts"].task_tokens[2])) == " ".join(
        tokenizer.split_words(_libero_instructions()[2]))
    cfg = call["cfg"]
    assert cfg.rollout.pointer == "oracle" and cfg.rollout.max_steps == SMOKE.rollout.max_steps
    assert cfg.model.compute_dtype == "bfloat16"  # the evaluator's numerics, the ckpt's shape
    assert dataclasses.replace(cfg.model, compute_dtype="float32") == SMOKE.model
    folder = out / "eval-oracle" / "taskctx"
    rows = _rows(folder / "episodes.csv")
    assert [(r["task_id"], r["episode"], r["interface"], r["pointer"]) for r in rows] == [
        ("2", "0", "taskctx", "oracle")]
    prov = json.loads((folder / "provenance.json").read_text())
    assert prov["checkpoint"] == str(copy) and prov["progress_checkpoint"] is None
    assert prov["pointer"] == "oracle" and prov["train_seed"] == 101
    assert art.read_marker(folder) is not None
    # nothing else was built: no demos, pretraining or progress model
    assert {p.name for p in out.iterdir()} == {".lock", "eval-oracle", "logs", "timings.json"}
    # a rerun reuses the result: the key is the checkpoint's content, not its place
    again = _copy(copy, tmp_path / "b")
    assert run.main(argv[:4] + [str(again)] + argv[5:]) == 0
    assert "reusing" in capsys.readouterr().out and len(fake.calls) == 1
    # ... and a changed checkpoint is another result (refused over the old one)
    _edit_json(again / "norm_stats.json", lambda d: d.update(state_max=[2.0] * 8))
    assert run.main(argv[:4] + [str(again)] + argv[5:]) == 2
    assert "another config" in capsys.readouterr().err


def test_eval_ckpt_finds_or_is_given_a_progress_model(saved, tmp_path, capsys, monkeypatch):
    fake = _FakeRollout(monkeypatch)
    copy = _copy(saved[0], tmp_path)
    prog = tmp_path / "elsewhere" / "progress"
    prog_params = _save(prog, interface=None, seed=4, with_opt=False)
    base = ["eval", "--preset", "smoke", "--ckpt", str(copy), "--tasks", "0", "--episodes", "1"]
    # given: the learned pointer, with that model
    assert run.main(base + ["--progress-ckpt", str(prog), "--out", str(tmp_path / "a")]) == 0
    assert fake.calls[-1]["cfg"].rollout.pointer == "learned"
    _same_tree(fake.calls[-1]["progress_params"], prog_params)
    assert _rows(tmp_path / "a" / "eval" / "taskctx" / "episodes.csv")[0]["pointer"] == "learned"
    # found: --out is a run folder with a finished progress model of this config
    run_out = tmp_path / "run"
    own = Runner(SMOKE, RunOptions(out=run_out)).folder("progress")
    shutil.copytree(prog, own)
    art.mark_done(own, Runner(SMOKE, RunOptions(out=run_out)).key("progress"), step="progress")
    assert run.main(base + ["--out", str(run_out)]) == 0
    assert fake.calls[-1]["cfg"].rollout.pointer == "learned"
    _same_tree(fake.calls[-1]["progress_params"], prog_params)
    # --pointer learned with no progress model anywhere: an error, not a silent oracle
    assert run.main(base + ["--pointer", "learned", "--out", str(tmp_path / "c")]) == 2
    assert "--progress-ckpt" in capsys.readouterr().err
    # a progress model that cannot share the rollout (other normalisation stats)
    _edit_json(prog / "norm_stats.json", lambda d: d.update(state_max=[2.0] * 8))
    assert run.main(base + ["--progress-ckpt", str(prog), "--out", str(tmp_path / "d")]) == 2
    assert "normalisation" in capsys.readouterr().err
    # a progress model is not a policy: its interface must be named
    assert run.main(["eval", "--preset", "smoke", "--ckpt", str(own), "--out",
                     str(tmp_path / "e")]) == 2
    assert "--interface" in capsys.readouterr().err
    assert len(fake.calls) == 2


@pytest.mark.slow
def test_eval_ckpt_runs_the_real_rollout_with_no_run_folder(saved, tmp_path):
    copy = _copy(saved[0], tmp_path)
    out = tmp_path / "out"
    assert run.main(["eval", "--preset", "smoke", "--ckpt", str(copy), "--out", str(out),
                     "--tasks", "2", "--episodes", "1", "--set", "rollout.max_steps=16"]) == 0
    rows = _rows(out / "eval-oracle" / "taskctx" / "episodes.csv")
    assert [(r["task_id"], r["pointer"]) for r in rows] == [("2", "oracle")]
    assert int(rows[0]["steps"]) <= 16


# ----------------------------------------------------------------------------- a real run

@pytest.fixture(scope="module")
def smoke_direct(tmp_path_factory):
    """`direct` of the smoke preset (trained checkpoints, the run's own evaluations)."""
    out = tmp_path_factory.mktemp("smoke") / "out"
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT),
           "STAGEJAX_JAX_CACHE": str(tmp_path_factory.mktemp("jax-cache"))}
    proc = subprocess.run([sys.executable, "-m", "stagejax.run", "direct", "--preset", "smoke",
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          timeout=2400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("arrangement", "run")} for r in rows]


@pytest.mark.slow
def test_copied_smoke_checkpoints_evaluate_as_in_their_run(smoke_direct, tmp_path):
    """A trained cell's checkpoint and the run's progress model, copied to an empty folder,
    give the run's own episodes; every published checkpoint loads on its own."""
    out = smoke_direct
    seed = SMOKE.train.seeds[0]
    for ck in [out / "pretrain" / "ckpt", out / "progress" / "ckpt"] + [
            out / "direct" / str(seed) / i / "ckpt" for i in SMOKE.interfaces]:
        b = checkpoint.load_pretrained(_copy(ck, tmp_path, name=f"{ck.parent.name}-{ck.name}"))
        assert b.model == SMOKE.model and b.tokenizer.vocab_size <= SMOKE.model.vocab_size
    cell = out / "direct" / str(seed) / "stage_state"
    ckpt, prog = _copy(cell / "ckpt", tmp_path, "cell"), _copy(out / "progress" / "ckpt",
                                                               tmp_path, "progress")
    b = checkpoint.load_pretrained(ckpt)
    assert b.interface.name == "stage_state" and b.phase == "finetune"
    demo_stats = NormStats.load(out / "demos" / "norm_stats.json")
    for f in dataclasses.fields(demo_stats):  # the run's stats travel with the checkpoint
        np.testing.assert_array_equal(getattr(b.norm_stats, f.name), getattr(demo_stats, f.name))
    assert run.main(["eval", "--preset", "smoke", "--ckpt", str(ckpt), "--progress-ckpt",
                     str(prog), "--out", str(tmp_path / "o")]) == 0
    got = _rows(tmp_path / "o" / "eval" / "stage_state" / "episodes.csv")
    assert _strip(got) == _strip(_rows(cell / "eval" / "episodes.csv"))
