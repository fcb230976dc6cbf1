"""Contract: grouped evaluation (`rollout.evaluate` of M checkpoints, `rollout.eval_group`, the runner's
eval groups). Several checkpoints evaluated as one vmapped program give each member the
records its own evaluation gives; the runner publishes every cell's folder as before and keys
them by their group."""

import csv
import dataclasses
import os
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax.errors import ConfigError, InputError
from stagejax.experiment import artifacts as art
from stagejax.experiment import groups, jobs
from stagejax.experiment.runner import RunOptions, Runner
from step_fakes import skip_steps
from stagejax.rollout import evaluation, loop

FIELDS = ("success", "steps", "final_stage", "advance_steps", "stage")

# ----------------------------------------------------------------------------- toy members


def _toy_run(spec):
    """A per-batch function with the real one's signature, (AgentArrays, task_ids, inits, keys), over a
    1-D toy env: the 'policy params' set the speed, the interface code adds a bias, the
    progress reads x, the 'prompts' are the stage counts."""

    def reset(task_id, init):
        return {"x": jnp.float32(init), "task": task_id}

    def step(s, a):
        return {"x": s["x"] + 0.05 * a[0] + 0.05 * a[1], "task": s["task"]}

    env = loop.EnvFns(reset, step, lambda s: {"x": s["x"]},
                      lambda s: s["x"] >= jnp.array([0.55, 100.0, 1.2])[s["task"]])

    def run(agent: evaluation.AgentArrays, t, i, k):
        def act(obs, task_id, kk, key):
            noise = jax.random.uniform(key, (8, 7), minval=-1, maxval=1)
            speed = agent.policy_params["w"] + 0.1 * agent.interface_code.astype(jnp.float32)
            return noise.at[:, 0].set(speed)

        def progress(obs, task_id, kk):
            return jnp.clip(obs["x"] * agent.progress_params, 0, 1).astype(jnp.float32)

        return loop.run_batch(env, loop.AgentFns(act, progress), spec, agent.prompts, t, i, k)

    return run


def test_toy_members_equal_their_single_runs_and_lines_count_every_member():
    spec = loop.LoopSpec(max_steps=40, wait_steps=1, k_max=6, lanes=2)
    run = _toy_run(spec)
    tasks, eps = evaluation.episode_plan([0, 1, 2], 3)
    inits = (eps.astype(np.float32) - 1) / 4
    keys = evaluation.episode_keys(7001, tasks, eps)
    shared = evaluation.AgentArrays(policy_params=None, progress_params=jnp.float32(1.5),
                                    interface_code=None, prompts=jnp.array([3, 5, 2]),
                                    norm_stats=jnp.float32(0.0))
    ws, codes = [0.3, 1.0, 0.6], [2, 0, 1]
    single = jax.jit(run)
    alone = [evaluation.drive(single, (shared._replace(policy_params={"w": jnp.float32(w)},
                                                       interface_code=jnp.int32(c)),),
                              tasks, inits, keys, n_envs=4, lanes=2)[0]
             for w, c in zip(ws, codes)]
    lines = []
    many = jax.jit(evaluation._over_members(run))
    stacked = shared._replace(
        policy_params=evaluation.stack_params([{"w": jnp.float32(w)} for w in ws]),
        interface_code=jnp.asarray(codes, jnp.int32))
    res = evaluation.drive(many, (stacked,), tasks, inits, keys, n_envs=4, lanes=2,
                           log=lines.append, members=3)[0]
    assert res.success.shape == (9, 3)  # env-major: [episodes, members]
    for j in range(3):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(res, name)[:, j], getattr(alone[j], name))
        # XLA's CPU code for the vmapped program may round an ulp differently (seen here)
        np.testing.assert_allclose(res.progress[:, j], alone[j].progress, rtol=1e-6, atol=1e-7)
    assert len({tuple(a.steps.tolist()) for a in alone}) == 3  # the members really differ
    assert lines[-1].startswith("[eval] 27/27 episodes")
    total = sum(int(a.success.sum()) for a in alone)
    assert lines[-1].endswith(f"success {total}/27")
    assert "first batch (incl. compile)" in lines[0] and "ep/s" in lines[1]


