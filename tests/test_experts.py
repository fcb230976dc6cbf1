"""Contract of stagejax.data.experts: stage structure of the plans, pure/jit/vmap behaviour,
variety, and (slow) expert success in the simulator.

Stage check enforced: in every plan variant each canonical stage 1..K_tau is one contiguous
block of phases (so a demo's stage index is piecewise constant and each phrase gets one
frame range), every stage occurs exactly once, the last block is K_tau ("Retract arms"), and
for the subgoal orders that may be swapped, "Pick up X" (2j-1) is directly followed by its
"Place X" (2j). The canonical variant is exactly 1, 2, ..., K_tau (non-decreasing).
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jax
import jax.numpy as jnp

from stagejax.data import experts as X
from stagejax.data.stages import K_MAX, NUM_STAGES, STAGE_PHRASES


@pytest.fixture(scope="module")
def scene():
    from stagejax import sim
    from stagejax.config import get_preset

    return sim.build_scene(get_preset("smoke").sim)


@pytest.fixture(scope="module")
def plans(scene):
    return X.build_plans(scene)


@pytest.fixture(scope="module")
def phase_lists(scene):
    return X.task_plans(scene)


def test_stage_counts_match_the_study():
    # the study: K_tau <= 6 for every LIBERO-10 task and K_max = 6
    assert len(STAGE_PHRASES) == 10
    assert K_MAX == 6
    assert max(NUM_STAGES) == 6
    assert all(1 <= k <= 6 for k in NUM_STAGES)
    assert all(p.strip() for phrases in STAGE_PHRASES for p in phrases)
    assert all(phrases[-1] == "Retract arms" for phrases in STAGE_PHRASES)


def _blocks(stages):
    out = []
    for s in stages:
        if not out or out[-1] != s:
            out.append(s)
    return out


def test_every_phase_belongs_to_exactly_one_stage(scene, phase_lists):
    plans, swappable = phase_lists
    assert len(plans) == len(scene.tasks) > 10  # the study's ten, then the corpus's sub-tasks
    for t, variants in enumerate(plans):
        k = NUM_STAGES[t] if t < 10 else len(scene.tasks[t].spec.fine_stages)
        for v, phases in enumerate(variants):
            stages = [p.stage for p in phases]
            assert all(1 <= s <= k for s in stages), (t, v, stages)
            blocks = _blocks(stages)
            # contiguous: each stage is one run of phases, every stage present once
            assert sorted(blocks) == list(range(1, k + 1)), (t, v, blocks)
            assert blocks[-1] == k
            assert phases[-1].terminal and not any(p.terminal for p in phases[:-1])
            if v == 0:
                assert blocks == list(range(1, k + 1)), (t, blocks)
            else:
                for j in range(1, k, 2):
                    if j + 1 < k:
                        assert blocks.index(j + 1) == blocks.index(j) + 1, (t, blocks)


def test_swappable_tasks_are_the_two_subgoal_tasks(phase_lists):
    _, swappable = phase_lists
    # instruction allows either order: both-in-basket (0, 1, 7), two placements (4, 6), two pots (8)
    assert [i for i, s in enumerate(swappable) if s] == [0, 1, 4, 6, 7, 8]


def test_stage_order_and_packing(plans, phase_lists):
    lists, swappable = phase_lists
    for t in range(10):
        assert X.stage_order(plans, t, 0) == list(range(1, NUM_STAGES[t] + 1))
        o1 = X.stage_order(plans, t, 1)
        if swappable[t]:
            assert o1 == [3, 4, 1, 2, 5]
        else:
            assert o1 == list(range(1, NUM_STAGES[t] + 1))
        n = int(plans.num_phases[t, 0])
        assert n == len(lists[t][0])
        # retry targets point at an earlier phase of the same stage (a re-grasp)
        for p, ph in enumerate(lists[t][0]):
            if ph.check >= 0:
                assert 0 <= ph.retry < p and lists[t][0][ph.retry].stage == ph.stage


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_axis_angle_quaternion_round_trip(v):
    v = np.array(v, np.float64)
    angle = np.linalg.norm(v)
    if angle > np.pi - 1e-3:  # axis-angle is unique only below pi
        v = v / angle * (np.pi - 1e-3)
        angle = np.linalg.norm(v)
    q = np.asarray(X.axis_angle_to_quat(jnp.asarray(v, jnp.float32)))
    # numpy reference: q = (cos a/2, sin a/2 * axis)
    ref = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * (v / max(angle, 1e-12))])
    np.testing.assert_allclose(q, ref, atol=1e-5)
    back = np.asarray(X.quat_to_rotvec(jnp.asarray(q)))
    np.testing.assert_allclose(back, v, atol=2e-4)


@settings(max_examples=30, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-3.1, 3.1))
def test_yaw_of_composed_rotation(a, b):
    q = X.quat_mul(X.yaw_quat(jnp.float32(a)), X.yaw_quat(jnp.float32(b)))
    want = (a + b + np.pi) % (2 * np.pi) - np.pi
    got = float(X.quat_yaw(q))
    assert abs((got - want + np.pi) % (2 * np.pi) - np.pi) < 1e-4


def _fake_priv(task_id):
    """A plausible Privileged (host arrays): objects on a table, eef at home."""
    from stagejax.sim.env import Privileged

    S, R, F = 8, 12, 5
    rng = np.random.default_rng(task_id)
    pos = np.concatenate([rng.uniform(-0.2, 0.2, (S, 2)), np.full((S, 1), 0.45)], 1).astype(np.float32)
    return Privileged(
        eef_pos=jnp.array([-0.06, 0.0, 0.68]), eef_mat=jnp.eye(3), eef_quat=jnp.array([0.02, -0.707, -0.707, 0.02]),
        arm_q=jnp.zeros(7), finger_q=jnp.array([0.04, -0.04]), gripper_gap=jnp.float32(0.08),
        slot_pos=jnp.asarray(pos), slot_quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (S, 1)),
        slot_mat=jnp.tile(jnp.eye(3), (S, 1, 1)), slot_center=jnp.asarray(pos), slot_half=jnp.full((S, 3), 0.03),
        slot_in_use=jnp.ones(S, bool), slot_vel=jnp.zeros((S, 6)), fixture_q=jnp.zeros(F),
        fixture_pos=jnp.zeros((F, 3)), region_lo=jnp.zeros((R, 3)), region_hi=jnp.full((R, 3), 0.1),
        region_valid=jnp.ones(R, bool), attached=jnp.int32(-1), pads_touch=jnp.zeros(S, bool),
        table_top=jnp.float32(0.41), robot_base=jnp.array([-0.51, 0, 0.42]), task_id=jnp.int32(task_id),
        t=jnp.int32(0))


def test_act_is_pure_vmappable_and_batch_invariant(plans):
    privs = jax.tree.map(lambda *x: jnp.stack(x), *[_fake_priv(t) for t in range(10)])
    tids = jnp.arange(10, dtype=jnp.int32)
    base = jax.random.PRNGKey(5)

    @jax.jit
    def run(tids, privs, keys):
        def one(t, p, k):
            s = X.init(plans, t, k, p)
            out = []
            for _ in range(3):
                a, s, stage, done = X.act(plans, t, s, p)
                out.append((a, stage, done))
            return jax.tree.map(lambda *x: jnp.stack(x), *out), s

        return jax.vmap(one)(tids, privs, keys)

    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(10))
    (a, stage, done), s = run(tids, privs, keys)
    assert a.shape == (10, 3, 7) and stage.dtype == jnp.int32
    assert np.all(np.isfinite(np.asarray(a))) and np.all(np.abs(np.asarray(a)) <= 1.0 + 1e-6)
    assert np.all(np.asarray(stage) >= 1) and not np.asarray(done).any()
    # the same episode key gives the same result in a batch of 3
    (a3, _, _), _ = run(tids[:3], jax.tree.map(lambda x: x[:3], privs), keys[:3])
    np.testing.assert_array_equal(np.asarray(a3), np.asarray(a)[:3])


def test_variety_across_keys(plans):
    p = _fake_priv(0)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(1), i))(jnp.arange(64))
    half = dataclasses.replace(X.EXPERT, swap_prob=0.5)
    init = jax.jit(jax.vmap(lambda t, k: X.init(plans, t, k, p, half), in_axes=(None, 0)))
    s0 = init(jnp.int32(0), keys)
    s2 = init(jnp.int32(2), keys)
    var0 = np.asarray(s0.variant)
    assert 0.2 < var0.mean() < 0.8  # task 0 with swap_prob 0.5: both orders occur
    assert not np.asarray(s2.variant).any()  # task 2: knob first, always
    # the default (the study's one ordered phrase list): every demo in canonical order
    canon = jax.jit(jax.vmap(lambda k: X.init(plans, 0, k, p)))(keys)
    assert not np.asarray(canon.variant).any()
    assert np.std(np.asarray(s0.speed)) > 0.02
    assert np.std(np.asarray(s0.noise)[:, 1, 0]) > 0.1


def test_build_plans_rejects_a_plan_that_skips_a_stage(scene, monkeypatch):
    orig = X.task_plans

    def broken(sc):
        plans, sw = orig(sc)
        plans[5] = [[p for p in v if p.stage != 2] for v in plans[5]]
        return plans, sw

    monkeypatch.setattr(X, "task_plans", broken)
    with pytest.raises(ValueError, match="task 5"):
        X.build_plans(scene)


def _kinematic_episode(plans, task_id, params, steps=505):
    """One expert episode in a kinematic world (no physics): the hand moves exactly as
    commanded, a closed hand near a box takes it along, an open hand lets go. Returns per
    step (phase, steps in the phase after it, the phase's timeout, the next phase, done) and
    the final state."""
    from stagejax.data.experts.view import N_POINTS, N_SLOT

    p0 = _fake_priv(task_id)
    rest = X.make_view(p0).points[2 * N_SLOT:]

    def view(eef, quat, boxes, attached):
        held = jnp.arange(N_SLOT) == attached
        held = jnp.concatenate([held, held, jnp.zeros(N_POINTS - 2 * N_SLOT, bool)])
        return X.View(eef_pos=eef, eef_quat=quat, points=jnp.concatenate([boxes, boxes, rest]),
                      yaws=jnp.zeros((N_POINTS, 3)), held=held, fixture_q=jnp.zeros(5))

    @jax.jit
    def run(key):
        w0 = (p0.eef_pos, p0.eef_quat, p0.slot_center, jnp.int32(-1))
        st0 = X.init_state(plans, task_id, key, view(*w0), params)

        def body(c, _):
            (eef, quat, boxes, att), st = c
            a, st1, _, _ = X.step_expert(plans, task_id, st, view(eef, quat, boxes, att))
            d = a[:3] * params.pos_scale
            quat = X.quat_mul(X.axis_angle_to_quat(a[3:6] * params.rot_scale), quat)
            near = jnp.linalg.norm(boxes - eef, axis=1) < 0.05
            take = jnp.where(near.any(), jnp.argmax(near), -1)
            att = jnp.where(a[6] > 0, jnp.where(att >= 0, att, take), -1)
            boxes = jnp.where((jnp.arange(N_SLOT) == att)[:, None], boxes + d, boxes)
            rec = (st.phase, st.t_phase + 1, st.limit[st.phase], st1.phase, st1.done)
            return ((eef + d, quat, boxes, att), st1), rec

        (_, st), rec = jax.lax.scan(body, (w0, st0), None, length=steps)
        return st, rec

    return run(jax.random.PRNGKey(3))


def test_fast_presets_keep_the_pace_the_plans_were_tuned_at():
    from stagejax.config import get_preset

    for name in ("cpu", "smoke"):
        assert X.expert_params(get_preset(name).data) == X.EXPERT, name
    paper = X.expert_params(get_preset("paper").data)
    assert paper.timeout_scale > 1.0 and paper.dwell_scale > 1.0


@pytest.mark.parametrize("task_id", [0, 5])
def test_paper_pace_is_slower_and_no_phase_runs_out_of_time(plans, task_id):
    """The `paper` pace (teleoperator-like) makes a demo about twice as long as the plans'
    tuned pace (`cpu`), and its longer moves and dwells still end on their targets, not on
    the phases' timeouts (which stretch with the pace)."""
    from stagejax.config import get_preset

    out = {}
    for name in ("cpu", "paper"):
        prm = X.expert_params(get_preset(name).data)
        st, rec = _kinematic_episode(plans, task_id, prm)
        phase, t_phase, limit, nxt, done = map(np.asarray, rec)
        assert done.any(), name
        assert int(st.retries) == 0, name  # every grasp took the object
        exits = nxt != phase
        assert not (exits & (t_phase >= limit)).any(), (name, phase[exits & (t_phase >= limit)])
        out[name] = int(done.argmax()) + 1, phase, t_phase, prm
    (n_cpu, *_), (n_paper, phase, t_phase, prm) = out["cpu"], out["paper"]
    assert 1.8 * n_cpu < n_paper <= 505, (n_cpu, n_paper)
    # the grasp and release phases (the only ones with waits) dwell dwell_scale times longer
    waits = np.asarray(plans.min_steps[task_id, 0])
    for p in np.flatnonzero(waits):
        assert t_phase[phase == p].max() >= prm.dwell_scale * waits[p], p


@pytest.mark.slow
@pytest.mark.parametrize("task_id", [0, 2])
def test_expert_succeeds_on_libero_states(scene, plans, task_id):
    from stagejax import sim

    n = 2
    inits = jax.tree.map(lambda x: x[:n], sim.libero_init_states(scene, task_id))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(n))
    r = jax.jit(X.rollout_fn(scene, plans, 400))(jnp.full((n,), task_id, jnp.int32), inits, keys)
    assert np.asarray(r.ever_success).all()
    length = np.asarray(r.length)
    assert (length < 400).all()
    # the demo ends successful, and its stage index runs through the canonical blocks
    ok_end = np.asarray(r.success)[np.arange(n), length - 1]
    assert ok_end.all()
    for b in range(n):
        blocks = _blocks(list(np.asarray(r.stage)[b, :length[b]]))
        assert blocks == X.stage_order(plans, task_id, int(r.variant[b]))


@pytest.mark.slow
def test_expert_success_all_tasks(scene, plans):
    """>= 95% per task on 20 LIBERO eval states and 20 sampled states (the issue's target)."""
    from stagejax import sim

    n = 20
    for t in range(10):
        for which in ("libero", "sampled"):
            if which == "libero":
                inits = jax.tree.map(lambda x: x[:n], sim.libero_init_states(scene, t))
            else:
                inits = sim.sample_init_states(scene, jax.random.PRNGKey(t), t, n)
            keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(t), i))(jnp.arange(n))
            r = jax.jit(X.rollout_fn(scene, plans, 505))(jnp.full((n,), t, jnp.int32), inits, keys)
            assert np.asarray(r.ever_success).mean() >= 0.95, (t, which)
