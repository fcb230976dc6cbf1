"""Panda kinematics (from shared/libero10/panda.json) and the differential-IK controller.

The arm is kinematic: its 7 joint angles live in `EnvState.arm_q` and the hand (with the two
finger slides and their box pads) is an MJX mocap body placed at the forward kinematics of
those angles. A kinematic arm is what mjx-notes recommends for speed (no arm dynamics, no
arm contacts), and it makes a zero action hold the pose exactly. Each control step turns
LIBERO's delta action into a target end-effector pose (position + 0.05 a, rotation
exp(0.5 a) R in the world frame, OSC_POSE's delta semantics) and solves it with a few
damped-least-squares steps within the joint limits.

Also home of the package's quaternion helpers (`quat_mul`, `yaw_quat`, `quat_to_mat`, ...).
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np

_DATA = os.path.join(os.path.dirname(__file__), "data", "libero10.json")

ARM_CHAIN = ("robot0_link0", "robot0_link1", "robot0_link2", "robot0_link3", "robot0_link4",
             "robot0_link5", "robot0_link6", "robot0_link7", "robot0_right_hand",
             "gripper0_right_gripper", "gripper0_eef")
IK_ITERS = 3
IK_DAMPING = 1e-3


def _load_panda():
    with open(_DATA) as f:
        return json.load(f)["panda"]


# ----------------------------------------------------------------------------- quaternions
# The package's one set of quaternion helpers; (w, x, y, z), as in MuJoCo. The `_np` ones are
# host-side (numpy, float64: scene building); the batched ones take leading axes (`...`).


def quat_to_mat_np(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul_np(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def yaw_quat_np(a):
    """Rotation by `a` rad about world z."""
    return np.array([np.cos(a / 2), 0, 0, np.sin(a / 2)])


def quat_mul(a, b):
    """Hamilton product a * b (batched)."""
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


def yaw_quat(yaw):
    """Rotation by `yaw` rad about world z (batched)."""
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw),
                      jnp.sin(yaw / 2)], axis=-1)


def quat_yaw(q):
    """Heading (rotation about world z) of the body's x axis (batched)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def axis_angle_to_quat(v):
    """Rotation vector (axis * angle) -> unit quaternion (batched)."""
    angle = jnp.linalg.norm(v, axis=-1, keepdims=True)
    safe = jnp.maximum(angle, 1e-9)
    axis = jnp.where(angle > 1e-9, v / safe, jnp.zeros_like(v))
    return jnp.concatenate([jnp.cos(angle / 2), axis * jnp.sin(angle / 2)], axis=-1)


def quat_to_rotvec(q):
    """Rotation vector of the shortest rotation, angle in [0, pi] (batched); near identity it
    tends to 2 * (x, y, z) instead of snapping to zero, so a servo on it has no dead zone (the
    scripted experts' orientation error). `quat_to_axis_angle` is robosuite's, for the state."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = jnp.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(s, q[..., :1])
    return jnp.where(s > 1e-9, v / jnp.maximum(s, 1e-9) * angle, 2.0 * v)


def mat_to_quat(r):
    """Rotation matrix -> unit quaternion (w, x, y, z), branch-free and NaN-free."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    cands = jnp.stack([
        jnp.stack([1 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
        jnp.stack([r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
        jnp.stack([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]),
        jnp.stack([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2]]),
    ])
    k = jnp.argmax(jnp.stack([tr, r[0, 0], r[1, 1], r[2, 2]]))
    q = cands[k]
    q = q / jnp.maximum(jnp.linalg.norm(q), 1e-12)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def quat_to_mat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)]),
        jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)]),
        jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]),
    ])


def quat_to_axis_angle(q):
    """robosuite's quat2axisangle (w-first input): angle * axis, zero near identity."""
    q = q * jnp.where(q[0] < 0, -1.0, 1.0)
    v = q[1:]
    s = jnp.linalg.norm(v)
    angle = 2.0 * jnp.arctan2(s, q[0])
    return jnp.where(s > 1e-8, v * (angle / jnp.maximum(s, 1e-8)), jnp.zeros(3))


