"""Contract: a task is one record (`stagejax.task_registry.TaskSpec`) and every per-task table
derives from it; an eleventh task, written as one record, reaches the annotation sets, the
oracle's stage predicates, the simulator (its own row of the scene's task table, set in its
LIBERO scene's row, judged by its own goal) and the scripted expert.

The eleventh task is a variant of LIBERO-10's task 2 scene (KITCHEN_SCENE3: stove, moka pot,
frying pan): "put the moka pot on the stove" without the stove's button. Its expected values
come from facts independent of the derivation: LIBERO's files (the instructions in benchmark
order), task 2's own record and plan (the variant is task 2 without its first stage), and
the simulator's goal term (slow test: the pot ends on the burner by LIBERO's On predicate).
The sim keeps one scene row per LIBERO scene: the variant adds no row, only its task.
"""

import dataclasses
import json
import os
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax import task_registry
from stagejax.data import stages
from stagejax.errors import UnknownTaskError
from stagejax.rollout import oracle
from stagejax.sim import tasks as sim_tasks
from stagejax.task_registry import Stage, TaskSpec, step

LIBERO = Path(sim_tasks.__file__).parent / "data" / "libero10.json"
MOKA = "moka_pot_1"
VARIANT = TaskSpec(
    "put the moka pot on the stove", layout=2,
    goal=(("OnRegion", MOKA, "stove_cook"),),
    fine=(Stage("Pick up the moka pot", (("held", MOKA),)),
          Stage("Place the moka pot on the stove", (("goal", 0), ("released", MOKA)))),
    subgoal=(Stage("Place the moka pot on the stove", (("goal", 0), ("released", MOKA)), (1, 2)),),
    plan=(step("onto_stove", MOKA, clear=0.12, xy_noise=0.02),),
    name="KITCHEN_SCENE3_put_the_moka_pot_on_the_stove")
ELEVEN = (*sim_tasks.TASKS, sim_tasks.place_task(VARIANT, 10))


# ----------------------------------------------------------------------------- the registry


def test_the_registry_is_libero10_in_benchmark_order_and_sizes_every_table():
    libero = json.loads(LIBERO.read_text())["tasks"]
    assert len(task_registry.TASKS) == task_registry.NUM_TASKS == sim_tasks.NUM_TASKS \
        == len(libero) == 10
    assert [t.language for t in task_registry.TASKS] == [t["language"] for t in libero]
    assert [t.spec for t in sim_tasks.TASKS] == list(task_registry.TASKS)
    for name, aset in stages.ANNOTATION_SETS.items():
        assert len(aset.phrases) == len(aset.groups) == len(oracle.STAGE_CONDITIONS[name]) == 10
    assert len(stages.STAGE_PHRASES) == len(stages.NUM_STAGES) == 10
    # each record's fine split is what its plan steps cover, plus the retract
    from stagejax.data.experts.plans import STEPS

    for t in task_registry.TASKS:
        assert len(t.fine_stages) == sum(STEPS[s.kind].stages for s in t.plan) + 1, t.language


_ELEVENTH_RECORD = """
TASKS = (*TASKS, TaskSpec(
    "put the moka pot on the stove", layout=2,
    goal=(("OnRegion", "moka_pot_1", "stove_cook"),),
    fine=(Stage("Pick up the moka pot", (("held", "moka_pot_1"),)),
          Stage("Place the moka pot on the stove", (("goal", 0), ("released", "moka_pot_1")))),
    subgoal=(Stage("Place the moka pot on the stove", (("goal", 0), ("released", "moka_pot_1")),
                   (1, 2)),),
    plan=(step("onto_stove", "moka_pot_1", clear=0.12, xy_noise=0.02),),
    name="KITCHEN_SCENE3_put_the_moka_pot_on_the_stove"))
"""
_ELEVEN_CHECKS = """
from stagejax import config, run, task_registry
from stagejax.data import stages
from stagejax.rollout import evaluation
from stagejax.sim import tasks as sim_tasks

assert task_registry.NUM_TASKS == len(sim_tasks.TASKS) == 11
assert config.DataConfig().tasks == config.RolloutConfig().tasks == tuple(range(11))
assert run.parse_tasks("10") == (10,) and evaluation._check_task(10) == 10
assert all(len(s.phrases) == 11 for s in stages.ANNOTATION_SETS.values())
print("eleven")
"""