def test_toy_members_sharded_over_4_devices_match_one_device():
    """The env axis stays the sharded one; members are vmapped inside each device's program."""
    from model_fixtures import run_on_cpu_devices

    code = r'''
import jax, jax.numpy as jnp, numpy as np
assert len(jax.devices()) == 4, jax.devices()
import test_eval_group as T
from stagejax.rollout import evaluation, loop
spec = loop.LoopSpec(max_steps=40, wait_steps=1, k_max=6, lanes=1)
run = evaluation._over_members(T._toy_run(spec))
tasks, eps = evaluation.episode_plan([0, 1, 2], 3)
inits = (eps.astype(np.float32) - 1) / 4
keys = evaluation.episode_keys(7001, tasks, eps)
consts = (evaluation.AgentArrays(
    policy_params=evaluation.stack_params([{"w": jnp.float32(w)} for w in (0.3, 1.0)]),
    progress_params=jnp.float32(1.5), interface_code=jnp.array([2, 0], jnp.int32),
    prompts=jnp.array([3, 5, 2]), norm_stats=jnp.float32(0.0)),)
one = evaluation.drive(jax.jit(run), consts, tasks, inits, keys, n_envs=4, lanes=1,
                       members=2)[0]
mesh = evaluation._mesh(4)
fn4 = jax.jit(evaluation.shard_batch(run, mesh, n_consts=1))
four = evaluation.drive(fn4, consts, tasks, inits, keys, n_envs=4, lanes=1, mesh=mesh,
                        members=2)[0]
for name in ("success", "steps", "final_stage", "advance_steps", "stage", "progress"):
    np.testing.assert_array_equal(getattr(one, name), getattr(four, name))
print("ok", one.success.shape)
'''
    # (the last line: importing the runner loads MuJoCo's MJX, which may print a notice first)
    assert run_on_cpu_devices(code, 4).strip().splitlines()[-1] == "ok (9, 2)"


# ----------------------------------------------------------------------------- real env


@pytest.fixture(scope="module")
def real_setup():
    from model_fixtures import real_env_setup

    return real_env_setup(3, max_steps=32)  # short episodes


@pytest.mark.slow
def test_real_env_members_equal_single_checkpoint_evaluations(real_setup):
    cfg, scene, pols, prog, prompts, ns = real_setup
    interfaces = ["stage_state", "original", "taskctx"]
    shared = evaluation.Agent(policy_params=None, progress_params=prog, interface=None,
                              prompts=prompts, norm_stats=ns)
    alone = [evaluation.evaluate(scene, shared._replace(policy_params=evaluation.stack_params([p]),
                                                        interface=[i]), cfg,
                                 tasks=(0,), episodes=2, n_envs=2)[0]
             for p, i in zip(pols, interfaces)]  # each the group of one
    lines = []
    many = evaluation.evaluate(
        scene, shared._replace(policy_params=evaluation.stack_params(pols), interface=interfaces),
        cfg, tasks=(0,), episodes=2, n_envs=2, log=lines.append)
    assert len(many) == 3
    for a, m in zip(alone, many):
        assert m.interface == a.interface and m.rollout_seed == a.rollout_seed
        for name in ("task_id", "episode", "init_state", "num_stages") + FIELDS:
            np.testing.assert_array_equal(getattr(m, name), getattr(a, name), err_msg=name)
        # The first query sees the same physics up to rounding; later ones drift as rounding
        # differences grow through the contacts, as much as between two `lanes` widths of one
        # checkpoint (up to 0.015 measured on CPU at these settings).
        np.testing.assert_allclose(m.progress[:, 0], a.progress[:, 0], atol=1e-5)
        np.testing.assert_allclose(m.progress, a.progress, atol=0.05)
    # The members differ (different params and interfaces), so a mix-up would show.
    assert any(not np.array_equal(alone[0].progress, a.progress, equal_nan=True)
               for a in alone[1:])
    assert lines[-1].startswith("[eval x3] 6/6 episodes")
    with pytest.raises(InputError, match="stack one checkpoint per interface"):
        evaluation.evaluate(
            scene, shared._replace(policy_params=evaluation.stack_params(pols[:2]),
                                   interface=interfaces), cfg, tasks=(0,), episodes=1)


