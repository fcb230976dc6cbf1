"""The oracle pointer: stage predicates (rollout/oracle.py), the loop's second pointer, the
option's plumbing (config, CLI, CSV column).

Fast tests pin the predicates on hand-made privileged states and the loop on a toy env whose
advance steps are computed by hand; the slow test drives the scripted experts through every
task and checks that the oracle walks through each annotation set's stages in order, close to
the stage boundaries the experts tag.
"""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax.experiment.steps import At
from stagejax import config as C
from stagejax.data.stages import ANNOTATION_SETS, K_MAX
from stagejax.errors import ConfigError, InputError
from stagejax.rollout import csv as ecsv
from stagejax.rollout import loop, oracle
from stagejax.sim.tasks import REGIONS, TASKS

# ----------------------------------------------------------------------------- tables


def test_every_libero_goal_term_not_holding_at_start_ends_some_study_stage():
    # LIBERO's goal is the conjunction of its terms; the study's stages are the subgoals, so
    # each term must be some stage's predicate -- except a term LIBERO's start state already
    # satisfies (task 8's stove is on at the start: TASKS[8].init_fixture_q).
    for t, task in enumerate(TASKS):
        used = {c[1] for conds in oracle.STAGE_CONDITIONS["study"][t] for c in conds
                if c[0] == "goal"}
        start_true = {j for j, term in enumerate(task.goal)
                      if term[0] == "TurnOn" and task.init_fixture_q.get(term[1]) == "on"}
        assert used | start_true == set(range(len(task.goal))), t
        assert not used & start_true, t


def test_tables_have_one_predicate_per_stage_but_the_retract():
    for name, table in oracle.STAGE_CONDITIONS.items():
        aset = ANNOTATION_SETS[name]
        kind, _ = oracle.condition_table(name)
        for t in range(10):
            k_tau = aset.num_stages(t)
            assert len(table[t]) == k_tau - 1
            assert (kind[t, k_tau - 1:] == oracle.NEVER).all()  # retract and beyond
            assert (kind[t, :k_tau - 1] != oracle.NEVER).all()
            for phrase, conds in zip(aset.phrases[t], table[t]):
                # a "Pick up X" stage ends with X held; a "Place X" stage with X released
                if phrase.startswith("Pick up"):
                    assert [c[0] for c in conds] == ["held"], (name, t, phrase)
                elif phrase.startswith("Place"):
                    assert "released" in [c[0] for c in conds], (name, t, phrase)
    with pytest.raises(ConfigError, match="no oracle stage predicates"):
        oracle.condition_table("bogus")


def _priv(eef=(0.0, 0.0, 0.0), attached=-1, region=None):
    """A hand-made Privileged with just the fields the predicates (and experts.make_view) read."""
    lo = np.full((len(REGIONS), 3), 10.0, np.float32)
    hi = np.full((len(REGIONS), 3), 11.0, np.float32)
    if region is not None:
        name, (rlo, rhi) = region
        lo[REGIONS.index(name)], hi[REGIONS.index(name)] = rlo, rhi
    return SimpleNamespace(
        eef_pos=jnp.asarray(eef, jnp.float32), eef_quat=jnp.array([1.0, 0, 0, 0]),
        attached=jnp.int32(attached), region_lo=jnp.asarray(lo), region_hi=jnp.asarray(hi),
        fixture_q=jnp.zeros(5), fixture_pos=jnp.zeros((5, 3)), slot_center=jnp.zeros((8, 3)),
        slot_pos=jnp.zeros((8, 3)), slot_mat=jnp.tile(jnp.eye(3), (8, 1, 1)))


def _holds(set_name, task, k, goal, priv):
    kind, arg = oracle.condition_table(set_name)
    return bool(oracle.stage_holds(kind, arg, jnp.int32(task), jnp.int32(k),
                                   jnp.asarray(goal, bool), priv))