def _run_with_eleven(root: Path):
    """The package copied under `root` with one record appended to task_registry.TASKS and
    nothing else changed; the checks run there in a fresh interpreter."""
    import shutil
    import subprocess
    import sys

    pkg = Path(task_registry.__file__).parent
    shutil.copytree(pkg, root / "stagejax", ignore=shutil.ignore_patterns("__pycache__"))
    reg = root / "stagejax" / "task_registry.py"
    count = "\nNUM_TASKS = len(TASKS)"
    assert reg.read_text().count(count) == 1
    reg.write_text(reg.read_text().replace(count, _ELEVENTH_RECORD + count))
    return subprocess.run([sys.executable, "-c", _ELEVEN_CHECKS], cwd=root, text=True,
                          capture_output=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(root), "JAX_PLATFORMS": "cpu"})


def test_an_eleventh_record_in_the_registry_needs_nothing_else(tmp_path):
    """Issue 33: the task count is the registry's alone. Every layer's count follows one
    appended record and nothing else: config's tasks, the CLI's and the evaluation's checks
    and the annotation sets all see eleven tasks (no other module keeps a count of its own)."""
    done = _run_with_eleven(tmp_path / "eleven")
    assert done.returncode == 0 and "eleven" in done.stdout, done.stderr[-2000:]


def test_the_variant_is_placed_in_task_2s_scene():
    v, two = ELEVEN[10], sim_tasks.TASKS[2]
    assert (v.index, v.layout, v.name) == (10, 2, VARIANT.name)
    assert (v.objects, v.slots, v.fixtures, v.scene) == (two.objects, two.slots, two.fixtures, two.scene)
    assert v.goal == (two.goal[1],)  # LIBERO's On(moka_pot_1, flat_stove_1_cook_region)
    assert sim_tasks.libero_goal_name(v, v.goal[0]) == "On(moka_pot_1,flat_stove_1_cook_region)"
    # one scene row per LIBERO-10 scene, whatever the tasks: the variant adds none
    libero = json.loads(LIBERO.read_text())["tasks"]
    assert [r.name for r in sim_tasks.SCENE_ROWS] == [t["name"] for t in libero]
    assert sim_tasks.SCENE_ROWS[2].objects == two.objects


def test_the_sim_task_table_maps_each_task_to_its_scene_row_and_goal():
    """The default table is the study's ten (ids 0..9, each in its own LIBERO scene) then the
    corpus's sub-tasks; the goal rows are each task's own terms (LIBERO's predicates by kind:
    In 1, OnObj 2, OnRegion 3, Close 5, TurnOn 6)."""
    table = sim_tasks.ALL_TASKS
    assert [t.index for t in table] == list(range(len(table)))
    assert [t.layout for t in table[:10]] == list(range(10))
    assert len(table) > 10 and all(t.spec.name for t in table[10:])
    rows = sim_tasks.goal_table(ELEVEN)
    regions = sim_tasks.REGIONS
    moka = sim_tasks.TASKS[2].slot_of(MOKA)
    assert rows[2].tolist() == [[6, 3, 0], [3, moka, regions.index("stove_cook")], [0, 0, 0]]
    assert rows[10].tolist() == [[3, moka, regions.index("stove_cook")], [0, 0, 0], [0, 0, 0]]
    bowl = sim_tasks.TASKS[3].slot_of("akita_black_bowl_1")
    assert rows[3].tolist() == [[5, 2, 0], [1, bowl, regions.index("cabinet_bottom")], [0, 0, 0]]


def test_a_record_that_names_what_its_scene_lacks_fails_on_the_host():
    with pytest.raises(UnknownTaskError, match="task 10 has no object 'moka_pot_2'"):
        sim_tasks.place_task(_replace(goal=(("OnRegion", "moka_pot_2", "stove_cook"),)), 10)
    with pytest.raises(UnknownTaskError, match="no region 'sink'"):
        sim_tasks.place_task(_replace(goal=(("In", MOKA, "sink"),)), 10)
    with pytest.raises(UnknownTaskError, match="not 'put the moka pot on the stove'"):
        sim_tasks.place_task(_replace(name=None), 10)  # no name: must be LIBERO's task 2 itself
    with pytest.raises(ValueError, match="goal term"):
        _replace(goal=(("On", MOKA),))


def _replace(**kw):
    return dataclasses.replace(VARIANT, **kw)


# ----------------------------------------------------------------------------- annotation sets


