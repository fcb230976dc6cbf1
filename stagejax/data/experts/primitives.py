"""Plan primitives: host-side object geometry and the phase sequences the task plans are
built from (pick, place, back off, retract, and the fixture pushes: knob, drawer, door)."""

from __future__ import annotations

import dataclasses

import numpy as np

from stagejax.data.experts.machine import (ABS, CARRY, HOME, LATCH, YAW_ALIGN, YAW_HOME, YAW_KEEP,
                                           Phase)
from stagejax.data.experts.view import (DRAWER_PUSH_SPEED, DRAWER_TILT, P_BOX, P_DOOR_APPROACH,
                                        P_DOOR_PUSH, P_DRAWER_APPROACH, P_DRAWER_PUSH,
                                        P_KNOB_APPROACH, P_KNOB_PUSH, P_REG, P_ROOT, Q_DOOR,
                                        Q_DRAWER_BOTTOM, Q_KNOB)
from stagejax import sim
from stagejax.sim.robot import quat_to_mat_np
from stagejax.sim.tasks import REGIONS

TOP_TOUCH_WIDTH = 0.074  # objects whose narrow side exceeds the open pad gap (0.079) minus
# margin are taken with the pads resting on top (the sim's grasp assist attaches them)
HALF_PI = float(np.pi / 2)


class Geometry:
    """Host-side object geometry of one scene row (a task's `layout`), in world axes at
    LIBERO's first init state.

    LIBERO's root frames are often rotated (a can's body y axis is world z), so box extents
    are turned into world axes with the initial orientation; objects only yaw afterwards."""

    def __init__(self, scene, layout):
        tp = scene.task_params
        half = np.asarray(tp.slot_half[layout], np.float64)
        cen = np.asarray(tp.slot_center[layout], np.float64)
        quat = np.asarray(sim.layout_init_states(scene, layout).slot_quat[0], np.float64)
        self.table_top = float(tp.table_top[layout])
        self.region_pos = np.asarray(tp.region_pos[layout], np.float64)  # in each carrier's frame
        self.ext = np.zeros_like(half)  # half extents: narrow, wide, vertical
        self.cen_w = np.zeros_like(cen)  # root -> box centre, world axes
        self.axis = np.zeros((len(half), 2), np.int32)  # body axis along world x / world y
        for s in range(len(half)):
            r = quat_to_mat_np(quat[s] / np.linalg.norm(quat[s]))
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


def region_point(name):
    """Index of the named region's centre (`sim.tasks.REGIONS`) in View.points."""
    return P_REG + REGIONS.index(name)


def top_touch(geo: Geometry, slot: int, top: bool | None = None) -> bool:
    """Whether `pick` takes the object with the pads on its top face: too wide to straddle,
    or `top` (a plan's choice: a tall, light object the closing pads would tip over)."""
    if top is not None:
        return bool(top)
    h = geo.half[slot]
    return 2 * min(h[0], h[1]) > TOP_TOUCH_WIDTH


def grasp_dz(geo: Geometry, slot: int, top: bool | None = None) -> float:
    """Grip-site height over the box centre at which `pick` closes on the object."""
    top_h = float(geo.half[slot][2])
    if top_touch(geo, slot, top):
        # pads on the top face: pad centres (3.6 mm over the grip site) within the sim's 1 cm
        # attach margin. The close phase latches the eef of the step before the descend's last
        # move, up to descend_tol (1.5 mm) above this target: at +5.5 mm the pads ended up to
        # 10.6 mm over the top (no attach, 3 failed lifts); +4.5 mm keeps them at 8.1-9.6 mm
        return top_h + 0.0045
    return max(top_h - 0.022, 0.010 - top_h)


def pick(geo: Geometry, slot: int, stage: int, top: bool | None = None) -> list[Phase]:
    """Approach, descend, close, lift; retried from the approach if the object is not held.
    top: pads on the top face (None: if the object is too wide to straddle)."""
    dz = grasp_dz(geo, slot, top)
    if top_touch(geo, slot, top):  # pads on the top face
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


def place(geo: Geometry, slot: int, goal: int, stage: int, *, carry_root: bool, release_dz: float,
          clear_dz: float, xy=(0.0, 0.0), xy_noise=0.01, yaw=None, via=None) -> list[Phase]:
    """Carry the held object over `goal` (+xy), lower it to `release_dz`, release.

    Heights are of the carried point (the root if `carry_root`, else the box centre) relative
    to the goal point; `clear_dz` is the transport height, `yaw` an absolute heading to turn
    to on the way, `via` a waypoint (dx, dy, dz over the release) to pass first."""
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


def resolve_retry(phases: list[Phase]) -> list[Phase]:
    """Relative retry targets (negative offsets from the phase) -> absolute phase indices."""
    out = []
    for i, ph in enumerate(phases):
        if ph.retry < -1:
            ph = dataclasses.replace(ph, retry=i + ph.retry)
        out.append(ph)
    return out


def two_object_plan(first, second, tail, swap):
    """Canonical: first (stages 1, 2) then second (3, 4); swapped: second then first."""
    seq = (second + first) if swap else (first + second)
    return resolve_retry(seq + tail)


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