def test_evaluations_take_one_agent_and_say_what_is_wrong_with_it():
    """The evaluated checkpoint travels as one `Agent`; a bare params dict, a code for a name,
    or members with a single interface name (which would iterate its letters), is refused on
    the host."""
    cfg = C.get_preset("smoke")
    with pytest.raises(InputError, match="rollout.evaluation.Agent"):
        evaluation.evaluate(None, {"w": 1.0}, cfg)
    one = evaluation.Agent(policy_params={"w": jnp.ones(2)}, progress_params=None,
                           interface="original", prompts=None, norm_stats=None)
    with pytest.raises(InputError, match="sequence of M interface names"):
        evaluation.evaluate(None, one, cfg)  # one checkpoint is a group of one: [name]
    stacked = one._replace(policy_params=evaluation.stack_params([one.policy_params]))
    with pytest.raises(InputError, match="takes interface names.*got 2"):  # a code is not a name
        evaluation.evaluate(None, stacked._replace(interface=[2]), cfg)
    with pytest.raises(InputError, match="stack one checkpoint per interface"):
        evaluation.run_episodes(None, stacked._replace(interface=["original"] * 3), cfg,
                                [0], [0])


# ----------------------------------------------------------------------------- config


def test_eval_group_config_values_and_validation():
    assert C.get_preset("paper").rollout.eval_group == "all"
    assert C.get_preset("smoke").rollout.eval_group == "cell"
    assert C.get_preset("cpu").rollout.eval_group == "cell"
    for good in C.EVAL_GROUPS:
        assert C.override(C.get_preset("smoke"), [f"rollout.eval_group={good}"]).rollout \
            .eval_group == good
    with pytest.raises(ConfigError, match="rollout.eval_group 'pairs'.*cell, seed, all"):
        C.override(C.get_preset("smoke"), ["rollout.eval_group=pairs"])
    with pytest.raises(ConfigError, match="eval_group"):
        C.RolloutConfig(eval_group="Cell")
    d = C.to_dict(C.get_preset("paper"))
    assert C.from_dict(d).rollout.eval_group == "all"
    d["rollout"]["eval_group"] = "everything"
    with pytest.raises(ConfigError, match="eval_group"):
        C.from_dict(d)


# ----------------------------------------------------------------------------- runner


def _with_group(cfg, group):
    return dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, eval_group=group))


def test_eval_group_is_part_of_the_eval_key_only():
    cfg = C.get_preset("smoke")
    runners = {g: Runner(_with_group(cfg, g), RunOptions(out=Path("x"))) for g in C.EVAL_GROUPS}
    cell = At("direct", 202, "taskctx")
    keys = {g: r.key("eval", cell) for g, r in runners.items()}
    assert len({art.hash_key(k) for k in keys.values()}) == 3
    assert "group" not in keys["cell"]["extra"]
    assert keys["seed"]["extra"]["group"] == [[202, i] for i in C.INTERFACES]
    assert keys["all"]["extra"]["group"] == [[s, i] for s in cfg.train.seeds for i in C.INTERFACES]
    # The cell key is what it was before eval_group existed (cached cell evaluations stay).
    assert "eval_group" not in keys["cell"]["config"]["rollout"]
    # The checkpoints are the same whatever the evaluation grouping.
    for step in ("direct", "continuation"):
        assert len({art.hash_key(r.key("finetune", At(step, 202, "taskctx")))
                    for r in runners.values()}) == 1
    # Membership: from the config alone (a narrower interface selection is another program).
    assert groups.eval_group(runners["seed"].cfg, "direct", 101, "original") == [
        (101, i) for i in C.INTERFACES]
    narrow = Runner(_with_group(dataclasses.replace(cfg, interfaces=("original", "taskctx")),
                                "seed"), RunOptions(out=Path("x")))
    assert narrow.key("eval", cell) != keys["seed"]


