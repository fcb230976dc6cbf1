"""The sim's view for the experts: reference points (objects, region centres, fixture
push/approach points) and headings from `sim.privileged(...)`, as a machine `View`."""

from __future__ import annotations

import jax.numpy as jnp

from stagejax.data.experts.machine import View
from stagejax.sim.tasks import REGIONS

# ----------------------------------------------------------------------------- the sim's view
# Reference points an expert can servo to (indices into View.points).
N_SLOT = 8
N_REGION = len(REGIONS)
P_BOX = 0  # + slot: world centre of the slot's collision box
P_ROOT = 8  # + slot: root-body origin (LIBERO's object position, what predicates test)
P_REG = 16  # + region (sim.tasks.REGIONS order): centre of the region box
P_KNOB_PUSH = P_REG + N_REGION  # behind the stove-knob lever, rotated ahead of it (pushes it)
P_KNOB_APPROACH = P_KNOB_PUSH + 1  # behind the lever, clear of it
P_DRAWER_PUSH = P_KNOB_PUSH + 2  # pads' face where the shut bottom drawer's handle face is (fixed)
P_DRAWER_APPROACH = P_KNOB_PUSH + 3
P_DOOR_PUSH = P_KNOB_PUSH + 4  # outside face of the microwave door, rotated ahead (closes it)
P_DOOR_APPROACH = P_KNOB_PUSH + 5
N_POINTS = P_KNOB_PUSH + 6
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
