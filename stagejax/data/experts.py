"""Scripted stage experts for the ten LIBERO-10 tasks: one data-driven phase machine.

Public API:
    plans = build_plans(scene)                       # host, once per scene
    st = init(plans, task_id, key, priv, robot_state)     # pure, jit/vmap-able
    action, st, stage_k, done = act(plans, task_id, st, priv, robot_state)
    rollout(scene, plans, task_id, init_states, keys, steps) -> ExpertRollout   (jit'd entry)
    evaluate_experts(scene, cfg, task_ids, n, key) -> dict  (prints a table)
    stage_order(plans, task_id, variant) -> list[int]       # canonical stage ids, executed order

One program serves all ten tasks: each task is a table of phases (a target reference point,
an offset, a gripper command, speed, tolerance, timeouts, a canonical stage id), gathered with
a traced `task_id`, so demos of every task come out of one compile. Phases are generic
primitives: servo to a point (an object, a fixture point, or a goal corrected for the grasp
offset of the held object), close/open the gripper, lift, push along a line, retract home.

Variety per demonstration (keyed at `init`): overall speed, per-phase speed jitter, offsets of
approach/grasp/place points and yaw, random pauses, and, where the instruction allows it
(tasks 0, 1, 4, 6, 7, 8), which object goes first. The recorded stage id is always the
*canonical* index of the active phrase in `stages.STAGE_PHRASES`; `ExpertState.variant`
(0 canonical order, 1 swapped) gives the per-demo order via `stage_order`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.data.stages import K_MAX, NUM_STAGES

# ----------------------------------------------------------------------------- math
# Quaternions are (w, x, y, z), as in MuJoCo.


def quat_mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def axis_angle_to_quat(v):
    angle = jnp.linalg.norm(v, axis=-1, keepdims=True)
    safe = jnp.maximum(angle, 1e-9)
    axis = jnp.where(angle > 1e-9, v / safe, jnp.zeros_like(v))
    return jnp.concatenate([jnp.cos(angle / 2), axis * jnp.sin(angle / 2)], axis=-1)


def quat_to_axis_angle(q):
    # shortest rotation: flip to w >= 0 so the angle is in [0, pi]
    q = jnp.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = jnp.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(s, q[..., :1])
    return jnp.where(s > 1e-9, v / jnp.maximum(s, 1e-9) * angle, 2.0 * v)


def yaw_quat(yaw):
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw),
                      jnp.sin(yaw / 2)], axis=-1)


def quat_yaw(q):
    """Heading (rotation about world z) of the body's x axis."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_half_pi(a):
    """Wrap to [-pi/2, pi/2): a two-finger grasp is symmetric under a half turn."""
    return jnp.mod(a + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def wrap_pi(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


# ----------------------------------------------------------------------------- phases
# Target modes of a phase.
ABS = 0  # target = points[ref] + offset (ref == -1: offset in world frame)
LATCH = 1  # target = eef position when the phase began + offset
CARRY = 2  # target = points[ref] + offset + (eef - points[carry]) latched at phase start
HOME = 3  # target = home eef position + offset

# Yaw modes (yaw is relative to the home orientation, about world z).
YAW_HOME = 0  # yaw_val
YAW_ALIGN = 1  # yaws[ref] + yaw_val, wrapped to +-pi/2 (grasp symmetric)
YAW_KEEP = 2  # the yaw the phase began with
YAW_ALIGN_FULL = 3  # yaws[ref] + yaw_val, wrapped to +-pi (not symmetric)

P_MAX = 48  # phases per plan (padded)


@dataclasses.dataclass
class Phase:
    """One primitive of a plan (host-side description)."""

    stage: int  # canonical one-based stage id
    mode: int = ABS
    ref: int = -1
    carry: int = -1
    offset: tuple = (0.0, 0.0, 0.0)
    noise: tuple = (0.0, 0.0, 0.0, 0.0)  # amplitude of per-demo uniform noise (x, y, z, yaw)
    zabs: bool = False  # offset z is an absolute world height
    grip: float = -1.0
    speed: float = 1.0  # max |action| of the translation part
    tol: float = 0.01  # m
    min_steps: int = 0
    max_steps: int = 80
    pause_max: int = 0  # extra random wait, steps
    yaw_mode: int = YAW_KEEP
    yaw_ref: int = -1
    yaw_val: float = 0.0
    check: int = -1  # this slot must be held when the phase ends ...
    retry: int = -1  # ... else jump to this phase (relative index in the plan list)
    terminal: bool = False
    yaw_axis: int = 0  # which body axis of the yaw_ref slot the closing axis aligns with
    q_idx: int = -1  # advance only once fixture joint q[q_idx] >= q_thr (-1: no condition)
    q_thr: float = 0.0
    tilt: float = 0.0  # rad about world x on top of the yaw: +tilt swings the palm towards -y
    name: str = ""


_FIELDS_I = ("stage", "mode", "ref", "carry", "min_steps", "max_steps", "pause_max",
             "yaw_mode", "yaw_ref", "check", "retry", "q_idx", "yaw_axis")
_FIELDS_F = ("grip", "speed", "tol", "yaw_val", "q_thr", "tilt")
_FIELDS_B = ("zabs", "terminal")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanTable:
    """Phase tables of all tasks: leading axes (task 10, variant 2, phase P_MAX)."""

    stage: jax.Array
    mode: jax.Array
    ref: jax.Array
    carry: jax.Array
    min_steps: jax.Array
    max_steps: jax.Array
    pause_max: jax.Array
    yaw_mode: jax.Array
    yaw_ref: jax.Array
    check: jax.Array
    retry: jax.Array
    q_idx: jax.Array
    yaw_axis: jax.Array
    q_thr: jax.Array
    tilt: jax.Array
    grip: jax.Array
    speed: jax.Array
    tol: jax.Array
    yaw_val: jax.Array
    zabs: jax.Array
    terminal: jax.Array
    offset: jax.Array  # (10, 2, P, 3)
    noise: jax.Array  # (10, 2, P, 4)
    swappable: jax.Array  # (10,) bool
    num_phases: jax.Array  # (10, 2)


def pack_plans(plans: list[tuple[list[Phase], list[Phase]]], swappable) -> PlanTable:
    """Pad per-task (canonical, swapped) phase lists into one PlanTable (host)."""
    n_tasks = len(plans)
    arrays = {f: np.zeros((n_tasks, 2, P_MAX), np.int32) for f in _FIELDS_I}
    arrays.update({f: np.zeros((n_tasks, 2, P_MAX), np.float32) for f in _FIELDS_F})
    arrays.update({f: np.zeros((n_tasks, 2, P_MAX), bool) for f in _FIELDS_B})
    arrays["offset"] = np.zeros((n_tasks, 2, P_MAX, 3), np.float32)
    arrays["noise"] = np.zeros((n_tasks, 2, P_MAX, 4), np.float32)
    num = np.zeros((n_tasks, 2), np.int32)
    for t, variants in enumerate(plans):
        for v, phases in enumerate(variants):
            if len(phases) > P_MAX:
                raise ValueError(f"task {t}: plan has {len(phases)} phases > P_MAX={P_MAX}")
            if not phases[-1].terminal:
                raise ValueError(f"task {t} variant {v}: last phase must be terminal")
            num[t, v] = len(phases)
            for p, ph in enumerate(phases + [phases[-1]] * (P_MAX - len(phases))):
                for f in _FIELDS_I + _FIELDS_F + _FIELDS_B:
                    arrays[f][t, v, p] = getattr(ph, f)
                arrays["offset"][t, v, p] = ph.offset
                arrays["noise"][t, v, p] = ph.noise
    return PlanTable(**{k: jnp.asarray(a) for k, a in arrays.items()},
                     swappable=jnp.asarray(np.asarray(swappable, bool)),
                     num_phases=jnp.asarray(num))


# ----------------------------------------------------------------------------- state


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class View:
    """What an expert sees: the eef and a task's reference points (objects, fixture points)."""

    eef_pos: jax.Array  # f32[3]
    eef_quat: jax.Array  # f32[4] wxyz
    points: jax.Array  # f32[R, 3]
    yaws: jax.Array  # f32[R, 3] heading of each body axis (slots); fixture angle (fixture points)
    held: jax.Array  # bool[R]
    fixture_q: jax.Array  # f32[5]


class ExpertState(NamedTuple):
    phase: jax.Array  # i32: index into the task's phase table
    t_phase: jax.Array  # i32: steps spent in the phase
    t: jax.Array  # i32: steps since init
    variant: jax.Array  # i32: 0 canonical order of subgoals, 1 swapped
    speed: jax.Array  # f32: per-demo speed scale
    noise: jax.Array  # f32[P_MAX, 4]: per-phase uniform(-1, 1) draws
    jitter: jax.Array  # f32[P_MAX]: per-phase speed factor
    pause: jax.Array  # i32[P_MAX]: per-phase extra wait
    latch_pos: jax.Array  # f32[3]: eef at phase start
    latch_yaw: jax.Array  # f32: eef yaw (relative to home) at phase start
    carry_off: jax.Array  # f32[3]: eef - held object at phase start
    home_pos: jax.Array  # f32[3]
    home_quat: jax.Array  # f32[4]
    retries: jax.Array  # i32
    done: jax.Array  # bool


@dataclasses.dataclass(frozen=True)
class ExpertParams:
    """Gains and variety ranges (fixed numbers, not part of the protocol config)."""

    pos_scale: float = 0.05  # m per step at |a| = 1 (LIBERO OSC_POSE)
    rot_scale: float = 0.5  # rad per step at |a| = 1
    pos_gain: float = 1.0
    rot_gain: float = 0.8
    rot_speed: float = 0.6  # max |a| of the rotation part
    speed_range: tuple = (0.5, 0.85)  # of 5 cm/step: demos of LIBERO-like length
    jitter_range: tuple = (0.85, 1.15)
    # The study has one ordered phrase list per task and the rollout pointer walks it, so
    # every demo follows that order by default; `data.swap_prob` turns the variety back on.
    swap_prob: float = 0.0
    max_retries: int = 2


EXPERT = ExpertParams()


def _gather(plans: PlanTable, task_id, variant, phase):
    return jax.tree.map(lambda a: a[task_id, variant, phase],
                        {f.name: getattr(plans, f.name) for f in dataclasses.fields(plans)
                         if f.name not in ("swappable", "num_phases")})


def current_yaw(eef_quat, home_quat):
    return quat_yaw(quat_mul(eef_quat, quat_conj(home_quat)))


def init_state(plans: PlanTable, task_id, key, view: View, prm: ExpertParams = EXPERT):
    k_sw, k_sp, k_n, k_j, k_p = jax.random.split(key, 5)
    swap = jax.random.bernoulli(k_sw, prm.swap_prob) & plans.swappable[task_id]
    variant = swap.astype(jnp.int32)
    pause_max = plans.pause_max[task_id, variant]
    pause = jnp.floor(jax.random.uniform(k_p, (P_MAX,)) * (pause_max + 1)).astype(jnp.int32)
    st = ExpertState(
        phase=jnp.int32(0), t_phase=jnp.int32(0), t=jnp.int32(0), variant=variant,
        speed=jax.random.uniform(k_sp, (), minval=prm.speed_range[0], maxval=prm.speed_range[1]),
        noise=jax.random.uniform(k_n, (P_MAX, 4), minval=-1.0, maxval=1.0),
        jitter=jax.random.uniform(k_j, (P_MAX,), minval=prm.jitter_range[0],
                                  maxval=prm.jitter_range[1]),
        pause=pause,
        latch_pos=view.eef_pos, latch_yaw=jnp.float32(0.0), carry_off=jnp.zeros(3),
        home_pos=view.eef_pos, home_quat=view.eef_quat,
        retries=jnp.int32(0), done=jnp.bool_(False),
    )
    return _enter(plans, task_id, st, view, jnp.int32(0))


def _enter(plans, task_id, st: ExpertState, view: View, phase):
    """Begin `phase`: latch the eef pose and the grasp offset of the carried object."""
    ph = _gather(plans, task_id, st.variant, phase)
    carry_pt = view.points[jnp.maximum(ph["carry"], 0)]
    return st._replace(
        phase=phase, t_phase=jnp.int32(0), latch_pos=view.eef_pos,
        latch_yaw=current_yaw(view.eef_quat, st.home_quat),
        carry_off=jnp.where(ph["carry"] >= 0, view.eef_pos - carry_pt, 0.0),
    )


def _target(ph, st: ExpertState, view: View):
    noise = ph["noise"] * st.noise[st.phase]
    ref_pt = jnp.where(ph["ref"] >= 0, view.points[jnp.maximum(ph["ref"], 0)], 0.0)
    off = ph["offset"] + noise[:3]
    base = jnp.select(
        [ph["mode"] == ABS, ph["mode"] == LATCH, ph["mode"] == CARRY],
        [ref_pt, st.latch_pos, ref_pt + st.carry_off], st.home_pos)
    tgt = base + off
    # absolute height: the world z of the eef (ABS/LATCH/HOME) or of the carried object (CARRY)
    z_abs = off[2] + jnp.where(ph["mode"] == CARRY, st.carry_off[2], 0.0)
    tgt = tgt.at[2].set(jnp.where(ph["zabs"], z_abs, tgt[2]))
    yref = view.yaws[jnp.maximum(ph["yaw_ref"], 0), ph["yaw_axis"]] + ph["yaw_val"] + noise[3]
    yref = jnp.where(ph["yaw_ref"] >= 0, yref, ph["yaw_val"] + noise[3])
    # a two-finger grasp is symmetric under a half turn: take the equivalent nearest the
    # yaw the phase began with (less rotation, no wrap-around jumps)
    near = st.latch_yaw + wrap_half_pi(yref - st.latch_yaw)
    yaw = jnp.select(
        [ph["yaw_mode"] == YAW_HOME, ph["yaw_mode"] == YAW_ALIGN,
         ph["yaw_mode"] == YAW_ALIGN_FULL],
        [ph["yaw_val"] + noise[3], near, wrap_pi(yref)], st.latch_yaw)
    return tgt, yaw


def step_expert(plans: PlanTable, task_id, st: ExpertState, view: View,
                prm: ExpertParams = EXPERT):
    """One control step: (action f32[7], new state, stage_k i32, done bool)."""
    ph = _gather(plans, task_id, st.variant, st.phase)
    tgt, yaw = _target(ph, st, view)

    # translation: P-servo, norm-limited to the phase speed (straight-line motion)
    err = tgt - view.eef_pos
    a_pos = err / prm.pos_scale * prm.pos_gain
    vmax = jnp.clip(ph["speed"] * st.speed * st.jitter[st.phase], 0.05, 1.0)
    norm = jnp.linalg.norm(a_pos)
    a_pos = a_pos * jnp.minimum(1.0, vmax / jnp.maximum(norm, 1e-9))
    # rotation: world-frame axis-angle error to (yaw about z) x home orientation
    tilt = jnp.stack([jnp.cos(ph["tilt"] / 2), jnp.sin(ph["tilt"] / 2), 0.0, 0.0])
    q_t = quat_mul(tilt, quat_mul(yaw_quat(yaw), st.home_quat))
    rot_err = quat_to_axis_angle(quat_mul(q_t, quat_conj(view.eef_quat)))
    a_rot = jnp.clip(rot_err / prm.rot_scale * prm.rot_gain, -prm.rot_speed, prm.rot_speed)
    action = jnp.concatenate([a_pos, a_rot, ph["grip"][None]]).astype(jnp.float32)
    hold = jnp.concatenate([jnp.zeros(6), -jnp.ones(1)]).astype(jnp.float32)
    action = jnp.where(st.done, hold, action)

    # phase transition
    t_phase = st.t_phase + 1
    q_ok = view.fixture_q[jnp.maximum(ph["q_idx"], 0)] >= ph["q_thr"]
    reached = jnp.where(ph["q_idx"] >= 0, q_ok, jnp.linalg.norm(err) < ph["tol"])
    waited = t_phase >= ph["min_steps"] + st.pause[st.phase]
    advance = ((reached & waited) | (t_phase >= ph["max_steps"])) & ~ph["terminal"] & ~st.done
    failed_check = (ph["check"] >= 0) & ~view.held[jnp.maximum(ph["check"], 0)] & (
        st.retries < prm.max_retries) & (ph["retry"] >= 0)
    nxt = jnp.where(failed_check, ph["retry"], st.phase + 1)
    st1 = st._replace(t_phase=t_phase, t=st.t + 1)
    st_adv = _enter(plans, task_id, st1, view, nxt.astype(jnp.int32))
    st_adv = st_adv._replace(retries=st1.retries + failed_check.astype(jnp.int32))
    st2 = jax.tree.map(lambda a, b: jnp.where(advance, a, b), st_adv, st1)
    ph2_terminal = plans.terminal[task_id, st.variant, st2.phase]
    st2 = st2._replace(done=st.done | ph2_terminal)
    stage = plans.stage[task_id, st.variant, st.phase]
    return action, st2, stage.astype(jnp.int32), st2.done


def stage_order(plans: PlanTable, task_id: int, variant: int) -> list[int]:
    """Canonical stage ids in the order a demo of this variant executes them (host)."""
    n = int(plans.num_phases[task_id, variant])
    seq = [int(s) for s in np.asarray(plans.stage[task_id, variant, :n])]
    out = []
    for s in seq:
        if not out or out[-1] != s:
            out.append(s)
    return out


# ----------------------------------------------------------------------------- the sim's view
# Reference points an expert can servo to (indices into View.points).
N_SLOT = 8
N_REGION = 12
P_BOX = 0  # + slot: world centre of the slot's collision box
P_ROOT = 8  # + slot: root-body origin (LIBERO's object position, what predicates test)
P_REG = 16  # + region (sim.tasks.REGIONS order): centre of the region box
P_KNOB_PUSH = 28  # behind the stove-knob lever, rotated ahead of it (pushes it round)
P_KNOB_APPROACH = 29  # behind the lever, clear of it
P_DRAWER_PUSH = 30  # pads' face where the bottom drawer's handle face is once shut (fixed)
P_DRAWER_APPROACH = 31
P_DOOR_PUSH = 32  # outside face of the microwave door, rotated ahead (closes it)
P_DOOR_APPROACH = 33
N_POINTS = 34
Q_DRAWER_BOTTOM, Q_KNOB, Q_DOOR = 2, 3, 4  # sim.tasks.FIXTURE_JOINTS order
F_CABINET, F_STOVE, F_MICROWAVE = 0, 1, 2  # sim.tasks.FIXTURES order

# Fixture geometry of the sim's shared scene (fixture body frames; see sim/scene.py):
KNOB_R = 0.0364  # lever centre radius about the knob hinge (geom knob1)
KNOB_HALF_T = 0.0121  # lever half width, tangential
KNOB_Z = 0.0195  # grip-site height over the stove origin: pads just above the knob plate
KNOB_LEAD = 0.35  # rad the push point runs ahead of the lever
PAD_HALF = 0.008  # closed pads: half size of the pad block
DRAWER_HANDLE = (-0.0028, -0.1093, 0.039)  # front face of the bottom-drawer handle at q = 0
# The push target is fixed (the handle face at q = DRAWER_PUSH_Q, just past LIBERO's closed
# q > 0 and 2 mm into the joint's upper stop at 0.01), not led ahead of the moving handle: the
# hand servo is deadbeat (it jumps the whole error per step), so a target 2 cm ahead of the
# handle sank the pads 2 cm into the 15 mm handle every step; once past its middle the handle
# ended up between the pads and the hand, at its target, rode along with it (q stalled).
DRAWER_PUSH_Q = 0.012
# 0.3-0.7 cm/step: the soft contact lets the pads sink ~6 mm into the handle at 0.6 cm/step and
# 10-12 mm at 1.1 cm/step (then they slip through it)
DRAWER_PUSH_SPEED = 0.15
# rad, hand pitched nearly horizontal (fingers towards +y, palm 6 cm behind and 1.5 cm over
# the pads). Upright (0) the palm's 10 cm bounding sphere sits on the cabinet: MJX keeps only
# the max_geom_pairs = 32 box pairs with the nearest bounding spheres, and with the palm's
# and the bowl's pairs the pad-handle pair was culled near q = -0.07 (pads passed through).
# 0.4-1.0 still put the palm on the middle drawer's handle (q stalls at -0.02 .. -0.005).
DRAWER_TILT = 1.35
DOOR_HINGE = (-0.1725, -0.0865, 0.0)  # microwave frame
DOOR_R = 0.17  # push point distance along the door from the hinge
DOOR_FACE = -0.025  # outer face of the door (door-frame y)
DOOR_Z = 0.096
DOOR_LEAD = 0.3


def _rot2(theta, v):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def make_view(priv) -> View:
    """Expert view from `sim.privileged(...)` (a `Privileged`)."""
    q = priv.fixture_q
    stove, cab, mw = priv.fixture_pos[F_STOVE], priv.fixture_pos[F_CABINET], priv.fixture_pos[F_MICROWAVE]

    def knob_pt(dtheta, tang, dz):
        xy = _rot2(q[Q_KNOB] + dtheta, jnp.array([KNOB_R, tang]))
        return stove + jnp.concatenate([xy, jnp.array([KNOB_Z + dz])])

    knob_push = knob_pt(KNOB_LEAD, -(KNOB_HALF_T + PAD_HALF), 0.0)
    knob_app = knob_pt(-0.8, -(KNOB_HALF_T + PAD_HALF), 0.0)
    hx, hy, hz = DRAWER_HANDLE
    drawer_push = cab + jnp.array([hx, hy + DRAWER_PUSH_Q - PAD_HALF, hz])
    drawer_app = cab + jnp.array([hx, hy + q[Q_DRAWER_BOTTOM] - PAD_HALF - 0.04, hz])

    def door_pt(dtheta, off):
        xy = _rot2(q[Q_DOOR] + dtheta, jnp.array([DOOR_R, DOOR_FACE - off]))
        return mw + jnp.array(DOOR_HINGE) + jnp.concatenate([xy, jnp.array([DOOR_Z])])

    door_push = door_pt(DOOR_LEAD, PAD_HALF)
    door_app = door_pt(0.0, 0.05)
    regions = (priv.region_lo + priv.region_hi) / 2
    points = jnp.concatenate([
        priv.slot_center, priv.slot_pos, regions,
        jnp.stack([knob_push, knob_app, drawer_push, drawer_app, door_push, door_app])], 0)
    # heading of each body axis of each slot (column j of the rotation, projected on xy)
    slot_yaw = jnp.arctan2(priv.slot_mat[:, 1, :], priv.slot_mat[:, 0, :])  # [S, 3]
    fix = jnp.stack([q[Q_KNOB], q[Q_KNOB], 0.0, 0.0, q[Q_DOOR], q[Q_DOOR]])
    yaws = jnp.concatenate([slot_yaw, slot_yaw, jnp.zeros((N_REGION, 3)),
                            jnp.repeat(fix[:, None], 3, 1)])
    held = jnp.concatenate([jnp.arange(N_SLOT) == priv.attached, jnp.arange(N_SLOT) == priv.attached,
                            jnp.zeros(N_POINTS - 2 * N_SLOT, bool)])
    return View(eef_pos=priv.eef_pos, eef_quat=priv.eef_quat, points=points, yaws=yaws, held=held,
                fixture_q=q)


# ----------------------------------------------------------------------------- plans
TOP_TOUCH_WIDTH = 0.074  # objects whose narrow side exceeds the open pad gap (0.079) minus
# margin are taken with the pads resting on top (the sim's grasp assist attaches them)
HALF_PI = float(np.pi / 2)
PUDDING_RELEASE_GRIP = -0.5  # task 6: partial open (open_frac 0.75) on the pudding's release
# The palm collides and is 18 cm long across the closing axis; its underside is PALM_UNDER over
# the grip site (hand at the home tilt). The basket is 13-14 cm wide inside, so the palm
# cannot go below its rim: releasing low put the kinematic palm 4-6 cm into the rim, which
# pressed the basket 1-3 cm into the table and at times dragged it off with the hand (the
# lower target rides on the basket: the "lower" phase ran to its limit, tasks 0, 1, 7).
PALM_UNDER = 0.037
BASKET_REGION_Z = 0.072  # basket_contain region centre over the basket root
RIM_CLEAR = 0.01  # palm underside over the basket rim at the release
# task 6: the pudding's root goes this far +y of the plate's root (region: y 0.05..0.15, plate
# y +-0.025). At the region centre (~9 cm from the plate) its -y side landed on the plate's
# rim (plate half 6.9 cm, the pudding up to 3.3 cm yawed) and the palm or the opening -y pad
# touched the mug: the plate tilted and the mug slid off it.
PUDDING_DY = 0.112


class _Geo:
    """Host-side object geometry of one task, in world axes at LIBERO's first init state.

    LIBERO's root frames are often rotated (a can's body y axis is world z), so box extents
    are turned into world axes with the initial orientation; objects only yaw afterwards."""

    def __init__(self, scene, task_id):
        from stagejax import sim

        tp = scene.task_params
        half = np.asarray(tp.slot_half[task_id], np.float64)
        cen = np.asarray(tp.slot_center[task_id], np.float64)
        quat = np.asarray(sim.libero_init_states(scene, task_id).slot_quat[0], np.float64)
        self.table_top = float(tp.table_top[task_id])
        self.ext = np.zeros_like(half)  # half extents: narrow, wide, vertical
        self.cen_w = np.zeros_like(cen)  # root -> box centre, world axes
        self.axis = np.zeros((len(half), 2), np.int32)  # body axis along world x / world y
        for s in range(len(half)):
            r = _quat_to_mat_np(quat[s])
            self.ext[s] = np.abs(r) @ half[s]
            self.cen_w[s] = r @ cen[s]
            up = int(np.argmax(np.abs(r[2])))  # body axis along world z
            a, b = [k for k in range(3) if k != up]
            if half[s, a] > half[s, b]:
                a, b = b, a
            self.axis[s] = [a, b]  # narrow, wide horizontal body axes
            # half extents in the box's own horizontal axes (yaw-free), then height
            self.ext[s] = [half[s, a], half[s, b], half[s, up]]
        self.half = self.ext  # what the plans use: (narrow, wide, height)

    def bottom(self, slot):
        """Height of the box bottom over the root origin (upright)."""
        return float(self.cen_w[slot, 2] - self.ext[slot, 2])

    def narrow_axis(self, slot):
        """(body axis index, its angle offset) of the narrower horizontal side."""
        return int(self.axis[slot, 0]), 0.0


def _quat_to_mat_np(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _region(name):
    from stagejax.sim.tasks import REGIONS
    return P_REG + REGIONS.index(name)


def _top_touch(geo: _Geo, slot: int) -> bool:
    """Whether `pick` takes the object with the pads on its top face (too wide to straddle)."""
    h = geo.half[slot]
    return 2 * min(h[0], h[1]) > TOP_TOUCH_WIDTH


def grasp_dz(geo: _Geo, slot: int) -> float:
    """Grip-site height over the box centre at which `pick` closes on the object."""
    top = float(geo.half[slot][2])
    if _top_touch(geo, slot):
        # pads on the top face: pad centres (3.6 mm over the grip site) within the sim's 1 cm
        # attach margin. The close phase latches the eef of the step before the descend's last
        # move, up to descend_tol (1.5 mm) above this target: at +5.5 mm the pads ended up to
        # 10.6 mm over the top (no attach, 3 failed lifts); +4.5 mm keeps them at 8.1-9.6 mm
        return top + 0.0045
    return max(top - 0.022, 0.010 - top)


def pick(geo: _Geo, slot: int, stage: int) -> list[Phase]:
    """Approach, descend, close, lift; retried from the approach if the object is not held."""
    dz = grasp_dz(geo, slot)
    if _top_touch(geo, slot):  # pads on the top face
        xy_noise, yaw_mode, yaw_val, yaw_noise = 0.008, YAW_HOME, 0.0, 0.3
        dz_noise, descend_tol, else_axis = 0.0, 0.0015, 0
    else:
        # fingers either side of the narrow axis; closing axis is the hand x (yaw + 90 deg)
        else_axis, _ = geo.narrow_axis(slot)
        xy_noise, yaw_mode, yaw_val, yaw_noise = 0.004, YAW_ALIGN, -HALF_PI, 0.12
        dz_noise, descend_tol = 0.004, 0.004
    ref = P_BOX + slot
    return [
        Phase(stage, ABS, ref, offset=(0, 0, dz + 0.09), noise=(0.01, 0.01, 0.02, yaw_noise),
              speed=1.0, tol=0.02, max_steps=60, yaw_mode=yaw_mode, yaw_ref=ref if yaw_mode == YAW_ALIGN else -1,
              yaw_val=yaw_val, yaw_axis=else_axis, name="approach"),
        Phase(stage, ABS, ref, offset=(0, 0, dz), noise=(xy_noise, xy_noise, dz_noise, 0), speed=0.35,
              tol=descend_tol, max_steps=45, yaw_mode=YAW_KEEP, name="descend"),
        Phase(stage, LATCH, grip=1.0, tol=1.0, min_steps=5, pause_max=4, max_steps=30,
              yaw_mode=YAW_KEEP, name="close"),
        Phase(stage, LATCH, offset=(0, 0, 0.12), noise=(0, 0, 0.03, 0), grip=1.0, speed=0.7, tol=0.02,
              max_steps=40, yaw_mode=YAW_KEEP, check=slot, retry=-3, name="lift"),
    ]


def place(geo: _Geo, slot: int, goal: int, stage: int, carry_root: bool, release_dz: float,
          clear_dz: float, xy=(0.0, 0.0), xy_noise=0.01, yaw=None, via=None) -> list[Phase]:
    """Carry the held object over `goal` (+xy), lower it to `release_dz`, release, back off.

    Heights are of the carried point (root or box centre) relative to the goal point."""
    carry = (P_ROOT if carry_root else P_BOX) + slot
    ym, yv = (YAW_KEEP, 0.0) if yaw is None else (YAW_ALIGN, yaw)
    if via is None:
        first = (xy[0], xy[1], clear_dz)
    else:  # go to a waypoint first (in front of the microwave opening), then straight in
        first = (xy[0] + via[0], xy[1] + via[1], release_dz + via[2])
    out = [Phase(stage, CARRY, goal, carry, offset=first, noise=(0.01, 0.01 if via is None else 0.0, 0.02, 0.1),
                 grip=1.0, speed=1.0, tol=0.02 if via is None else 0.008, max_steps=90, yaw_mode=ym,
                 yaw_val=yv, name="transport")]
    out += [
        Phase(stage, CARRY, goal, carry, offset=(xy[0], xy[1], release_dz), noise=(xy_noise, xy_noise, 0.0, 0),
              grip=1.0, speed=0.35, tol=0.006, max_steps=60, yaw_mode=YAW_KEEP, name="lower"),
        Phase(stage, LATCH, grip=-1.0, tol=1.0, min_steps=4, pause_max=4, max_steps=20, yaw_mode=YAW_KEEP,
              name="release"),
    ]
    return out


def back_off(stage, dz=0.08, dy=0.0) -> Phase:
    return Phase(stage, LATCH, offset=(0, dy, dz), noise=(0.01, 0.01, 0.02, 0), speed=0.7, tol=0.02,
                 max_steps=30, yaw_mode=YAW_KEEP, name="back_off")


def retract(stage) -> list[Phase]:
    return [Phase(stage, HOME, noise=(0.02, 0.02, 0.02, 0), speed=1.0, tol=0.02, max_steps=80,
                  yaw_mode=YAW_HOME, name="retract"),
            Phase(stage, HOME, speed=1.0, tol=1.0, terminal=True, yaw_mode=YAW_HOME, name="done")]


def _resolve_retry(phases: list[Phase]) -> list[Phase]:
    """Relative retry targets (negative offsets from the phase) -> absolute phase indices."""
    out = []
    for i, ph in enumerate(phases):
        if ph.retry < -1:
            ph = dataclasses.replace(ph, retry=i + ph.retry)
        out.append(ph)
    return out


def _two_object_plan(first, second, tail, swap):
    """Canonical: first (stages 1, 2) then second (3, 4); swapped: second then first."""
    seq = (second + first) if swap else (first + second)
    return _resolve_retry(seq + tail)


def task_plans(scene) -> tuple[list, list]:
    """(canonical, swapped) phase lists of every task, and which tasks can swap."""
    from stagejax.sim.tasks import BASKET_SLOT, TASKS

    plans, swappable = [], []
    for t in TASKS:
        g = _Geo(scene, t.index)
        s = {o: sl for o, sl in zip(t.objects, t.slots)}
        i = t.index
        if i in (0, 1, 7):  # two objects into the basket
            a, b = {0: ("alphabet_soup_1", "tomato_sauce_1"), 1: ("cream_cheese_1", "butter_1"),
                    7: ("alphabet_soup_1", "cream_cheese_1")}[i]
            basket = _region("basket_contain")

            # basket rim over the region centre; the release keeps the palm RIM_CLEAR over it
            rim = float(g.cen_w[BASKET_SLOT, 2] + g.ext[BASKET_SLOT, 2]) - BASKET_REGION_Z

            def into_basket(obj, k, y):
                h = float(g.half[s[obj], 2])
                release = max(-BASKET_REGION_Z + 0.04 + h, rim + RIM_CLEAR - PALM_UNDER - grasp_dz(g, s[obj]))
                return (pick(g, s[obj], k) +
                        place(g, s[obj], basket, k + 1, False, release_dz=release,
                              clear_dz=0.07 + h + 0.05, xy=(0.0, y), xy_noise=0.012) + [back_off(k + 1)])

            first, second = into_basket(a, 1, -0.022), into_basket(b, 3, 0.022)
            tail = retract(5)
            variants = [_two_object_plan(first, second, tail, sw) for sw in (False, True)]
            swappable.append(True)
        elif i in (4, 6):  # mug(s) on plate(s); task 6: pudding right of the plate
            if i == 4:
                jobs = [("porcelain_mug_1", s["plate_1"], True), ("white_yellow_mug_1", s["plate_2"], True)]
            else:
                jobs = [("porcelain_mug_1", s["plate_1"], True), ("chocolate_pudding_1", None, False)]
            parts = []
            for n, (obj, plate, on_plate) in enumerate(jobs):
                k = 1 + 2 * n
                sl = s[obj]
                bottom = g.bottom(sl)  # root -> box bottom (upright)
                if on_plate:
                    plate_top = float(g.cen_w[plate, 2] + g.ext[plate, 2])
                    goal = P_ROOT + plate
                    rel = plate_top - bottom + 0.006
                    parts.append(pick(g, sl, k) + place(g, sl, goal, k + 1, True, rel, rel + 0.10,
                                                        xy_noise=0.008) + [back_off(k + 1)])
                else:
                    # right of the plate (PUDDING_DY from its root, inside table_plate_right);
                    # the plate root is -bottom(plate) over the table top
                    plate = s["plate_1"]
                    goal = P_ROOT + plate
                    rel = -bottom + 0.008 + g.bottom(plate)
                    # the pudding lands next to the mug: a full open swings the left pad
                    # 1.7 cm towards it (knocked the mug off the plate). Open only to a 6 cm gap
                    # (grip -0.5: released, pads ~7 mm clear of the pudding) and lift clear of
                    # the mug's rim before the retract opens the hand fully.
                    pl = place(g, sl, goal, k + 1, True, rel, rel + 0.10, xy=(0.0, PUDDING_DY), xy_noise=0.006)
                    pl[-1] = dataclasses.replace(pl[-1], grip=PUDDING_RELEASE_GRIP)
                    bo = dataclasses.replace(back_off(k + 1, dz=0.13, dy=0.02), grip=PUDDING_RELEASE_GRIP)
                    parts.append(pick(g, sl, k) + pl + [bo])
            variants = [_two_object_plan(parts[0], parts[1], retract(5), sw) for sw in (False, True)]
            swappable.append(True)
        elif i == 8:  # both moka pots on the stove; the left one (pot 2, smaller y) first
            cook = _region("stove_cook")
            parts = []
            for n, (obj, dx) in enumerate((("moka_pot_2", 0.046), ("moka_pot_1", -0.046))):
                sl, k = s[obj], 1 + 2 * n
                bottom = g.bottom(sl)
                rel = 0.0025 + 0.02 - bottom + 0.006  # burner top is 2 cm over the site
                parts.append(pick(g, sl, k) + place(g, sl, cook, k + 1, True, rel, rel + 0.19, xy=(dx, 0.0),
                                                    xy_noise=0.003) + [back_off(k + 1)])
            variants = [_two_object_plan(parts[0], parts[1], retract(5), sw) for sw in (False, True)]
            swappable.append(True)
        elif i == 2:  # knob, then the moka pot onto the stove
            cook, sl = _region("stove_cook"), s["moka_pot_1"]
            bottom = g.bottom(sl)
            rel = 0.0025 + 0.02 - bottom + 0.006
            seq = knob_on(1) + pick(g, sl, 2) + place(g, sl, cook, 3, True, rel, rel + 0.12,
                                                       xy_noise=0.02) + [back_off(3)] + retract(4)
            variants = [_resolve_retry(seq)] * 2
            swappable.append(False)
        elif i == 3:  # bowl into the open bottom drawer, close it
            sl = s["akita_black_bowl_1"]
            bottom = g.bottom(sl)
            reg = _region("cabinet_bottom")
            # drawer floor top is 0.0208 over the cabinet origin; region centre is 0.047 over it
            rel = 0.0208 - 0.047 - bottom + 0.005
            seq = (pick(g, sl, 1) + place(g, sl, reg, 2, True, rel, rel + 0.14, xy=(0.0, -0.013),
                                          xy_noise=0.004) + [back_off(2, dz=0.06)] + drawer_close(3) + retract(4))
            variants = [_resolve_retry(seq)] * 2
            swappable.append(False)
        elif i == 5:  # book into the caddy's back compartment, upright, spine along y
            sl = s["black_book_1"]
            reg = _region("caddy_back")
            rel = -0.0605 + 0.014  # root just above the region bottom
            seq = pick(g, sl, 1) + place(g, sl, reg, 2, True, rel, rel + 0.20, xy_noise=0.006,
                                         yaw=-HALF_PI) + [back_off(2)] + retract(3)
            variants = [_resolve_retry(seq)] * 2
            swappable.append(False)
        elif i == 9:  # mug into the microwave, out, round the door, push it shut
            sl = s["white_yellow_mug_1"]
            reg = _region("microwave_heating")
            bottom = g.bottom(sl)
            rel = 0.024 - 0.096 - bottom + 0.008  # floor top 0.024 over the microwave origin
            seq = (pick(g, sl, 1) +
                   place(g, sl, reg, 2, True, rel, rel + 0.01, xy=(0.0, -0.02), xy_noise=0.006,
                         via=(0.0, -0.22, 0.012)) +
                   [Phase(3, LATCH, offset=(0, -0.24, 0.0), noise=(0.01, 0.02, 0.01, 0), speed=0.7, tol=0.02,
                          max_steps=40, yaw_mode=YAW_KEEP, name="withdraw")] +
                   door_close(4, 5) + retract(6))
            variants = [_resolve_retry(seq)] * 2
            swappable.append(False)
        plans.append(variants)
    return plans, swappable


def knob_on(stage) -> list[Phase]:
    """Pads behind the stove-knob lever, then push it round (the target leads the lever)."""
    return [
        Phase(stage, ABS, P_KNOB_APPROACH, offset=(0, 0, 0.07), noise=(0.005, 0.005, 0.02, 0.2), speed=1.0,
              tol=0.015, max_steps=60, grip=1.0, yaw_mode=YAW_HOME, name="knob_above"),
        Phase(stage, ABS, P_KNOB_APPROACH, noise=(0.002, 0.002, 0.0, 0), speed=0.35, tol=0.003, max_steps=40,
              grip=1.0, yaw_mode=YAW_KEEP, name="knob_descend"),
        Phase(stage, ABS, P_KNOB_PUSH, speed=0.25, tol=0.0, max_steps=70, grip=1.0, yaw_mode=YAW_KEEP,
              q_idx=Q_KNOB, q_thr=0.8, name="knob_push"),
        Phase(stage, LATCH, offset=(0, 0, 0.08), speed=0.6, tol=0.02, max_steps=30, grip=1.0,
              yaw_mode=YAW_KEEP, name="knob_up"),
    ]


def drawer_close(stage) -> list[Phase]:
    """Pads against the bottom-drawer handle, pushed shut towards a fixed point. The hand is
    pitched back (DRAWER_TILT) so the palm stays clear of the middle drawer's handle, which
    sits right above and flush with the closed bottom handle, and of the box-pair cull."""
    return [
        Phase(stage, ABS, P_DRAWER_APPROACH, offset=(0, 0, 0.09), noise=(0.01, 0.005, 0.02, 0.1), speed=1.0,
              tol=0.015, max_steps=60, grip=1.0, yaw_mode=YAW_HOME, tilt=DRAWER_TILT, name="drawer_above"),
        Phase(stage, ABS, P_DRAWER_APPROACH, noise=(0.01, 0.0, 0.004, 0), speed=0.4, tol=0.005, max_steps=40,
              grip=1.0, yaw_mode=YAW_KEEP, tilt=DRAWER_TILT, name="drawer_descend"),
        Phase(stage, ABS, P_DRAWER_PUSH, speed=DRAWER_PUSH_SPEED, tol=0.0, max_steps=110, grip=1.0, yaw_mode=YAW_KEEP,
              q_idx=Q_DRAWER_BOTTOM, q_thr=0.004, tilt=DRAWER_TILT, name="drawer_push"),
        Phase(stage, LATCH, offset=(0, -0.05, 0.03), speed=0.5, tol=0.015, max_steps=30, grip=1.0,
              yaw_mode=YAW_KEEP, tilt=DRAWER_TILT, name="drawer_back"),
    ]


def door_close(stage_move, stage_push) -> list[Phase]:
    """Over the open door to its outside face, then push it shut (palm kept along the door)."""
    return [
        Phase(stage_move, LATCH, offset=(0, 0, 0.13), speed=0.8, tol=0.02, max_steps=30,
              yaw_mode=YAW_KEEP, name="door_up"),
        Phase(stage_move, ABS, P_DOOR_APPROACH, offset=(0, 0, 0.16), noise=(0.01, 0.01, 0.02, 0), speed=1.0,
              tol=0.02, max_steps=70, grip=1.0, yaw_mode=YAW_ALIGN, yaw_ref=P_DOOR_APPROACH, name="door_over"),
        Phase(stage_move, ABS, P_DOOR_APPROACH, noise=(0.005, 0.005, 0.01, 0), speed=0.5, tol=0.01,
              max_steps=50, grip=1.0, yaw_mode=YAW_ALIGN, yaw_ref=P_DOOR_APPROACH, name="door_down"),
        Phase(stage_push, ABS, P_DOOR_PUSH, speed=0.6, tol=0.0, max_steps=60, grip=1.0, yaw_mode=YAW_ALIGN,
              yaw_ref=P_DOOR_PUSH, q_idx=Q_DOOR, q_thr=-0.9, name="door_push_a"),
        Phase(stage_push, ABS, P_DOOR_PUSH, speed=0.6, tol=0.0, max_steps=60, grip=1.0, yaw_mode=YAW_ALIGN,
              yaw_ref=P_DOOR_PUSH, q_idx=Q_DOOR, q_thr=-0.003, name="door_push_b"),
        Phase(stage_push, LATCH, offset=(0, -0.06, 0.03), speed=0.5, tol=0.015, max_steps=30, grip=1.0,
              yaw_mode=YAW_KEEP, name="door_back"),
    ]


# ----------------------------------------------------------------------------- public API


def build_plans(scene) -> PlanTable:
    """Host, once per scene: every task's phase table (both subgoal orders)."""
    plans, swappable = task_plans(scene)
    for t, variants in enumerate(plans):
        for v, phases in enumerate(variants):
            blocks = []
            for p in phases:
                if not blocks or blocks[-1] != p.stage:
                    blocks.append(p.stage)
            # each stage one contiguous run of phases, all of 1..K_tau, retract last
            if sorted(blocks) != list(range(1, NUM_STAGES[t] + 1)) or blocks[-1] != NUM_STAGES[t]:
                raise ValueError(f"task {t} variant {v}: stage blocks {blocks} are not a "
                                 f"contiguous ordering of 1..{NUM_STAGES[t]} ending with retract")
    return pack_plans(plans, swappable)


def init(plans: PlanTable, task_id, key, priv, swap_prob: float = EXPERT.swap_prob) -> ExpertState:
    """Expert state for one episode (pure; vmap over envs). `priv` = sim.privileged(...).

    swap_prob: chance that a task with two independent subgoals does them in the other
    order (static; the config's `data.swap_prob`)."""
    return init_state(plans, task_id, key, make_view(priv),
                      dataclasses.replace(EXPERT, swap_prob=swap_prob))


def act(plans: PlanTable, task_id, state: ExpertState, priv, robot_state=None):
    """(action f32[7], new ExpertState, stage_k i32 one-based canonical, done bool).

    `robot_state` is accepted for API symmetry with the policy; the expert reads `priv`."""
    return step_expert(plans, task_id, state, make_view(priv))


class ExpertRollout(NamedTuple):
    """Per-step records stacked over time (leading axes: env, step)."""

    action: jax.Array  # f32[B,T,7]
    state: jax.Array  # f32[B,T,8] robot state before the action
    stage: jax.Array  # i32[B,T]
    done: jax.Array  # bool[B,T] expert finished after this step
    success: jax.Array  # bool[B,T] task success after this step
    phase: jax.Array  # i32[B,T]
    variant: jax.Array  # i32[B]
    length: jax.Array  # i32[B] steps until done (T if never)
    ever_success: jax.Array  # bool[B]


def rollout_fn(scene, plans: PlanTable, steps: int):
    """A function (task_ids i32[B], init InitState[B], keys[B]) -> ExpertRollout, to be jit'd."""
    from stagejax.sim import env

    def one(task_id, init_state_, key):
        s0 = env.reset(scene, task_id, init_state_)
        e0 = init(plans, task_id, key, env.privileged(scene, s0))

        def body(carry, _):
            s, e, fin = carry
            rs = env.robot_state(scene, s)
            a, e1, k, d = act(plans, task_id, e, env.privileged(scene, s), rs)
            s1 = env.step(scene, s, a)
            ok = env.success(scene, s1)["success"]
            return (s1, e1, fin | d), (a, rs, k, d, ok, e.phase)

        (_, eN, _), (a, rs, k, d, ok, ph) = jax.lax.scan(body, (s0, e0, jnp.bool_(False)), None, length=steps)
        length = jnp.where(jnp.any(d), jnp.argmax(d) + 1, steps)
        return ExpertRollout(a, rs, k, d, ok, ph, e0.variant, length.astype(jnp.int32), jnp.any(ok))

    return jax.vmap(one)


def evaluate_experts(scene, cfg, task_ids=range(10), n: int = 50, key=None, steps: int | None = None,
                     verbose: bool = True) -> dict:
    """Expert success and mean length per task on n sampled training states and on LIBERO's
    first n fixed evaluation states. Success = LIBERO's (goal holds at some step)."""
    from stagejax import sim

    key = jax.random.PRNGKey(cfg.data.demo_seed) if key is None else key
    steps = steps or cfg.data.max_demo_steps
    plans = build_plans(scene)
    run = jax.jit(rollout_fn(scene, plans, steps))
    out = {}
    for t in task_ids:
        row = {}
        for name in ("sampled", "libero"):
            if name == "sampled":
                inits = sim.sample_init_states(scene, jax.random.fold_in(key, 1000 + t), t, n)
            else:
                inits = jax.tree.map(lambda x: x[:n], sim.libero_init_states(scene, t))
            m = jax.tree.leaves(inits)[0].shape[0]
            keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, t), i))(jnp.arange(m))
            r = run(jnp.full((m,), t, jnp.int32), inits, keys)
            ok = np.asarray(r.ever_success)
            row[name] = {"success": float(ok.mean()), "n": int(m),
                         "mean_length": float(np.asarray(r.length).mean()),
                         "done": float(np.asarray(r.length < steps).mean())}
        out[t] = row
        if verbose:
            print(f"task {t}: sampled {row['sampled']['success']:.2f} (len {row['sampled']['mean_length']:.0f})  "
                  f"libero {row['libero']['success']:.2f} (len {row['libero']['mean_length']:.0f})", flush=True)
    return out