def test_the_variant_reaches_every_annotation_set():
    sets = stages.annotation_sets(tuple(t.spec for t in ELEVEN))
    for name, aset in sets.items():  # the ten tasks are untouched
        assert aset.phrases[:10] == stages.ANNOTATION_SETS[name].phrases, name
        assert aset.groups[:10] == stages.ANNOTATION_SETS[name].groups, name
    fine, sub, study = sets["fine"], sets["subgoal"], sets["study"]
    assert fine.phrases[10] == ("Pick up the moka pot", "Place the moka pot on the stove", "Retract arms")
    assert sub.phrases[10] == study.phrases[10] == ("Place the moka pot on the stove", "Retract arms")
    # task 2's stages but its first (the button): same phrases, one fewer fine stage
    assert fine.phrases[10] == stages.FINE.phrases[2][1:]
    assert sub.phrases[10] == stages.SUBGOAL.phrases[2][1:]
    assert study.fine_to_stage(10).tolist() == [0, 1, 1, 2]
    np.testing.assert_array_equal(study.stage_sequence(10, [1, 1, 2, 2, 3]), [1, 1, 1, 1, 2])
    with pytest.raises(ValueError, match="annotation set 'study', task 10: groups"):
        stages.annotation_sets((*task_registry.TASKS, _replace(
            subgoal=(Stage("Place the moka pot on the stove", (), (2,)),))))


# ----------------------------------------------------------------------------- the oracle


def _priv(attached):
    """Just the Privileged fields the predicates (and the experts' view) read."""
    n = len(sim_tasks.REGIONS)
    return SimpleNamespace(
        eef_pos=jnp.zeros(3), eef_quat=jnp.array([1.0, 0, 0, 0]), attached=jnp.int32(attached),
        region_lo=jnp.full((n, 3), 10.0), region_hi=jnp.full((n, 3), 11.0), fixture_q=jnp.zeros(5),
        fixture_pos=jnp.zeros((5, 3)), slot_center=jnp.zeros((8, 3)), slot_pos=jnp.zeros((8, 3)),
        slot_mat=jnp.tile(jnp.eye(3), (8, 1, 1)))


def test_the_variant_reaches_the_oracle():
    moka = ELEVEN[10].slot_of(MOKA)
    for name in oracle.STAGE_CONDITIONS:
        kind, arg = oracle.condition_table(name, ELEVEN)
        ten = oracle.condition_table(name)
        np.testing.assert_array_equal(kind[:10], ten[0])
        np.testing.assert_array_equal(arg[:10], ten[1])
    kind, arg = oracle.condition_table("fine", ELEVEN)
    assert kind[10, 0, 0] == oracle.HELD and arg[10, 0, 0] == moka
    assert kind[10, 1, :2].tolist() == [oracle.GOAL, oracle.RELEASED] and arg[10, 1, 1] == moka
    assert (kind[10, 2:] == oracle.NEVER).all()  # the retract and beyond

    holds = jax.jit(lambda k, goal, att: oracle.stage_holds(kind, arg, 10, k, goal, _priv(att)))
    assert bool(holds(1, jnp.array([False]), moka))  # "Pick up": the pot in the hand
    assert not bool(holds(1, jnp.array([False]), -1))
    assert bool(holds(2, jnp.array([True]), -1))  # "Place": on the burner, let go
    assert not bool(holds(2, jnp.array([True]), moka)) and not bool(holds(2, jnp.array([False]), -1))
    assert not bool(holds(3, jnp.array([True]), -1))  # the retract never completes
    with pytest.raises(ValueError, match="task 10, stage 1: conditions"):
        oracle.condition_table("fine", (*ELEVEN[:10], sim_tasks.place_task(
            _replace(fine=(Stage("Pick up the moka pot", (("warm", MOKA),)), VARIANT.fine[1])), 10)))


# ----------------------------------------------------------------------------- the expert


@pytest.fixture(scope="module")
def scene():
    """The sim built for the eleven tasks: the variant is task 10 of its table."""
    from stagejax import sim
    from stagejax.config import get_preset

    return sim.build_scene(get_preset("smoke").sim, tasks=ELEVEN)


