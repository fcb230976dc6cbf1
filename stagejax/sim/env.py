"""The batched functional LIBERO-10 env: reset / step / robot_state / privileged / success,
and what the cameras see (render_inputs -> `camera.render`; observe -> `Observation`: images +
robot state).

Everything here is pure and works under jit and vmap (task_id may be traced; it indexes the
scene's task table, which names each task's scene row and goal). The public
wrappers in `stagejax.sim` check inputs on the host and then call these.

Grasping uses a documented assist: MJX has no noslip, and a kinematic hand moving up to 5 cm
per control step makes friction grasps of 5-30 g LIBERO objects unreliable. While the
gripper command is "close" (> 0) and both finger pads touch the same object (pad centre
within the object's box inflated by 1 cm), the object is attached: it follows the hand
rigidly (its free-joint pose is rewritten after every physics substep, velocity zeroed). It is
released as soon as the command is "open" (<= 0). `Privileged.attached` tells which slot.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from stagejax.errors import InputError
from stagejax.sim import camera, robot
from stagejax.sim.scene import (FINGER_OPEN, Scene, TaskParams, model_for_task, park_pose,
                                task_params_for)
from stagejax.sim.tasks import FIXTURE_JOINTS, GOAL_CODES, MAX_TERMS, N_SLOTS, REGIONS

PAD_MARGIN = 0.01  # m; a pad "touches" a box when its centre is within the box grown by this
CONTACT_TOL = 0.002  # m; contact distance counted as touching (LIBERO: any MuJoCo contact)
IN_BOTTOM_LOWER = 0.01  # LIBERO In: region bottom lowered by 1 cm
ON_OBJ_XY = 0.03  # LIBERO On(object, object): xy distance
ON_REGION_Z_LO, ON_REGION_Z_HI = 0.005, 0.10
MICROWAVE_OPEN, MICROWAVE_CLOSED = -1.3, -0.005
DRAWER_OPEN, DRAWER_CLOSED = -0.14, 0.0
STOVE_ON = 0.5


@jax.tree_util.register_dataclass
@dataclass
class InitState:
    """One initial state (or a batch with leading axes): object slot poses + fixture joints."""

    slot_pos: jax.Array  # f32[S,3] root-body positions (unused slots: their park pose)
    slot_quat: jax.Array  # f32[S,4] w,x,y,z
    fixture_q: jax.Array  # f32[5] FIXTURE_JOINTS order


@jax.tree_util.register_dataclass
@dataclass
class EnvState:
    data: mjx.Data
    task_id: jax.Array  # i32[]
    t: jax.Array  # i32[] control steps taken since reset (settling not counted)
    arm_q: jax.Array  # f32[7] Panda joint angles (kinematic arm)
    gripper_cmd: jax.Array  # f32[] last gripper action
    attached: jax.Array  # i32[] slot following the hand (grasp assist), -1 none
    attach_pos: jax.Array  # f32[3] object pose in the hand frame while attached
    attach_mat: jax.Array  # f32[3,3]


class Observation(NamedTuple):
    """What the policy sees of one env (`observe`); batched envs add leading axes."""

    images: jax.Array  # u8[C, H, W, 3] cfg.camera.cameras order (agentview, robot0_eye_in_hand)
    state: jax.Array  # f32[8] eef position, eef axis-angle, finger joints (`robot_state`)


@jax.tree_util.register_dataclass
@dataclass
class Privileged:
    """Ground truth for scripted experts and predicates (world frame, metres, w-x-y-z quats)."""

    eef_pos: jax.Array  # f32[3] grip site (between the pads)
    eef_mat: jax.Array  # f32[3,3] grip-site rotation (columns: hand axes; z points out of the palm)
    eef_quat: jax.Array  # f32[4]
    arm_q: jax.Array  # f32[7]
    finger_q: jax.Array  # f32[2] (left in [0, .04], right in [-.04, 0])
    gripper_gap: jax.Array  # f32[] finger0 - finger1 (0.08 fully open)
    slot_pos: jax.Array  # f32[S,3] root-body position of each slot (LIBERO's body origin)
    slot_quat: jax.Array  # f32[S,4]
    slot_mat: jax.Array  # f32[S,3,3]
    slot_center: jax.Array  # f32[S,3] world centre of the slot's collision box (basket: AABB)
    slot_half: jax.Array  # f32[S,3] half-extents in the slot's body frame
    slot_in_use: jax.Array  # bool[S]
    slot_vel: jax.Array  # f32[S,6] free-joint velocity (linear world, angular)
    fixture_q: jax.Array  # f32[5] drawer_top, drawer_middle, drawer_bottom, stove_knob, microwave_door
    fixture_pos: jax.Array  # f32[F,3] cabinet, stove, microwave, caddy, rack body positions
    region_lo: jax.Array  # f32[R,3] world AABB of each named region (REGIONS order) ...
    region_hi: jax.Array  # f32[R,3]
    region_valid: jax.Array  # bool[R] ... valid in this task
    attached: jax.Array  # i32[] slot held by the grasp assist, -1 none
    pads_touch: jax.Array  # bool[S] both pads touch this slot now
    table_top: jax.Array  # f32[]
    robot_base: jax.Array  # f32[3]
    task_id: jax.Array
    t: jax.Array


def _contacts(d):
    c = getattr(d, "contact", None)
    if c is None:
        c = d._impl.contact
    return c


def _hand_from_q(q, base):
    p, r = robot.fk(q, base)
    return p, r


def _slot_indices(scene):
    ids = scene.ids
    qi = ids.slot_qadr[:, None] + np.arange(7)[None]
    vi = ids.slot_vadr[:, None] + np.arange(6)[None]
    return qi, vi


def _override_slots(scene, d, mask, pos, quat):
    """Rewrite the free-joint pose of masked slots (pinned / attached), zero their velocity."""
    qi, vi = _slot_indices(scene)
    cur = d.qpos[qi]
    new = jnp.where(mask[:, None], jnp.concatenate([pos, quat], -1), cur)
    qpos = d.qpos.at[qi].set(new)
    qvel = d.qvel.at[vi].set(jnp.where(mask[:, None], 0.0, d.qvel[vi]))
    return d.replace(qpos=qpos, qvel=qvel)


def _park_arrays():
    p = np.stack([park_pose(s)[0] for s in range(N_SLOTS)]).astype(np.float32)
    q = np.stack([park_pose(s)[1] for s in range(N_SLOTS)]).astype(np.float32)
    return jnp.asarray(p), jnp.asarray(q)


def hand_model(scene, m, hand_p, hand_q):
    """The model with the hand's body pose set to its mocap pose.

    MJX places children of a mocap body from the model's `body_pos`, not from the mocap pose
    (unlike MuJoCo's C `mj_kinematics`), so without this the fingers and pads would stay at
    the hand's parking pose. The hand hangs off the world, so its body pose is world pose.
    """
    b = _hand_body(scene)
    return m.replace(body_pos=m.body_pos.at[b].set(hand_p), body_quat=m.body_quat.at[b].set(hand_q))


def _hand_body(scene) -> int:
    return int(np.flatnonzero(np.asarray(scene.mj_model.body_mocapid) == scene.ids.hand_mocap)[0])


def set_mocap(scene, d, link_p, link_r, hand_p, hand_q):
    ids = scene.ids
    lq = jax.vmap(robot.mat_to_quat)(link_r[:8])
    mp = d.mocap_pos.at[ids.link_mocap].set(link_p[:8]).at[ids.hand_mocap].set(hand_p)
    mq = d.mocap_quat.at[ids.link_mocap].set(lq).at[ids.hand_mocap].set(hand_q)
    return d.replace(mocap_pos=mp, mocap_quat=mq)


def _slot_targets(scene, state_attached, rel_p, rel_r, hand_p, hand_r, in_use):
    park_p, park_q = _park_arrays()
    att_p = hand_p + hand_r @ rel_p
    att_q = robot.mat_to_quat(hand_r @ rel_r)
    is_att = jnp.arange(N_SLOTS) == state_attached
    pos = jnp.where(is_att[:, None], att_p[None], park_p)
    quat = jnp.where(is_att[:, None], att_q[None], park_q)
    return (~in_use) | is_att, pos, quat


def reset(scene: Scene, task_id, init: InitState) -> EnvState:
    m = model_for_task(scene, task_id)
    tp = task_params_for(scene, task_id)
    ids = scene.ids
    d = scene.data0
    q_home = jnp.asarray(robot.PANDA.init_qpos)
    park_p, park_q = _park_arrays()
    pos = jnp.where(tp.slot_in_use[:, None], init.slot_pos, park_p)
    quat = jnp.where(tp.slot_in_use[:, None], init.slot_quat, park_q)
    qi, _ = _slot_indices(scene)
    qpos = d.qpos.at[qi].set(jnp.concatenate([pos, quat], -1))
    qpos = qpos.at[ids.fixture_qadr].set(init.fixture_q)
    qpos = qpos.at[ids.finger_qadr].set(jnp.array([FINGER_OPEN, -FINGER_OPEN]))
    d = d.replace(qpos=qpos, qvel=jnp.zeros_like(d.qvel), ctrl=jnp.array([FINGER_OPEN, -FINGER_OPEN]))
    lp, lr = _hand_from_q(q_home, tp.robot_base)
    hq0 = robot.mat_to_quat(lr[9])
    d = set_mocap(scene, d, lp, lr, lp[9], hq0)
    d = mjx.forward(hand_model(scene, m, lp[9], hq0), d)
    state = EnvState(data=d, task_id=jnp.asarray(task_id, jnp.int32), t=jnp.int32(0), arm_q=q_home,
                     gripper_cmd=jnp.float32(-1.0), attached=jnp.int32(-1),
                     attach_pos=jnp.zeros(3), attach_mat=jnp.eye(3))
    settle = jnp.array([0, 0, 0, 0, 0, 0, -1.0], jnp.float32)

    def body(s, _):
        return step(scene, s, settle), None

    state, _ = jax.lax.scan(body, state, None, length=scene.cfg.settle_steps)
    return dataclasses.replace(state, t=jnp.int32(0))


def step(scene: Scene, state: EnvState, action) -> EnvState:
    """One control step: the controller turns the action into the arm's new joint angles,
    `cfg.substeps` physics substeps carry the hand there, then the grasp assist attaches or
    releases. The parts are the functions below (benchmarks/sim_profile.py times them by
    composing its own step from them)."""
    m = model_for_task(scene, state.task_id)
    tp = task_params_for(scene, state.task_id)
    a = clip_action(action)
    links0 = _hand_from_q(state.arm_q, tp.robot_base)
    q_new, links1 = controller(scene.cfg, tp, state.arm_q, links0, a)
    hand0, hand1 = hand_poses(links0, links1)
    g = a[6]
    ctrl = finger_ctrl(g)

    def pin(d, hp, hq):
        return pin_slots(scene, tp, state, d, hp, hq)

    d = substeps(scene, m, state.data, links0, links1, hand0, hand1, ctrl, pin)
    return grasp_assist(scene, m, tp, state, d, q_new, links1, g)


def clip_action(action):
    return jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)


def controller(cfg, tp: TaskParams, arm_q, links0, a):
    """Delta eef pose (OSC_POSE semantics) -> IK -> (new joint angles, their link poses);
    `links0` are the link poses (pos, rot) at `arm_q`."""
    lp0, lr0 = links0
    p_eef, r_eef = lp0[10], lr0[10]
    p_goal = jnp.clip(p_eef + cfg.pos_scale * a[:3], tp.ws_lo, tp.ws_hi)
    r_goal = robot.axis_angle_to_mat(cfg.rot_scale * a[3:6]) @ r_eef
    moving = jnp.any(a[:6] != 0)
    q_new = jnp.where(moving, robot.ik(arm_q, tp.robot_base, p_goal, r_goal), arm_q)
    return q_new, _hand_from_q(q_new, tp.robot_base)


def hand_poses(links0, links1):
    """The hand's (pos, quat) before and after the controller, the end quaternion on the
    start's hemisphere (so that interpolating them takes the short way)."""
    (lp0, lr0), (lp1, lr1) = links0, links1
    h0p, h1p = lp0[9], lp1[9]
    h0q, h1q = robot.mat_to_quat(lr0[9]), robot.mat_to_quat(lr1[9])
    h1q = h1q * jnp.sign(jnp.dot(h0q, h1q) + 1e-12)
    return (h0p, h0q), (h1p, h1q)


def finger_ctrl(g):
    """Finger position targets of a gripper command g in [-1, 1] (-1 open)."""
    open_frac = (1.0 - g) / 2.0
    return jnp.array([FINGER_OPEN, -FINGER_OPEN]) * open_frac


def substeps(scene, m, d0, links0, links1, hand0, hand1, ctrl, after_substep):
    """`scene.cfg.substeps` physics steps from `d0` with the hand (and the arm's link visuals)
    moved linearly from `hand0` to `hand1`; `after_substep(d, hand_pos, hand_quat) -> d` runs
    after each (the env's: `pin_slots`)."""
    n = scene.cfg.substeps
    (lp0, _), (lp1, lr1) = links0, links1
    (h0p, h0q), (h1p, h1q) = hand0, hand1

    def sub(d, i):
        alpha = (i + 1.0) / n
        hp = h0p + alpha * (h1p - h0p)
        hq = h0q + alpha * (h1q - h0q)
        hq = hq / jnp.linalg.norm(hq)
        lp = lp0 + alpha * (lp1 - lp0)
        d = set_mocap(scene, d, lp, lr1, hp, hq)  # link visuals: end orientation is fine
        d = d.replace(ctrl=ctrl)
        d = mjx.step(hand_model(scene, m, hp, hq), d)
        return after_substep(d, hp, hq), None

    d, _ = jax.lax.scan(sub, d0, jnp.arange(n, dtype=jnp.float32))
    return d


def pin_slots(scene, tp: TaskParams, state: EnvState, d, hand_p, hand_q):
    """Unused slots back at their park pose and the attached one (if any) on the hand at
    (hand_p, hand_q), velocities zeroed: the grasp assist's hold, after every substep."""
    mask, pos, quat = _slot_targets(scene, state.attached, state.attach_pos, state.attach_mat,
                                    hand_p, robot.quat_to_mat(hand_q), tp.slot_in_use)
    return _override_slots(scene, d, mask, pos, quat)


def grasp_assist(scene, m, tp: TaskParams, state: EnvState, d, q_new, links1, g) -> EnvState:
    """The state after the substeps: attach on close when both pads touch one object,
    release on open (see the module docstring)."""
    lp1, lr1 = links1
    touch = pads_touch(scene, m, d) & tp.slot_in_use
    gap = d.qpos[scene.ids.finger_qadr[0]] - d.qpos[scene.ids.finger_qadr[1]]
    closing = g > 0
    can = touch & (gap < 2 * FINGER_OPEN - 0.002)
    first = jnp.argmax(can).astype(jnp.int32)
    attached = state.attached
    new_att = jnp.where(closing, jnp.where(attached >= 0, attached, jnp.where(jnp.any(can), first, -1)), -1)
    hand_p, hand_r = lp1[9], lr1[9]
    qi, _ = _slot_indices(scene)
    obj = d.qpos[jnp.asarray(qi)[jnp.maximum(new_att, 0)]]
    obj_r = robot.quat_to_mat(obj[3:7])
    fresh = (new_att >= 0) & (attached < 0)
    rel_p = jnp.where(fresh, hand_r.T @ (obj[:3] - hand_p), state.attach_pos)
    rel_r = jnp.where(fresh, hand_r.T @ obj_r, state.attach_mat)
    return dataclasses.replace(state, data=d, t=state.t + 1, arm_q=q_new, gripper_cmd=g,
                               attached=new_att, attach_pos=rel_p, attach_mat=rel_r)


def pads_touch(scene, m, d):
    ids = scene.ids
    pads = d.geom_xpos[ids.pad_geoms]
    out = []
    for s in range(N_SLOTS):
        gs = np.array(ids.slot_geoms[s])
        xp, xm, sz = d.geom_xpos[gs], d.geom_xmat[gs], m.geom_size[gs]
        local = jnp.einsum("gji,pgj->pgi", xm, pads[:, None, :] - xp[None])  # [2,G,3]
        inside = jnp.all(jnp.abs(local) <= sz[None] + PAD_MARGIN, -1)  # [2,G]
        out.append(jnp.all(jnp.any(inside, -1)))
    return jnp.stack(out)


def robot_state(scene: Scene, state: EnvState) -> jax.Array:
    tp = task_params_for(scene, state.task_id)
    p, r = robot.eef_pose(state.arm_q, tp.robot_base)
    aa = robot.quat_to_axis_angle(robot.mat_to_quat(r))
    f = state.data.qpos[scene.ids.finger_qadr]
    return jnp.concatenate([p, aa, f]).astype(jnp.float32)


def _regions(scene, d, tp):
    """World centre, AABB half-extents and site rotation of every region (LIBERO's in_box:
    half-extents |R_site| @ size, R_site the site's own world rotation)."""
    body_p = d.xpos[tp.region_body]
    body_r = d.xmat[tp.region_body]
    c = body_p + jnp.einsum("rij,rj->ri", body_r, tp.region_pos)
    site_r = jnp.einsum("rij,rjk->rik", body_r, tp.region_rot)
    ext = jnp.einsum("rij,rj->ri", jnp.abs(site_r), tp.region_size)
    return c, ext, site_r


def privileged(scene: Scene, state: EnvState) -> Privileged:
    d = state.data
    m = model_for_task(scene, state.task_id)
    tp = task_params_for(scene, state.task_id)
    ids = scene.ids
    p, r = robot.eef_pose(state.arm_q, tp.robot_base)
    qi, vi = _slot_indices(scene)
    sq = d.qpos[qi]
    smat = jax.vmap(robot.quat_to_mat)(sq[:, 3:7])
    c, ext, _ = _regions(scene, d, tp)
    f = d.qpos[ids.finger_qadr]
    return Privileged(
        eef_pos=p, eef_mat=r, eef_quat=robot.mat_to_quat(r), arm_q=state.arm_q, finger_q=f,
        gripper_gap=f[0] - f[1], slot_pos=sq[:, :3], slot_quat=sq[:, 3:7], slot_mat=smat,
        slot_center=sq[:, :3] + jnp.einsum("sij,sj->si", smat, tp.slot_center), slot_half=tp.slot_half,
        slot_in_use=tp.slot_in_use, slot_vel=d.qvel[vi], fixture_q=d.qpos[ids.fixture_qadr],
        fixture_pos=tp.fixture_pos, region_lo=c - ext, region_hi=c + ext, region_valid=tp.region_valid,
        attached=state.attached, pads_touch=pads_touch(scene, m, d) & tp.slot_in_use,
        table_top=tp.table_top, robot_base=tp.robot_base, task_id=state.task_id, t=state.t)


def touching(scene, d, geoms_a, geoms_b):
    """Any MuJoCo contact (dist < CONTACT_TOL) between geom masks a and b (bool[G])."""
    c = _contacts(d)
    g1, g2 = c.geom1, c.geom2
    hit = (geoms_a[g1] & geoms_b[g2]) | (geoms_a[g2] & geoms_b[g1])
    return jnp.any(hit & (c.dist < CONTACT_TOL))


# --- LIBERO predicates on plain arrays (tests drive these directly) ----------------------
def pred_in(p_obj, region_c, region_ext):
    lo = region_c - region_ext
    lo = lo.at[2].add(-IN_BOTTOM_LOWER)
    hi = region_c + region_ext
    return jnp.all((p_obj > lo) & (p_obj < hi))


def pred_on_object(p_obj, p_plate, in_contact):
    return (p_plate[2] <= p_obj[2]) & in_contact & (jnp.linalg.norm(p_obj[:2] - p_plate[:2]) < ON_OBJ_XY)


def pred_on_region(p_obj, site_c, site_r, site_size, in_contact):
    # Replicates LIBERO as it is (SiteObject.under): d = site_xmat @ (p - c), the matrix
    # itself, not its transpose (which would be the site-frame offset). The two agree for
    # the unrotated sites of today's On goals; a user's task on a rotated site gets LIBERO's.
    dl = site_r @ (p_obj - site_c)
    z_ok = (dl[2] > site_size[2] - ON_REGION_Z_LO) & (dl[2] < site_size[2] + ON_REGION_Z_HI)
    xy_ok = jnp.all(jnp.abs(dl[:2]) < site_size[:2])
    return z_ok & xy_ok & in_contact


def pred_joint(kind, joint, q):
    if joint == "microwave_door":
        return q < MICROWAVE_OPEN if kind == "Open" else q > MICROWAVE_CLOSED
    if joint.startswith("drawer"):
        return q < DRAWER_OPEN if kind == "Open" else q > DRAWER_CLOSED
    return q >= STOVE_ON  # TurnOn(stove)


def goal_values(scene, state, terms) -> jax.Array:
    """bool[M]: each goal term of `terms` (i32[M, 3] rows of `sim.tasks.goal_table`, static
    or traced) evaluated with LIBERO's predicates on the task's scene row; a padded row
    (kind 0) holds. Every kind is computed for every row and the row's kind selects."""
    d = state.data
    tp = task_params_for(scene, state.task_id)
    ids = scene.ids
    qi, _ = _slot_indices(scene)
    sq = d.qpos[qi]
    c, ext, site_r = _regions(scene, d, tp)
    geom_slot = jnp.asarray(ids.geom_slot)
    geom_ids = jnp.arange(len(ids.geom_slot))
    fixture_q = d.qpos[ids.fixture_qadr]
    stove = REGIONS.index("stove_cook")
    door = FIXTURE_JOINTS.index("microwave_door")

    def one(row):
        kind, a, b = row[0], row[1], row[2]
        obj = sq[jnp.clip(a, 0, N_SLOTS - 1), :3]
        obj_geoms = geom_slot == a
        r = jnp.clip(b, 0, len(REGIONS) - 1)
        v_in = pred_in(obj, c[r], ext[r])
        plate = sq[jnp.clip(b, 0, N_SLOTS - 1), :3]
        v_on_obj = pred_on_object(obj, plate, touching(scene, d, obj_geoms, geom_slot == b))
        # LIBERO's On(object, site) counts contact with the site's body: the burner, or the table
        support = jnp.where(b == stove, ids.burner_geom, ids.table_geom)
        v_on_region = pred_on_region(obj, c[r], site_r[r], tp.region_size[r],
                                     touching(scene, d, obj_geoms, geom_ids == support))
        q = fixture_q[jnp.clip(a, 0, len(FIXTURE_JOINTS) - 1)]
        is_door = a == door
        v_open = q < jnp.where(is_door, MICROWAVE_OPEN, DRAWER_OPEN)
        v_close = q > jnp.where(is_door, MICROWAVE_CLOSED, DRAWER_CLOSED)
        v_on = q >= STOVE_ON
        values = jnp.stack([jnp.bool_(True), v_in, v_on_obj, v_on_region, v_open, v_close, v_on])
        return values[jnp.clip(kind, 0, len(GOAL_CODES))]

    return jax.vmap(one)(jnp.asarray(terms, jnp.int32))


def _term_key(term):
    kind = term[0]
    if kind in ("Open", "Close", "TurnOn"):
        return f"{kind}({term[1]})"
    return f"{kind}(slot{term[1]},{term[2]})"


def success(scene: Scene, state: EnvState, task_id: int | None = None) -> dict:
    """Named goal terms + "success". With a static task_id the keys are that task's terms
    (`scene.tasks[task_id].goal`); with task_id None (traced task) the terms are
    "goal_0".."goal_2" in that order (padded with True) plus "success": the state's task's
    row of `scene.goal_table`, evaluated by `goal_values`."""
    if task_id is not None:
        goal = scene.tasks[task_id].goal
        v = goal_values(scene, state, scene.goal_table[task_id][:len(goal)])
        terms = {_term_key(term): v[k] for k, term in enumerate(goal)}
        terms["success"] = jnp.all(v)
        return terms
    table = jnp.asarray(scene.goal_table)
    v = goal_values(scene, state, table[jnp.clip(state.task_id, 0, len(scene.tasks) - 1)])
    out = {f"goal_{k}": v[k] for k in range(MAX_TERMS)}
    out["success"] = jnp.all(v)
    return out


def render_inputs(scene: Scene, state: EnvState):
    """Geoms + the agentview (LIBERO pose per scene) and robot0_eye_in_hand cameras."""
    m = model_for_task(scene, state.task_id)
    tp = task_params_for(scene, state.task_id)
    d = state.data
    lp, lr = robot.fk(state.arm_q, tp.robot_base)
    eye_p = lp[8] + lr[8] @ robot.PANDA.eye_pos
    eye_r = lr[8] @ robot.PANDA.eye_rot
    return camera.RenderInputs(
        geom_type=jnp.asarray(scene.mj_model.geom_type, jnp.int32), geom_size=m.geom_size.astype(jnp.float32),
        geom_rgba=m.geom_rgba.astype(jnp.float32), geom_xpos=d.geom_xpos.astype(jnp.float32),
        geom_xmat=d.geom_xmat.reshape(-1, 3, 3).astype(jnp.float32), geom_visible=tp.geom_visible,
        cam_pos=jnp.stack([tp.agent_cam_pos, eye_p]).astype(jnp.float32),
        cam_xmat=jnp.stack([tp.agent_cam_xmat, eye_r]).astype(jnp.float32),
        cam_fovy=jnp.stack([tp.agent_cam_fovy, jnp.float32(robot.PANDA.eye_fovy)]))


def observe(scene, state, cam_cfg, libero_flip: bool = True) -> Observation:
    """The policy observation of one env: Observation(images u8[C,H,W,3], state f32[8])."""
    inputs = render_inputs(scene, state)
    host_types = getattr(getattr(scene, "mj_model", None), "geom_type", None)
    if host_types is not None and np.shape(host_types) == np.shape(inputs.geom_type)[-1:]:
        # one geom structure for all tasks: the host copy keeps the per-type fast path
        inputs = inputs._replace(geom_type=np.asarray(host_types, np.int32))
    n_cams = np.shape(inputs.cam_fovy)[-1]
    if n_cams != len(cam_cfg.cameras):
        raise InputError(
            f"observe: scene renders {n_cams} cameras but cfg.camera.cameras lists "
            f"{len(cam_cfg.cameras)} ({list(cam_cfg.cameras)})")
    images = camera.render(inputs, cam_cfg.resolution, libero_flip)
    return Observation(images=images, state=jnp.asarray(robot_state(scene, state), jnp.float32))