def _fake_records(seed, interface):
    """EpisodeRecords of 2 episodes whose outcome encodes the cell."""
    code = C.INTERFACES.index(interface)
    ok = np.array([seed % 2 == 1, code == 1])
    return evaluation.EpisodeRecords(
        task_id=np.zeros(2, np.int32), episode=np.arange(2, dtype=np.int32),
        init_state=np.arange(2, dtype=np.int32), success=ok,
        steps=np.array([10 + code, 20], np.int32), final_stage=np.ones(2, np.int32),
        num_stages=np.full(2, 5, np.int32), advance_steps=np.full((2, 5), -1, np.int32),
        progress=np.zeros((2, 4), np.float32), stage=np.ones((2, 4), np.int32),
        interface=code, rollout_seed=7001)


@pytest.fixture
def grouped_runner(tmp_path, monkeypatch):
    """A runner with eval_group=seed whose checkpoints 'exist' and whose grouped evaluation is
    recorded instead of run (the real program is pinned by the slow test above)."""
    calls = []

    def fake_run_eval(src, inputs, interfaces, *, label, log, devices):
        members = list(zip(inputs.params, interfaces))
        calls.append(members)
        return [_fake_records(s, i) for s, i in members], 1.0

    monkeypatch.setattr(jobs, "run_eval", fake_run_eval)
    # the checkpoints' "params" are their seeds, so the fake knows each member
    monkeypatch.setattr(jobs, "cell_inputs", lambda src, ckpts, progress: jobs.EvalInputs(
        None, None, [int(Path(p).parts[-3]) for p in ckpts], None, []))
    # the checkpoints, the progress model and the source check (an evaluation too, run before
    # the cells, with its own tests) exist: their folders are published empty
    skip_steps(monkeypatch, "finetune", "progress", "source_quality", "demos", "pretrain")
    cfg = _with_group(C.get_preset("smoke"), "seed")

    def make(**kw):
        r = Runner(cfg, RunOptions(out=tmp_path, only="eval", **kw), stream=open(os.devnull, "w"))
        for s, i in groups.cells(cfg, "direct"):  # (--only eval: made before, never here)
            folder = r.folder("finetune", At("direct", s, i))
            if not folder.is_dir():
                folder.mkdir(parents=True)
                art.mark_done(folder, r.key("finetune", At("direct", s, i)), step="train")
        return r

    return make, calls


def test_runner_evaluates_a_group_once_and_publishes_every_cell(grouped_runner):
    make, calls = grouped_runner
    r = make()
    out = r.run_arrangement("direct")
    seeds = r.cfg.train.seeds
    assert calls == [[(s, i) for i in C.INTERFACES] for s in seeds]  # one program per seed
    for s in seeds:
        for i in C.INTERFACES:
            folder = r.folder("eval", At("direct", s, i))
            key = r.key("eval", At("direct", s, i))
            assert art.check_complete(folder, key)
            rows = list(csv.DictReader(open(folder / "episodes.csv")))
            exp = _fake_records(s, i)
            assert [int(x["success"]) for x in rows] == exp.success.astype(int).tolist()
            assert [int(x["steps"]) for x in rows] == exp.steps.tolist()
            assert {x["interface"] for x in rows} == {i}
    assert (out / "episodes.csv").is_file() and (out / "table.md").is_file()
    # A rerun reuses every cell; a missing cell reruns its whole group, publishing only it.
    calls.clear()
    make().run_arrangement("direct")
    assert calls == []
    victim = r.folder("eval", At("direct", seeds[1], "taskctx"))
    before = (r.folder("eval", At("direct", seeds[1], "original")) / art.DONE).read_text()
    shutil.rmtree(victim)
    make().run_arrangement("direct")
    assert calls == [[(seeds[1], i) for i in C.INTERFACES]]
    assert art.check_complete(victim, r.key("eval", At("direct", seeds[1], "taskctx")))
    assert (r.folder("eval", At("direct", seeds[1], "original")) / art.DONE).read_text() == before