def test_the_variant_runs_as_its_own_task_in_task_2s_scene_row(scene):
    """Task 10 of the scene's table is set in scene row 2 (its model and numbers are row 2's,
    the same as task 2's), and the sim judges it by its own goal (one term), not task 2's."""
    from stagejax.sim import scene as scene_mod

    assert scene.tasks == ELEVEN and scene.task_layout.tolist() == list(range(10)) + [2]
    for a, b in zip(jax.tree.leaves(scene_mod.model_for_task(scene, 10)),
                    jax.tree.leaves(scene_mod.model_for_task(scene, 2))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    traced = jax.jit(lambda t: scene_mod.task_params_for(scene, t).fixture_pos)
    np.testing.assert_array_equal(traced(10), traced(2))
    assert not np.array_equal(traced(10), traced(3))
    assert scene.goal_table[10].tolist() == sim_tasks.goal_table(ELEVEN)[10].tolist()
    from stagejax import sim

    init = jax.tree.map(lambda x: x[0], sim.libero_init_states(scene, 10))
    np.testing.assert_array_equal(init.slot_pos, sim.libero_init_states(scene, 2).slot_pos[0])
    with pytest.raises(UnknownTaskError, match="0..10"):
        sim.libero_init_states(scene, 11)
    # the one region of our own (the corpus's scene-8 table spot) is valid in scene 8 alone,
    # its box where sim.tasks.EXTRA_SITES puts it (the table carries it: world frame)
    r = sim_tasks.REGIONS.index("table_spot")
    assert np.flatnonzero(np.asarray(scene.task_params.region_valid[:, r])).tolist() == [8]
    site = sim_tasks.EXTRA_SITES[8][0]
    np.testing.assert_allclose(np.asarray(scene.task_params.region_pos[8, r]), site["pos"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(scene.task_params.region_size[8, r]), site["size"], atol=1e-6)


def test_the_variants_plan_is_task_2s_without_the_button(scene):
    from stagejax.data.experts import plans as P

    lists, swappable = P.task_plans(scene, ELEVEN)
    assert len(lists) == 11 and swappable[10] is False
    mine, two = lists[10][0], lists[2][0]
    assert lists[10][1] == mine  # one order
    knob = sum(p.stage == 1 for p in two)
    assert len(mine) == len(two) - knob
    for a, b in zip(mine, two[knob:]):  # same moves, stages one earlier, retries re-based
        assert a.stage == b.stage - 1
        assert a.retry == (b.retry - knob if b.retry >= 0 else b.retry)
        assert dataclasses.replace(a, stage=b.stage, retry=b.retry) == b, b.name
    table = P.pack_checked(lists, swappable, ELEVEN)
    assert table.num_phases.shape == (11, 2) and int(table.num_phases[10, 0]) == len(mine)
    with pytest.raises(ValueError, match="plan step 'teleport': unknown step"):
        P.task_plans(scene, (sim_tasks.place_task(_replace(plan=(step("teleport", MOKA),)), 0),))


@pytest.mark.slow
def test_one_expert_episode_of_the_variant_puts_the_pot_on_the_stove(scene):
    """The variant as task 10 of the sim's eleven-task table, in task 2's scene row (the sim
    keeps one row per LIBERO-10 scene): the pot ends on the burner (the sim's traced success
    is the variant's own goal, one term), the expert tags its stages 1, 2, 3 in order, and
    the oracle walks them."""
    from stagejax import sim
    from stagejax.config import get_preset
    from stagejax.data import experts as X

    from test_oracle_pointer import _oracle_walk

    cfg = get_preset("smoke")
    plans = X.build_plans(scene)  # the scene's table: the eleven tasks
    kind, arg = oracle.condition_table("fine", ELEVEN)
    task = 10
    terms = [0]  # the variant's own goal: one term
    steps = 240

    def episode(init, key):
        s0 = sim.reset(scene, task, init)
        e0 = X.init(plans, task, key, sim.privileged(scene, s0), X.expert_params(cfg.data))

        def body(c, _):
            s, e = c
            priv = sim.privileged(scene, s)
            goal = sim.success(scene, s)
            goal = jnp.stack([goal[f"goal_{j}"] for j in terms])
            holds = jnp.stack([oracle.stage_holds(kind, arg, task, k, goal, priv) for k in (1, 2)])
            a, e1, k, done = X.act(plans, task, e, priv)
            return (sim.step(scene, s, a), e1), (holds, k, goal.all(), done)

        return jax.lax.scan(body, (s0, e0), None, length=steps)[1]

    init = jax.tree.map(lambda x: x[0], sim.libero_init_states(scene, task))
    holds, fine_k, ok, done = map(np.asarray, jax.jit(episode)(init, jax.random.key(0)))
    assert done.any() and ok[-1], (done.any(), ok[-5:])
    length = int(np.argmax(done)) + 1
    blocks = [int(k) for i, k in enumerate(fine_k[:length]) if i == 0 or k != fine_k[i - 1]]
    assert blocks == [1, 2, 3]
    boundaries = (np.flatnonzero(np.diff(fine_k[:length])) + 1).tolist()
    adv = _oracle_walk(holds, 3, length)
    assert len(adv) == 2, (adv, boundaries)
    for a, b in zip(adv, boundaries):  # as close as for the ten tasks (test_oracle_pointer)
        assert -24 <= a - b <= 16, (adv, boundaries)