# ----------------------------------------------------------------------------- the arm


class PandaModel:
    """Static chain data (numpy) for `fk`."""

    def __init__(self):
        p = _load_panda()
        bodies = {b["name"]: b for b in p["bodies"]}
        self.offsets = np.array([bodies[n]["pos"] for n in ARM_CHAIN], np.float32)
        self.rots = np.array([quat_to_mat_np(bodies[n]["quat"]) for n in ARM_CHAIN], np.float32)
        self.has_joint = np.array([len(bodies[n]["joints"]) > 0 for n in ARM_CHAIN])
        self.q_lo = np.array([bodies[n]["joints"][0]["range"][0] for n in ARM_CHAIN if bodies[n]["joints"]], np.float32)
        self.q_hi = np.array([bodies[n]["joints"][0]["range"][1] for n in ARM_CHAIN if bodies[n]["joints"]], np.float32)
        self.init_qpos = np.array(p["init_qpos"], np.float32)
        cam = bodies["robot0_right_hand"]["cameras"][0]
        self.eye_pos = np.array(cam["pos"], np.float32)  # in robot0_right_hand frame
        self.eye_rot = quat_to_mat_np(cam["quat"]).astype(np.float32)
        self.eye_fovy = float(cam["fovy"])
        self.finger_bodies = {n: bodies[n] for n in ("gripper0_leftfinger", "gripper0_rightfinger",
                                                     "gripper0_finger_joint1_tip", "gripper0_finger_joint2_tip")}


PANDA = PandaModel()


def _rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def fk(q, base_pos):
    """World poses (pos f32[11,3], rot f32[11,3,3]) of ARM_CHAIN for joint angles q f32[7]."""
    pos, rot = base_pos, jnp.eye(3)
    out_p, out_r = [], []
    j = 0
    for i in range(len(ARM_CHAIN)):
        pos = pos + rot @ PANDA.offsets[i]
        rot = rot @ PANDA.rots[i]
        if PANDA.has_joint[i]:
            rot = rot @ _rot_z(q[j])
            j += 1
        out_p.append(pos)
        out_r.append(rot)
    return jnp.stack(out_p), jnp.stack(out_r)


def eef_pose(q, base_pos):
    p, r = fk(q, base_pos)
    return p[-1], r[-1]


def _vee_skew(m):
    a = 0.5 * (m - m.T)
    return jnp.stack([a[2, 1], a[0, 2], a[1, 0]])


def axis_angle_to_mat(w):
    th = jnp.linalg.norm(w)
    ths = jnp.maximum(th, 1e-9)
    k = w / ths
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    r = jnp.eye(3) + jnp.sin(th) * kx + (1 - jnp.cos(th)) * (kx @ kx)
    return jnp.where(th > 1e-9, r, jnp.eye(3))


def rot_error(r_target, r):
    """Axis-angle vector rotating r onto r_target (world frame)."""
    return quat_to_axis_angle(mat_to_quat(r_target @ r.T))


def ik(q, base_pos, p_target, r_target):
    """Damped least-squares IK from q toward (p_target, r_target), within joint limits."""

    def task(qq, r_ref):
        p, r = eef_pose(qq, base_pos)
        return jnp.concatenate([p, _vee_skew(r @ r_ref.T)])

    def body(qq, _):
        p, r = eef_pose(qq, base_pos)
        err = jnp.concatenate([p_target - p, rot_error(r_target, r)])
        jac = jax.jacfwd(task)(qq, r)
        jjt = jac @ jac.T + IK_DAMPING * jnp.eye(6)
        dq = jac.T @ jnp.linalg.solve(jjt, err)
        return jnp.clip(qq + dq, PANDA.q_lo, PANDA.q_hi), None

    q_new, _ = jax.lax.scan(body, q, None, length=IK_ITERS)
    return q_new