def test_place_stage_needs_the_goal_term_and_the_object_released():
    soup = TASKS[0].slot_of("alphabet_soup_1")
    free, held = _priv(attached=-1), _priv(attached=soup)
    assert _holds("study", 0, 1, [1, 0, 1], free)
    assert not _holds("study", 0, 1, [1, 0, 1], held)  # In(...) holds but still in the hand
    assert not _holds("study", 0, 1, [0, 1, 1], free)  # the other object's term
    assert _holds("study", 0, 2, [0, 1, 1], free)
    assert not _holds("study", 0, 3, [1, 1, 1], free)  # the retract never completes
    # task 3: the bowl's stage is goal term 1 (In drawer), the drawer's is term 0 (Close)
    assert _holds("study", 3, 1, [0, 1, 1], free) and not _holds("study", 3, 1, [1, 0, 1], free)
    assert _holds("study", 3, 2, [1, 0, 1], free)


def test_fine_pick_stage_holds_when_the_grasp_assist_holds_the_object():
    soup, sauce = TASKS[0].slot_of("alphabet_soup_1"), TASKS[0].slot_of("tomato_sauce_1")
    assert _holds("fine", 0, 1, [0, 0, 1], _priv(attached=soup))
    assert not _holds("fine", 0, 1, [0, 0, 1], _priv(attached=sauce))
    assert not _holds("fine", 0, 1, [0, 0, 1], _priv(attached=-1))
    assert _holds("fine", 0, 3, [1, 0, 1], _priv(attached=sauce))


def test_fine_microwave_withdraw_and_door_approach_use_the_grip_site():
    box = ("microwave_heating", ((0.0, 0.0, 0.0), (0.2, 0.2, 0.2)))
    inside, outside = (0.1, 0.1, 0.1), (0.1, -0.05, 0.1)
    assert not _holds("fine", 9, 3, [1, 0, 1], _priv(eef=inside, region=box))
    assert _holds("fine", 9, 3, [1, 0, 1], _priv(eef=outside, region=box))
    from stagejax.data import experts

    door = np.asarray(experts.make_view(_priv()).points[experts.P_DOOR_APPROACH])
    assert _holds("fine", 9, 4, [1, 0, 1], _priv(eef=door + [0.02, 0, 0]))
    assert not _holds("fine", 9, 4, [1, 0, 1], _priv(eef=door + [0.04, 0, 0]))
    assert _holds("fine", 9, 5, [1, 1, 1], _priv()) and not _holds("fine", 9, 5, [1, 0, 1], _priv())


# ----------------------------------------------------------------------------- the loop


def _toy(stage_holds=True):
    # x never reaches a goal; the oracle's stage k holds from control step 20 k on.
    env = loop.EnvFns(
        reset=lambda task_id, init: {"n": jnp.int32(0), "x": jnp.float32(init)},
        step=lambda s, a: {"n": s["n"] + 1, "x": s["x"] + 0.0 * a[0]},
        observe=lambda s: {"n": s["n"]},
        success=lambda s: s["x"] > 1.0,
        stage_holds=(lambda s, task_id, k, terms: s["n"] >= 20 * k) if stage_holds else None)
    agent = loop.AgentFns(act=lambda obs, task_id, k, key: jnp.zeros((8, 7)),
                          progress=lambda obs, task_id, k: jnp.float32(0.0))
    return env, agent


def _run(pointer, stage_holds=True):
    env, agent = _toy(stage_holds)
    spec = loop.LoopSpec(max_steps=96, wait_steps=0, k_max=6, pointer=pointer)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(1))
    fn = jax.jit(lambda t, i, k: loop.run_batch(env, agent, spec, jnp.array([3, 5]), t, i, k))
    return jax.tree_util.tree_map(np.asarray, fn(jnp.array([1], jnp.int32), jnp.zeros(1), keys))


