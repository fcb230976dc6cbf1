"""The generic phase machine: a task is a table of phases, one program runs every table.

Each phase is a primitive (servo to a reference point of the `View`, close/open the gripper,
lift, push along a line, retract home) with a speed, tolerance, timeouts and a canonical stage
id. `pack_plans` pads every task's phase lists into one `PlanTable`; `init_state` and
`step_expert` gather a row by a traced `task_id`, so every task runs in one compile. The
machine knows nothing of the simulator: it reads a `View` (built by `view.make_view`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.sim.robot import quat_conj, quat_mul, quat_to_rotvec, quat_yaw, yaw_quat

# ----------------------------------------------------------------------------- angles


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
    pause: jax.Array  # i32[P_MAX]: per-phase extra wait (on top of min_steps)
    limit: jax.Array  # i32[P_MAX]: per-phase timeout (max_steps at this demo's pace)
    rot_speed: jax.Array  # f32: max |a| of the rotation part
    latch_pos: jax.Array  # f32[3]: eef at phase start
    latch_yaw: jax.Array  # f32: eef yaw (relative to home) at phase start
    carry_off: jax.Array  # f32[3]: eef - held object at phase start
    home_pos: jax.Array  # f32[3]
    home_quat: jax.Array  # f32[4]
    retries: jax.Array  # i32
    done: jax.Array  # bool


# The pace the plans' timeouts (Phase.max_steps) and waits were tuned at: a slower pace
# stretches them (ExpertParams.timeout_scale), or phases would end before their target.
TUNED_SPEED_MIN = 0.5
TUNED_ROT_SPEED = 0.6


@dataclasses.dataclass(frozen=True)
class ExpertParams:
    """Gains and variety ranges. The defaults are the fast pace the plans were tuned at
    (~130-step demos); the config's `data.expert_*` fields set the pace of a preset
    (`experts.rollout.expert_params`)."""

    pos_scale: float = 0.05  # m per step at |a| = 1 (LIBERO OSC_POSE)
    rot_scale: float = 0.5  # rad per step at |a| = 1
    pos_gain: float = 1.0
    rot_gain: float = 0.8
    rot_speed: float = TUNED_ROT_SPEED  # max |a| of the rotation part
    speed_range: tuple = (TUNED_SPEED_MIN, 0.85)  # per-demo scale of the phases' speeds
    jitter_range: tuple = (0.85, 1.15)
    # Stretches the waits of the grasp and release phases (their min_steps and pause_max, the
    # only phases with waits): a teleoperator dwells there to see the grip take or let go.
    dwell_scale: float = 1.0
    # The study has one ordered phrase list per task and the rollout pointer walks it, so
    # every demo follows that order by default; `data.swap_prob` turns the variety back on.
    swap_prob: float = 0.0
    max_retries: int = 2

    @property
    def timeout_scale(self) -> float:
        """How much longer than at the tuned pace the slowest demo's moves may take."""
        return max(1.0, TUNED_SPEED_MIN / self.speed_range[0], TUNED_ROT_SPEED / self.rot_speed)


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
    # waits and timeouts at this pace: dwell_scale stretches min_steps and pause_max, and the
    # timeout keeps the tuned margin over the slower moves and the longer wait
    min_steps, pause_max = plans.min_steps[task_id, variant], plans.pause_max[task_id, variant]
    extra = jnp.round(min_steps * (prm.dwell_scale - 1.0)).astype(jnp.int32)
    pause_max_s = jnp.round(pause_max * prm.dwell_scale).astype(jnp.int32)
    pause = extra + jnp.floor(jax.random.uniform(k_p, (P_MAX,)) * (pause_max_s + 1)).astype(jnp.int32)
    limit = (jnp.ceil(plans.max_steps[task_id, variant] * prm.timeout_scale).astype(jnp.int32)
             + extra + pause_max_s - pause_max)
    st = ExpertState(
        phase=jnp.int32(0), t_phase=jnp.int32(0), t=jnp.int32(0), variant=variant,
        speed=jax.random.uniform(k_sp, (), minval=prm.speed_range[0], maxval=prm.speed_range[1]),
        noise=jax.random.uniform(k_n, (P_MAX, 4), minval=-1.0, maxval=1.0),
        jitter=jax.random.uniform(k_j, (P_MAX,), minval=prm.jitter_range[0],
                                  maxval=prm.jitter_range[1]),
        pause=pause, limit=limit, rot_speed=jnp.float32(prm.rot_speed),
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
    rot_err = quat_to_rotvec(quat_mul(q_t, quat_conj(view.eef_quat)))
    a_rot = jnp.clip(rot_err / prm.rot_scale * prm.rot_gain, -st.rot_speed, st.rot_speed)
    action = jnp.concatenate([a_pos, a_rot, ph["grip"][None]]).astype(jnp.float32)
    hold = jnp.concatenate([jnp.zeros(6), -jnp.ones(1)]).astype(jnp.float32)
    action = jnp.where(st.done, hold, action)

    # phase transition
    t_phase = st.t_phase + 1
    q_ok = view.fixture_q[jnp.maximum(ph["q_idx"], 0)] >= ph["q_thr"]
    reached = jnp.where(ph["q_idx"] >= 0, q_ok, jnp.linalg.norm(err) < ph["tol"])
    waited = t_phase >= ph["min_steps"] + st.pause[st.phase]
    advance = ((reached & waited) | (t_phase >= st.limit[st.phase])) & ~ph["terminal"] & ~st.done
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