# By hand: queries at t = 0, 8, ...; stage k holds from t = 20k; 15 frames in a stage first.
# Stage 1 -> t=24 (n 24 >= 20), stage 2 -> t=40 (16 frames), stage 3 -> t=64 (n >= 60 at the
# first query after 56), stage 4 -> t=80; K = 5 stops it. A request uses the k of the
# previous query's update.
ORACLE_ADVANCES = [24, 40, 64, 80, -1]
ORACLE_TRACE = [1, 1, 1, 1, 2, 2, 3, 3, 3, 4, 4, 5]


def test_learned_pointer_records_the_oracle_stage_beside_it():
    r = _run("learned")
    assert r.stage[0].tolist() == [1] * 12 and r.final_stage.tolist() == [1]  # p_hat 0
    assert r.true_stage[0].tolist() == ORACLE_TRACE
    assert r.true_advance_steps[0].tolist() == ORACLE_ADVANCES
    assert np.isfinite(r.progress[0]).all()


def test_oracle_pointer_is_the_pointer_the_interfaces_see():
    r = _run("oracle")
    assert r.stage[0].tolist() == ORACLE_TRACE  # the k each act() request got
    assert r.advance_steps[0].tolist() == ORACLE_ADVANCES and r.final_stage.tolist() == [5]
    assert np.isnan(r.progress[0]).all()  # no progress model


def test_oracle_needs_stage_predicates_and_learned_without_them_records_none():
    with pytest.raises(ConfigError, match="stage_holds"):
        _run("oracle", stage_holds=False)
    assert (_run("learned", stage_holds=False).true_stage == -1).all()
    with pytest.raises(ConfigError, match="learned or oracle"):
        loop.LoopSpec(pointer="bogus")


# ----------------------------------------------------------------------------- plumbing


def test_pointer_option_config_cli_and_eval_key():
    with pytest.raises(ConfigError, match="rollout.pointer 'x'"):
        C.RolloutConfig(pointer="x")
    from stagejax.experiment import steps
    from stagejax.run import build_parser, resolve_config

    assert "pointer" in steps.get("eval").spec(())["rollout"]  # oracle cells never reuse learned ones
    args = build_parser().parse_args(["direct", "--preset", "smoke", "--pointer", "oracle"])
    assert resolve_config(args).rollout.pointer == "oracle"
    args = build_parser().parse_args(["direct", "--preset", "smoke"])
    assert resolve_config(args).rollout.pointer == "learned"
    assert loop.LoopSpec.from_config(C.override(C.get_preset("smoke"), [
        "rollout.pointer=oracle"])).pointer == "oracle"


def test_runner_puts_oracle_cells_beside_learned_ones(tmp_path):
    from stagejax.experiment.runner import RunOptions, Runner

    cfg = C.get_preset("smoke")
    learned = Runner(cfg, RunOptions(out=tmp_path))
    orc = Runner(C.override(cfg, ["rollout.pointer=oracle"]), RunOptions(out=tmp_path))
    assert learned.folder("eval", At("direct", 101, "original")).name == "eval"
    assert orc.folder("eval", At("direct", 101, "original")).name == "eval-oracle"
    assert orc.folder("finetune", At("direct", 101, "original")) == learned.folder("finetune", At(
        "direct", 101, "original"))  # same checkpoint


def test_csv_pointer_column_and_older_csvs(tmp_path):
    from stagejax.rollout.evaluation import EpisodeRecords

    rec = EpisodeRecords(
        task_id=np.array([5], np.int32), episode=np.array([0], np.int32),
        init_state=np.array([0], np.int32), success=np.array([False]),
        steps=np.array([520], np.int32), final_stage=np.array([1], np.int32),
        num_stages=np.array([2], np.int32), advance_steps=np.full((1, K_MAX - 1), -1, np.int32),
        progress=np.zeros((1, 65), np.float32), stage=np.ones((1, 65), np.int32), interface=0,
        rollout_seed=7001, pointer=np.asarray("oracle"))  # as records.npz gives it back
    assert rec.pointer == "oracle" and (rec.true_stage == -1).all()
    (row,) = ecsv.records_to_rows(rec, arrangement="direct", run=1, train_seed=101)
    back = ecsv.read_rows(ecsv.write_rows(tmp_path / "e.csv", [row]))
    assert back[0]["pointer"] == "oracle"
    # a CSV of the goal-term format (/2, before the pointer column) reads as learned
    old = tmp_path / "old.csv"
    old.write_text(",".join(ecsv.GOAL_COLUMNS) + "\n"
                   "direct,original,1,101,0,t,0,0,0,520,1,5,,7001,,\n")
    assert ecsv.read_rows(old)[0]["pointer"] == "learned"
    bad = ecsv.write_rows(tmp_path / "bad.csv", [{**row, "pointer": "psychic"}])
    with pytest.raises(InputError, match="bad.csv:2: pointer must be one of"):
        ecsv.read_rows(bad)


# ----------------------------------------------------------------------------- expert walk


@pytest.fixture(scope="module")
def expert_walk():
    """Every task's scripted expert (canonical order) from LIBERO's first evaluation state,
    with every stage predicate of both sets evaluated at each step (one compile)."""
    from stagejax import sim
    from stagejax.data import experts as X
    from stagejax.rollout.evaluation import _goal_vector

    cfg = C.get_preset("smoke")
    scene = sim.build_scene(cfg.sim)
    plans = X.build_plans(scene)
    tables = {n: oracle.condition_table(n) for n in oracle.STAGE_CONDITIONS}
    steps = 300  # every expert ends its subgoals well before (<= ~160 steps from these states)

    def one(task_id, init, key):
        s0 = sim.reset(scene, task_id, init)
        e0 = X.init(plans, task_id, key, sim.privileged(scene, s0), X.expert_params(cfg.data))

        def body(c, _):
            s, e = c
            priv = sim.privileged(scene, s)
            terms = _goal_vector(sim.success(scene, s))
            holds = jnp.stack([jnp.stack([oracle.stage_holds(*tables[n], task_id, k, terms, priv)
                                          for k in range(1, K_MAX + 1)]) for n in tables])
            a, e1, k, _ = X.act(plans, task_id, e, priv)
            return (sim.step(scene, s, a), e1), (holds, k, terms.all())

        return jax.lax.scan(body, (s0, e0), None, length=steps)[1]

    inits = jax.tree.map(lambda *xs: jnp.stack(xs), *[
        jax.tree.map(lambda x: x[0], sim.libero_init_states(scene, t)) for t in range(10)])
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(10))
    holds, fine_k, success = jax.jit(jax.vmap(one))(jnp.arange(10, dtype=jnp.int32), inits, keys)
    return list(tables), np.asarray(holds), np.asarray(fine_k), np.asarray(success)


def _oracle_walk(holds_k, k_tau, length, stride=8, min_frames=15):
    """The oracle's advance steps from per-step predicate values holds_k[t, k-1], queried at
    t = 0, stride, ... with at least min_frames steps in a stage (numpy, independent of JAX)."""
    k, frames, adv = 1, 0, []
    for t in range(0, length, stride):
        if k < k_tau and frames >= min_frames and holds_k[t, k - 1]:
            k, frames = k + 1, 0
            adv.append(t)
        frames += stride
    return adv


@pytest.mark.slow
@pytest.mark.parametrize("set_name", ["study", "subgoal", "fine"])
def test_oracle_walks_the_experts_stages_in_order(expert_walk, set_name):
    names, holds, fine_k, success = expert_walk
    aset = ANNOTATION_SETS[set_name]
    for t in range(10):
        k_tau = aset.num_stages(t)
        tagged = aset.stage_sequence(t, fine_k[t])  # the expert's stage per step in this set
        boundaries = (np.flatnonzero(np.diff(tagged)) + 1).tolist()
        first_success = int(np.argmax(success[t]))
        assert success[t].any(), t
        adv = _oracle_walk(holds[t, :, names.index(set_name)], k_tau, len(tagged))
        # The closed loop ends at the first success, where the last subgoal's stage ends:
        # the oracle must be in that stage by then, having walked every earlier one in order.
        before = [a for a in adv if a <= first_success]
        assert len(before) >= k_tau - 2, (set_name, t, adv, boundaries, first_success)
        # Task 5's book rests below LIBERO's caddy region once released (In holds only while
        # it is lowered in the hand), so its retract is never entered; every other task's is.
        if t != 5:
            assert len(adv) == k_tau - 1, (set_name, t, adv, boundaries)
        # Each advance lies near the stage boundary the expert tagged (a query every 8 steps;
        # the predicate holds a few steps before the expert's back-off ends).
        for a, b in zip(adv, boundaries):
            assert -24 <= a - b <= 16, (set_name, t, adv, boundaries)


@pytest.mark.slow
def test_real_env_learned_records_the_true_stage_and_oracle_drives_the_pointer():
    from model_fixtures import real_env_setup

    from stagejax.rollout import evaluation

    cfg, scene, pols, prog, prompts, ns = real_env_setup(1, max_steps=48)
    cfg = C.override(cfg, ["data.annotations=fine"])  # the fixture's prompts are the fine set
    agent = evaluation.Agent(policy_params=evaluation.stack_params(pols[:1]),
                             progress_params=prog, interface=["stage_state"], prompts=prompts,
                             norm_stats=ns)
    recs = {p: evaluation.evaluate(scene, agent, C.override(cfg, [f"rollout.pointer={p}"]),
                                   tasks=(0,), episodes=2, n_envs=2)[0] for p in C.POINTERS}
    learned, orc = recs["learned"], recs["oracle"]
    assert learned.pointer == "learned" and orc.pointer == "oracle"
    live = learned.stage > 0
    assert live.any() and (learned.true_stage[live] >= 1).all()
    assert (learned.true_stage[~live] == 0).all()
    assert (orc.stage == orc.true_stage).all() and np.isnan(orc.progress).all()
    assert (orc.advance_steps == orc.true_advance_steps).all()
    rows = ecsv.records_to_rows(orc, arrangement="direct", run=1, train_seed=101)
    assert {r["pointer"] for r in rows} == {"oracle"}
    # prompts of the fine set with the study's annotation: no oracle for those stages
    with pytest.raises(ConfigError, match="stage counts differ"):
        evaluation.evaluate(scene, agent,
                            C.override(cfg, ["data.annotations=study", "rollout.pointer=oracle"]),
                            tasks=(0,), episodes=1, n_envs=1)


@pytest.mark.slow
def test_oracle_pointer_through_the_smoke_protocol(tmp_path):
    """`direct --pointer oracle` then the learned default on the same folder: the checkpoints
    are shared, both pointers' cells land in one episodes.csv, and the report shows both."""
    import csv
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": str(tmp_path / "jax"),
           "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    for extra in (["--pointer", "oracle"], []):
        proc = subprocess.run([sys.executable, "-m", "stagejax.run", "direct", "--preset",
                               "smoke", "--out", str(out), *extra], env=env,
                              capture_output=True, text=True, timeout=2400)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    smoke = C.get_preset("smoke")
    with open(out / "direct" / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    per_pointer = (len(smoke.train.seeds) * len(smoke.interfaces) * len(smoke.rollout.tasks)
                   * smoke.rollout.episodes_per_task)
    assert sorted({r["pointer"] for r in rows}) == ["learned", "oracle"]
    assert sum(r["pointer"] == "oracle" for r in rows) == per_pointer
    assert sum(r["pointer"] == "learned" for r in rows) == per_pointer
    seed = smoke.train.seeds[0]
    assert (out / "direct" / str(seed) / "original" / "eval-oracle" / "episodes.csv").is_file()
    text = (out / "direct" / "report.md").read_text()
    assert "Pointer source" in text and "Pointer diagnostics" in text
