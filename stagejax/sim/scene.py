"""One MJX model structure for all ten LIBERO-10 scenes (a "slot" scene).

Every scene row's model has the same bodies, joints and geoms in the same order (floor, table,
the kinematic arm's visual links, the mocap hand with two finger slides and box pads, 7
single-box object slots, the 5-box basket, and the fixtures: cabinet with 3 slide drawers,
stove with a knob hinge, microwave with a door hinge, caddy, wine rack). Per-scene
numbers (box sizes and offsets, colours, masses, fixture placements, ...) are found by
compiling the ten MJCF variants with MuJoCo and stacking every `mjx.Model` leaf that differs:
`scene.task_params` (leading axis: the ten scene rows) is swapped in with `model_for_task`
inside traced code, through the scene's task table (`scene.tasks`: task id -> its scene row,
`task_layout`; its goal, `goal_table`), so one compiled step serves every task of the table
(the study's and the corpus's) and a batch may mix them.

Geometry choices: each free object is ONE box (every task shares one structure, so a slot
has one geom whatever object it holds), fitted in the body frame to LIBERO's collision boxes:
- by default their axis-aligned bounding box, so footprint and height match LIBERO's;
- mugs drop their handle boxes (`MUG_HANDLE_BOXES`) first: a handle-inclusive box runs about 3 cm
  past the cup on the handle side, and LIBERO's rows set mugs that close to the neighbouring
  mug or plate (their own boxes clear by mm), so reset shoved the mug 11-26 mm (tasks 4, 6);
- objects LIBERO models as a solid of revolution, a ring of boxes round the body axis that
  stands vertical (`ROUND_OBJECTS`: cans, the wine bottle, the mugs' cups, plates), get a
  square cross-section of half-width `ROUND_FIT` = pi/4 times the ring's radius (the AABB
  half). That square has the circle's perimeter, hence by Cauchy's formula its mean width
  over all yaws: on average it reaches as far as the round object, where the circumscribed
  square reaches 27% further. Its corners still reach 11% past the circle, its sides fall
  21% short of it (equal area, 0.886, left 1.5-12 mm overlaps at LIBERO's rows; the
  inscribed square, 0.707, loses a third of the footprint). Height is LIBERO's. Measured on
  LIBERO's 50 init rows of every task (benchmarks/settle.py, tests/test_settle_fit.py), no two
  replica bodies then interpenetrate by more than 1 mm where LIBERO's own boxes do not (nor by
  over 1 mm more than LIBERO's where they do: tasks 0 and 3, LIBERO's data). The bowl, moka pots,
  frypan and ketchup keep the AABB: no LIBERO row sets a neighbour into their corners.
Containers keep LIBERO's own boxes: the basket (5), the caddy (17),
the cabinet (9 shell + 9 per drawer) and the microwave shell (6); the microwave door is one
box on a hinge (handles dropped), the stove is its burner box plus a 2-box knob on a hinge,
the wine rack (an obstacle, never a goal) is its AABB. Unused object slots are pinned far
off the table; unused fixtures are placed far off the table (static bodies, no cost).
Collision filtering: fixtures never collide with fixtures; the gripper (palm + 2 pads)
collides with objects and articulated fixture parts only.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from stagejax.sim.robot import PANDA, quat_mul_np, quat_to_mat_np, yaw_quat_np
from stagejax.sim.tasks import (ALL_TASKS, BASKET_SLOT, EXTRA_SITES, FIXTURE_JOINTS, FIXTURES,
                                LIBERO_FIXTURE_BODIES, LIBERO_REGIONS,
                                N_OBJECT_SLOTS, N_SLOTS, REGIONS, SCENE_ROWS, goal_table)

_DATA = os.path.join(os.path.dirname(__file__), "data", "libero10.json")
PARK_Z = 5.0  # unused object slots are pinned high above a far corner of the floor
FAR = 20.0  # unused fixtures sit this far away in +x
FINGER_OPEN = 0.04

# contype / conaffinity bits (MuJoCo: collide iff (ct1 & ca2) or (ct2 & ca1))
_STATIC = (1, 0)  # table, floor, fixture shells
_ARTIC = (4, 0)  # drawers, door, knob
_OBJECT = (9, 5)  # free objects: with static (1), articulated (4), objects (1), gripper (8)
_GRIPPER = (2, 12)  # palm and pads: with objects (8) and articulated parts (4)
_VISUAL = (0, 0)

PALETTE = {  # distinct colours so a 32x32 camera can tell objects apart
    "alphabet_soup": (0.85, 0.15, 0.1), "cream_cheese": (0.25, 0.45, 0.95), "tomato_sauce": (0.95, 0.55, 0.05),
    "ketchup": (0.55, 0.0, 0.1), "orange_juice": (1.0, 0.85, 0.1), "milk": (0.95, 0.95, 0.95),
    "butter": (0.95, 0.95, 0.55), "basket": (0.6, 0.42, 0.22), "porcelain_mug": (0.92, 0.92, 0.88),
    "red_coffee_mug": (0.8, 0.1, 0.15), "white_yellow_mug": (0.95, 0.85, 0.35), "plate": (0.55, 0.75, 0.95),
    "chefmate_8_frypan": (0.15, 0.15, 0.15), "moka_pot": (0.7, 0.7, 0.75), "akita_black_bowl": (0.08, 0.08, 0.08),
    "wine_bottle": (0.1, 0.45, 0.2), "black_book": (0.2, 0.1, 0.35), "chocolate_pudding": (0.45, 0.25, 0.1),
}
FIXTURE_RGBA = {"cabinet": (0.9, 0.9, 0.85), "drawer": (0.8, 0.8, 0.75), "stove": (0.25, 0.25, 0.28),
                "knob": (0.85, 0.2, 0.2), "microwave": (0.75, 0.75, 0.78), "door": (0.3, 0.3, 0.35),
                "caddy": (0.55, 0.35, 0.2), "rack": (0.35, 0.22, 0.12)}
TABLE_RGBA = {"living_room": (0.55, 0.4, 0.3), "kitchen": (0.75, 0.7, 0.62), "study": (0.45, 0.3, 0.2)}


def _load():
    with open(_DATA) as f:
        return json.load(f)


def _fmt(v):
    return " ".join(f"{float(x):.6g}" for x in v)


def boxes_aabb(geoms):
    """AABB (center, half) in the body frame of a list of LIBERO collision boxes."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in geoms:
        r = quat_to_mat_np(g["local_quat"])
        ext = np.abs(r) @ np.array(g["size"])
        lo = np.minimum(lo, np.array(g["local_pos"]) - ext)
        hi = np.maximum(hi, np.array(g["local_pos"]) + ext)
    return (lo + hi) / 2, (hi - lo) / 2


# LIBERO's handle boxes of each mug model (indices into its body's collision_geoms): the
# three thin boxes on the mug's symmetry plane outside the cup wall (tests/test_settle_fit.py
# checks they are the boxes farthest from the cup's axis).
MUG_HANDLE_BOXES = {"porcelain_mug": (0, 1, 2), "red_coffee_mug": (8, 9, 10), "white_yellow_mug": (0, 1, 2)}
# Objects whose LIBERO collision model is a ring of boxes round a vertical axis (see the module
# docstring); ROUND_FIT is the square's half-width over the ring's radius (equal perimeter).
ROUND_OBJECTS = ("alphabet_soup", "tomato_sauce", "wine_bottle", "porcelain_mug", "red_coffee_mug",
                 "white_yellow_mug", "plate")
ROUND_FIT = float(np.pi / 4)


def _kind(obj):
    """LIBERO object instance name -> model name ("plate_2" -> "plate")."""
    return obj.rsplit("_", 1)[0]


def _collision_boxes(obj, body):
    """The LIBERO collision boxes a slot's single box is fitted to. The frypan drops its long
    handle (boxes beyond local x 0.105): the pan+handle AABB fills the empty corner beside the
    handle, where task 2 places the moka pot (40 mm overlap at init -> the pot is shoved).
    Mugs drop their handle (MUG_HANDLE_BOXES), for the same reason (tasks 4, 6)."""
    gs = body["collision_geoms"]
    if obj.startswith("chefmate_8_frypan"):
        gs = [g for g in gs if g["local_pos"][0] < 0.105]
    handle = MUG_HANDLE_BOXES.get(_kind(obj), ())
    return [g for k, g in enumerate(gs) if k not in handle]


def object_box(obj, body):
    """(centre, half) in the body frame of the one box a free object's slot gets: the AABB of
    its collision boxes, with a round object's two horizontal half-extents (the axes off the
    one that stands vertical in LIBERO's init pose) scaled by ROUND_FIT."""
    c, h = boxes_aabb(_collision_boxes(obj, body))
    if _kind(obj) in ROUND_OBJECTS:
        up = int(np.argmax(np.abs(quat_to_mat_np(body["quat"])[2])))  # body axis along world z
        h = np.where(np.arange(3) == up, h, ROUND_FIT * h)
    return c, h


def _body(task_json, name):
    return next(b for b in task_json["bodies"] if b["body"] == name)


def _joint_q0(task_json, lib_joint):
    j = next(j for j in task_json["joints"] if j["name"] == lib_joint)
    return task_json["init_states"][0][1 + j["qposadr"]]


def _fixture_geometry(data):
    """Fixture geoms (body-frame poses, at joint value 0) from the scene row that has each
    fixture."""
    t = dict(enumerate(data["tasks"]))
    fx = {}
    # cabinet (task 3): shell + 3 drawers along local y
    cab = _body(t[3], "white_cabinet_1_main")
    shell = [g for g in cab["collision_geoms"] if g["body"] == "white_cabinet_1_base"]
    drawers = {}
    for lvl in ("top", "middle", "bottom"):
        q0 = _joint_q0(t[3], f"white_cabinet_1_{lvl}_level")
        gs = []
        for g in cab["collision_geoms"]:
            if g["body"] == f"white_cabinet_1_cabinet_{lvl}":
                gs.append(dict(g, local_pos=list(np.array(g["local_pos"]) - np.array([0, q0, 0]))))
        drawers[lvl] = gs
    fx["cabinet"] = {"shell": shell, "drawers": drawers}
    # stove (task 2, knob at q=0): burner box + knob (base disk + lever)
    st = _body(t[2], "flat_stove_1_main")
    burner = [g for g in st["collision_geoms"] if g["body"] == "flat_stove_1_burner"][:1]
    knob_all = [g for g in st["collision_geoms"] if g["body"] == "flat_stove_1_button"]
    fx["stove"] = {"shell": burner, "knob": [knob_all[0], knob_all[17]]}
    # microwave (task 9): shell boxes + door box on a hinge at the shell's front-left edge
    mw = _body(t[9], "microwave_1_main")
    shell = [g for g in mw["collision_geoms"] if g["body"] == "microwave_1_main"]
    door = [g for g in mw["collision_geoms"] if g["body"] == "microwave_1_microdoorroot" and g["type"] == "box"][0]
    q0 = _joint_q0(t[9], "microwave_1_microjoint")
    hinge = np.array([-0.1725, -0.0865, 0.0])  # derived from the open door pose (see report)
    c_open = np.array(door["local_pos"])
    rz = quat_to_mat_np(yaw_quat_np(-q0))
    c_closed = hinge + rz @ (c_open - hinge)
    q_closed = quat_mul_np(yaw_quat_np(-q0), np.array(door["local_quat"]))
    fx["microwave"] = {"shell": shell, "hinge": hinge,
                       "door": [dict(door, local_pos=list(c_closed - hinge), local_quat=list(q_closed))]}
    # caddy (task 5) and wine rack (task 3, AABB)
    fx["caddy"] = {"shell": _body(t[5], "desk_caddy_1_main")["collision_geoms"]}
    rack = _body(t[3], "wine_rack_1_main")
    c, h = boxes_aabb(rack["collision_geoms"])
    fx["rack"] = {"shell": [{"type": "box", "local_pos": list(c), "local_quat": [1, 0, 0, 0], "size": list(h),
                             "friction": [1, 0.005, 0.0001]}]}
    fx["basket"] = _body(t[0], "basket_1_main")["collision_geoms"]
    return fx


def _geom_xml(name, g, ct_ca, rgba, extra=""):
    ct, ca = ct_ca
    return (f'<geom name="{name}" type="box" pos="{_fmt(g["local_pos"])}" quat="{_fmt(g["local_quat"])}" '
            f'size="{_fmt(g["size"])}" rgba="{_fmt(rgba)} 1" contype="{ct}" conaffinity="{ct_ca[1]}" {extra}/>')


@dataclass
class TaskLayout:
    """Host-side numbers of one scene row used to write the MJCF and by the env."""

    table_pos: np.ndarray
    table_size: np.ndarray
    table_top: float
    robot_base: np.ndarray
    fixture_pos: dict
    fixture_quat: dict
    slot_geom: list  # (center, half, rgba, mass) per object slot 0..6
    slot_in_use: np.ndarray  # bool[N_SLOTS]


def task_layout(data, layout) -> TaskLayout:
    """The numbers of scene row `layout`."""
    t = data["tasks"][layout]
    task = SCENE_ROWS[layout]
    table_name = {"living_room": "living_room_table", "kitchen": "table", "study": "study_table"}[task.scene]
    tb = _body(t, table_name)
    c, h = boxes_aabb(tb["collision_geoms"])
    c = c + np.array(tb["pos"])
    # table top: kitchen and study tables are one top slab in LIBERO, whose top is the surface
    # (kitchen 0.900: the moka pots' rows rest at 0.9038; the BDDL sites sit at the body origin
    # 0.875). The living-room table's slab boxes top out at 0.437, but LIBERO's rows put
    # objects' collision boxes down to 0.4076 (ketchup), so there the surface is the BDDL
    # region sites' height (0.41).
    tops = [s["pos"][2] for s in t["sites"] if "init_region" in s["name"] and s["body"] == table_name]
    top = float(np.median(tops)) if task.scene == "living_room" and tops else float(c[2] + h[2])
    lo = np.array([c[0] - h[0], c[1] - h[1], 0.0])
    hi = np.array([c[0] + h[0], c[1] + h[1], top])
    fpos, fquat = {}, {}
    for k, f in enumerate(FIXTURES):
        fpos[f] = np.array([FAR + 3 * k, 0.0, 0.0])
        fquat[f] = np.array([1.0, 0, 0, 0])
    for b in t["bodies"]:
        if b["body"] in LIBERO_FIXTURE_BODIES:
            f = LIBERO_FIXTURE_BODIES[b["body"]]
            fpos[f], fquat[f] = np.array(b["pos"]), np.array(b["quat"])
    slot_geom = []
    in_use = np.zeros(N_SLOTS, bool)
    objs = {s: o for o, s in zip(task.objects, task.slots)}
    for s in range(N_OBJECT_SLOTS):
        if s in objs:
            b = _body(t, objs[s] + "_main")
            cc, hh = object_box(objs[s], b)
            slot_geom.append((cc, hh, PALETTE[_kind(objs[s])], max(b["subtree_mass"], 0.02)))
            in_use[s] = True
        else:
            slot_geom.append((np.zeros(3), np.full(3, 0.02), (0.5, 0.5, 0.5), 0.05))
    in_use[BASKET_SLOT] = BASKET_SLOT in objs
    return TaskLayout((lo + hi) / 2, (hi - lo) / 2, top, np.array(t["robot_base"]["pos"]), fpos, fquat,
                      slot_geom, in_use)


def park_pose(slot):
    return np.array([FAR - 5.0 + 0.5 * slot, -5.0, PARK_Z]), np.array([1.0, 0, 0, 0])


def _mjcf(cfg, lay: TaskLayout, fx, scene_kind) -> str:
    X = []
    a = X.append
    a('<mujoco model="stagejax_libero10"><compiler angle="radian" autolimits="true"/>')
    a(f'<option timestep="{cfg.physics_dt}" iterations="{cfg.iterations}" ls_iterations="{cfg.ls_iterations}" '
      f'solver="{cfg.solver}" integrator="{cfg.integrator}" jacobian="{cfg.jacobian}" cone="pyramidal"/>')
    a(f'<custom><numeric name="max_geom_pairs" data="{cfg.max_geom_pairs}"/>'
      f'<numeric name="max_contact_points" data="{cfg.max_contact_points}"/></custom>')
    a('<default><geom condim="3" friction="1 0.005 0.0001" solref="0.02 1"/></default>')
    a('<worldbody>')
    a('<geom name="floor" type="plane" size="0 0 0.05" rgba="0.35 0.35 0.38 1" contype="0" conaffinity="0"/>')
    # the table collides as a plane at its top (plane-box is cheap and keeps box-box caps for
    # object-object contacts); the box is what the cameras see
    a(f'<geom name="table" type="plane" pos="0 0 {lay.table_top:.6g}" size="0 0 0.05" '
      f'rgba="{_fmt(TABLE_RGBA[scene_kind])} 1" contype="1" conaffinity="0"/>')
    a(f'<geom name="table_vis" type="box" pos="{_fmt(lay.table_pos)}" size="{_fmt(lay.table_size)}" '
      f'rgba="{_fmt(TABLE_RGBA[scene_kind])} 1" contype="0" conaffinity="0"/>')
    # kinematic arm: visual capsules on mocap bodies (link0..link7), posed by FK
    for i in range(8):
        nxt = PANDA.offsets[i + 1]
        ln = np.linalg.norm(nxt)
        to = nxt if ln > 0.02 else np.array([0, 0, 0.05])
        a(f'<body name="link{i}" mocap="true" pos="0 0 {-10 - i}"><geom name="link{i}" type="capsule" '
          f'fromto="0 0 0 {_fmt(to)}" size="0.055" rgba="0.92 0.92 0.95 1" contype="0" conaffinity="0"/></body>')
    # mocap hand = gripper0_right_gripper frame; fingers slide along their local y
    fb = PANDA.finger_bodies
    a('<body name="hand" mocap="true" pos="0 0 -20">')
    a(f'<geom name="palm" type="box" pos="0 0 0.03" size="0.025 0.09 0.025" rgba="0.2 0.2 0.2 1" '
      f'contype="{_GRIPPER[0]}" conaffinity="{_GRIPPER[1]}"/>')
    for side, (fname, tname, jr) in enumerate(((
            "gripper0_leftfinger", "gripper0_finger_joint1_tip", "0 0.04"),
            ("gripper0_rightfinger", "gripper0_finger_joint2_tip", "-0.04 0"))):
        f, tip = fb[fname], fb[tname]
        pad = tip["pad_geoms"][0]
        padpos = np.array(tip["pos"]) + quat_to_mat_np(tip["quat"]) @ np.array(pad["pos"])
        a(f'<body name="finger{side}" pos="{_fmt(f["pos"])}" quat="{_fmt(f["quat"])}">'
          f'<joint name="finger{side}" type="slide" axis="0 1 0" range="{jr}" damping="10" armature="0.1"/>'
          f'<geom name="finger{side}_vis" type="box" pos="0 {0.012 if side == 0 else -0.012} 0.03" '
          f'size="0.01 0.008 0.03" rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0" mass="0.05"/>'
          f'<geom name="pad{side}" type="box" pos="{_fmt(padpos)}" size="{_fmt(pad["size"])}" '
          f'friction="2 0.05 0.0001" rgba="0.1 0.1 0.1 1" contype="{_GRIPPER[0]}" '
          f'conaffinity="{_GRIPPER[1]}" mass="0.05"/></body>')
    a('</body>')
    for s in range(N_OBJECT_SLOTS):
        cc, hh, rgba, mass = lay.slot_geom[s]
        pp, _ = park_pose(s)
        a(f'<body name="slot{s}" pos="{_fmt(pp)}"><freejoint name="slot{s}"/>'
          f'<geom name="slot{s}" type="box" pos="{_fmt(cc)}" size="{_fmt(hh)}" rgba="{_fmt(rgba)} 1" '
          f'mass="{mass:.6g}" contype="{_OBJECT[0]}" conaffinity="{_OBJECT[1]}" friction="1 0.005 0.0001"/></body>')
    pp, _ = park_pose(BASKET_SLOT)
    a(f'<body name="slot{BASKET_SLOT}" pos="{_fmt(pp)}"><freejoint name="slot{BASKET_SLOT}"/>')
    for k, g in enumerate(fx["basket"]):
        a(_geom_xml(f"basket{k}", g, _OBJECT, PALETTE["basket"], 'mass="0.03"'))
    a('</body>')

    def fixture_open(f):
        return f'<body name="{f}" pos="{_fmt(lay.fixture_pos[f])}" quat="{_fmt(lay.fixture_quat[f])}">'

    a(fixture_open("cabinet"))
    for k, g in enumerate(fx["cabinet"]["shell"]):
        a(_geom_xml(f"cabinet{k}", g, _STATIC, FIXTURE_RGBA["cabinet"]))
    for lvl in ("top", "middle", "bottom"):
        a(f'<body name="drawer_{lvl}"><joint name="drawer_{lvl}" type="slide" axis="0 1 0" range="-0.16 0.01" '
          f'damping="20" frictionloss="1" armature="0.5"/>')
        for k, g in enumerate(fx["cabinet"]["drawers"][lvl]):
            a(_geom_xml(f"drawer_{lvl}{k}", g, _ARTIC, FIXTURE_RGBA["drawer"], 'mass="0.1"'))
        a('</body>')
    a('</body>')
    a(fixture_open("stove"))
    a(_geom_xml("stove0", fx["stove"]["shell"][0], _STATIC, FIXTURE_RGBA["stove"]))
    a('<body name="stove_knob"><joint name="stove_knob" type="hinge" axis="0 0 1" range="-0.005 2.1" '
      'damping="0.05" frictionloss="0.02" armature="0.01"/>')
    for k, g in enumerate(fx["stove"]["knob"]):
        a(_geom_xml(f"knob{k}", g, _ARTIC, FIXTURE_RGBA["knob"], 'mass="0.02"'))
    a('</body></body>')
    a(fixture_open("microwave"))
    for k, g in enumerate(fx["microwave"]["shell"]):
        a(_geom_xml(f"microwave{k}", g, _STATIC, FIXTURE_RGBA["microwave"]))
    a(f'<body name="microwave_door" pos="{_fmt(fx["microwave"]["hinge"])}"><joint name="microwave_door" '
      f'type="hinge" axis="0 0 1" range="-2.094 0" damping="0.5" frictionloss="0.05" armature="0.01"/>')
    a(_geom_xml("door0", fx["microwave"]["door"][0], _ARTIC, FIXTURE_RGBA["door"], 'mass="0.2"'))
    a('</body></body>')
    a(fixture_open("caddy"))
    for k, g in enumerate(fx["caddy"]["shell"]):
        a(_geom_xml(f"caddy{k}", g, _STATIC, FIXTURE_RGBA["caddy"]))
    a('</body>')
    a(fixture_open("rack"))
    a(_geom_xml("rack0", fx["rack"]["shell"][0], _STATIC, FIXTURE_RGBA["rack"]))
    a('</body>')
    a('</worldbody><actuator>')
    a('<position name="finger0" joint="finger0" kp="1000" ctrlrange="0 0.04" forcerange="-20 20"/>')
    a('<position name="finger1" joint="finger1" kp="1000" ctrlrange="-0.04 0" forcerange="-20 20"/>')
    a('</actuator></mujoco>')
    return "\n".join(X)


@jax.tree_util.register_dataclass
@dataclass
class TaskParams:
    """Per-scene-row numbers (leading axis: the ten rows) that are not mjx.Model leaves."""

    robot_base: jax.Array  # f32[10,3]
    table_top: jax.Array  # f32[10]
    ws_lo: jax.Array  # f32[10,3] workspace box for the grip site target
    ws_hi: jax.Array
    slot_in_use: jax.Array  # bool[10,S]
    slot_half: jax.Array  # f32[10,S,3] object box half-extents (body frame; basket: overall AABB)
    slot_center: jax.Array  # f32[10,S,3] box center in the body frame
    region_body: jax.Array  # i32[10,R] body id a region rides on (0 = world)
    region_pos: jax.Array  # f32[10,R,3] site position in that body's frame
    region_rot: jax.Array  # f32[10,R,3,3] site rotation in that body's frame (world R = R_body @ this)
    region_size: jax.Array  # f32[10,R,3]
    region_valid: jax.Array  # bool[10,R]
    agent_cam_pos: jax.Array  # f32[10,3]
    agent_cam_xmat: jax.Array  # f32[10,3,3]
    agent_cam_fovy: jax.Array  # f32[10]
    geom_visible: jax.Array  # bool[10,G]
    fixture_pos: jax.Array  # f32[10,F,3]


@dataclass(frozen=True)
class Ids:
    """Static indices into the shared model (numpy / ints)."""

    slot_qadr: np.ndarray  # qpos address of each slot's free joint
    slot_vadr: np.ndarray
    slot_body: np.ndarray
    fixture_qadr: np.ndarray  # qpos address of FIXTURE_JOINTS
    fixture_body: np.ndarray  # body id of FIXTURES
    finger_qadr: np.ndarray
    pad_geoms: np.ndarray
    geom_slot: np.ndarray  # slot of each geom, -1 if none
    slot_geoms: tuple  # geom ids of each slot
    table_geom: int
    burner_geom: int
    link_mocap: np.ndarray  # mocap ids of link0..7
    hand_mocap: int
    drawer_bodies: dict


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything `build_scene` made, fixed at construction (frozen): compiled programs close
    over a scene and caches key on it by identity (`eq=False`), so a scene never changes
    under them. A variant is a new Scene (`dataclasses.replace`)."""

    cfg: object  # the SimConfig it was built from
    mj_model: mujoco.MjModel  # scene-row-0 variant (host, for MuJoCo rendering)
    mj_models: list
    model: object  # mjx.Model (row-0 variant); per-row leaves replaced by model_for_task
    model_params: dict  # leaf index in `model`'s flattening -> stacked per-row array
    task_params: TaskParams
    ids: Ids
    layouts: list
    data_json: dict
    treedef: object  # the tree structure of `model` (to rebuild it in model_for_task)
    data0: object  # mjx.Data of `model` at its defaults (reset starts from it)
    tasks: tuple = ALL_TASKS  # the task table (sim.tasks.Task, task id = position)
    task_layout: np.ndarray = None  # i32[T]: each task's scene row
    goal_table: np.ndarray = None  # i32[T, MAX_TERMS, 3] (sim.tasks.goal_table)


def _carrier_pose0(t, lay, on):
    """World pose (p, R) at LIBERO's init state 0 of the replica body a region rides on."""
    if on == "table":
        return np.zeros(3), np.eye(3)
    if on == "basket":  # the replica's basket root is LIBERO's basket_1_main body
        b = _body(t, "basket_1_main")
        return np.array(b["pos"]), quat_to_mat_np(b["quat"])
    if on.startswith("drawer_"):  # drawers slide along the cabinet's local y from its frame
        lvl = on.split("_")[1]
        r_cab = quat_to_mat_np(lay.fixture_quat["cabinet"])
        q0 = _joint_q0(t, f"white_cabinet_1_{lvl}_level")
        return lay.fixture_pos["cabinet"] + r_cab @ np.array([0.0, q0, 0.0]), r_cab
    return np.asarray(lay.fixture_pos[on], float), quat_to_mat_np(lay.fixture_quat[on])


def _region_table(data, lay_list, ids, mj):
    """Every goal/placement region as a pose in the replica body that carries it.

    LIBERO's region boxes follow the site's own rotation (several sites are turned relative
    to their body: the cabinet drawers by 90 deg about y, the caddy's compartments), so each
    region keeps its site's position and rotation relative to the carrying body, both taken
    from the kit's world site pose at init state 0: local_R = R_body0^T @ site_xmat0.
    The boxes are LIBERO's exactly. One consequence, LIBERO's own: a book resting on the caddy's
    back-compartment floor (top 0.9008) has its root (2.2 mm under its box) at 0.8986, 3.5 mm
    below In's lowered bottom (0.9021), so In(book, caddy_back) holds while the book is
    lowered in, and LIBERO's first-success rule ends the episode there.
    """
    nt, nr = len(data["tasks"]), len(REGIONS)
    body = np.zeros((nt, nr), np.int32)
    pos = np.zeros((nt, nr, 3), np.float32)
    rot = np.tile(np.eye(3, dtype=np.float32), (nt, nr, 1, 1))
    size = np.full((nt, nr, 3), 0.01, np.float32)
    valid = np.zeros((nt, nr), bool)
    body_ids = {"basket": ids.slot_body[BASKET_SLOT], "table": 0, **{f: ids.fixture_body[i] for i, f in enumerate(FIXTURES)},
                **ids.drawer_bodies}
    for ti, t in enumerate(data["tasks"]):
        lay = lay_list[ti]
        for s in (*t["sites"], *EXTRA_SITES.get(ti, ())):  # LIBERO's sites, then our own
            if s["name"] not in LIBERO_REGIONS:
                continue
            rname, on = LIBERO_REGIONS[s["name"]]
            r = REGIONS.index(rname)
            p_b, r_b = _carrier_pose0(t, lay, on)
            body[ti, r] = body_ids[on]
            pos[ti, r] = r_b.T @ (np.array(s["pos"]) - p_b)
            rot[ti, r] = r_b.T @ np.reshape(s["xmat"], (3, 3))
            size[ti, r], valid[ti, r] = s["size"], True
    return body, pos, rot, size, valid


def build_scene(cfg, tasks=None) -> Scene:
    """Host, once: compile the ten same-structure scene rows and stack their differences.

    tasks: the task table (`sim.tasks.Task`s, task id = position; default `ALL_TASKS`, the
    study's ten then the corpus's sub-tasks), each set in one of the rows."""
    tasks = ALL_TASKS if tasks is None else tuple(tasks)
    if any(t.index != i for i, t in enumerate(tasks)):
        raise ValueError(f"build_scene: task i must have index i, got "
                         f"{[t.index for t in tasks]}")
    data = _load()
    fx = _fixture_geometry(data)
    rows = range(len(data["tasks"]))
    lays = [task_layout(data, i) for i in rows]
    mjs = [mujoco.MjModel.from_xml_string(_mjcf(cfg, lays[i], fx, SCENE_ROWS[i].scene)) for i in rows]
    m0 = mjs[0]
    for m in mjs[1:]:
        assert m.ngeom == m0.ngeom and m.nbody == m0.nbody and (m.geom_type == m0.geom_type).all()
    mx = [mjx.put_model(m) for m in mjs]
    leaves0, treedef = jax.tree_util.tree_flatten_with_path(mx[0])
    params = {}
    flat_all = [jax.tree_util.tree_leaves(m) for m in mx]
    for k, (path, leaf) in enumerate(leaves0):
        if not isinstance(leaf, jax.Array) or "_sizes" in jax.tree_util.keystr(path):
            continue
        vals = [np.asarray(f[k]) for f in flat_all]
        if any(v.shape != vals[0].shape or not np.array_equal(v, vals[0]) for v in vals[1:]):
            params[k] = jnp.asarray(np.stack(vals))
    name = lambda t, n: mujoco.mj_name2id(m0, t, n)
    J, B, G = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
    slot_j = [name(J, f"slot{s}") for s in range(N_SLOTS)]
    geom_slot = np.full(m0.ngeom, -1, np.int32)
    slot_geoms = []
    for s in range(N_SLOTS):
        bid = name(B, f"slot{s}")
        gs = np.nonzero(m0.geom_bodyid == bid)[0]
        geom_slot[gs] = s
        slot_geoms.append(tuple(int(g) for g in gs))
    ids = Ids(
        slot_qadr=np.array([m0.jnt_qposadr[j] for j in slot_j]), slot_vadr=np.array([m0.jnt_dofadr[j] for j in slot_j]),
        slot_body=np.array([name(B, f"slot{s}") for s in range(N_SLOTS)]),
        fixture_qadr=np.array([m0.jnt_qposadr[name(J, j)] for j in FIXTURE_JOINTS]),
        fixture_body=np.array([name(B, f) for f in FIXTURES]),
        finger_qadr=np.array([m0.jnt_qposadr[name(J, f"finger{i}")] for i in range(2)]),
        pad_geoms=np.array([name(G, "pad0"), name(G, "pad1")]), geom_slot=geom_slot, slot_geoms=tuple(slot_geoms),
        table_geom=name(G, "table"), burner_geom=name(G, "stove0"),
        link_mocap=np.array([m0.body_mocapid[name(B, f"link{i}")] for i in range(8)]),
        hand_mocap=int(m0.body_mocapid[name(B, "hand")]),
        drawer_bodies={f"drawer_{l}": name(B, f"drawer_{l}") for l in ("top", "middle", "bottom")},
    )
    rb, rp, rr, rs, rv = _region_table(data, lays, ids, m0)
    vis = np.ones((len(lays), m0.ngeom), bool)
    vis[:, name(G, "table")] = False  # the collision plane; the camera sees table_vis
    half = np.zeros((len(lays), N_SLOTS, 3), np.float32)
    cen = np.zeros((len(lays), N_SLOTS, 3), np.float32)
    bc, bh = boxes_aabb(fx["basket"])
    for ti, lay in enumerate(lays):
        for s in range(N_SLOTS):
            if not lay.slot_in_use[s]:
                vis[ti, list(slot_geoms[s])] = False
        for k, f in enumerate(FIXTURES):
            if f not in SCENE_ROWS[ti].fixtures:
                sub = [b for b in range(m0.nbody) if _root_of(m0, b) == ids.fixture_body[k]]
                vis[ti, np.isin(m0.geom_bodyid, sub)] = False
        for s in range(N_OBJECT_SLOTS):
            cen[ti, s], half[ti, s] = lay.slot_geom[s][0], lay.slot_geom[s][1]
        cen[ti, BASKET_SLOT], half[ti, BASKET_SLOT] = bc, bh
    cams = [next(c for c in t["cameras"] if c["name"] == "agentview") for t in data["tasks"]]
    tops = np.array([l.table_top for l in lays], np.float32)
    tp = TaskParams(
        robot_base=jnp.asarray(np.array([l.robot_base for l in lays], np.float32)),
        table_top=jnp.asarray(tops),
        ws_lo=jnp.asarray(np.array([[l.table_pos[0] - l.table_size[0], l.table_pos[1] - l.table_size[1], l.table_top + 0.006]
                                    for l in lays], np.float32)),
        ws_hi=jnp.asarray(np.array([[l.table_pos[0] + l.table_size[0], l.table_pos[1] + l.table_size[1], l.table_top + 0.8]
                                    for l in lays], np.float32)),
        slot_in_use=jnp.asarray(np.array([l.slot_in_use for l in lays])),
        slot_half=jnp.asarray(half), slot_center=jnp.asarray(cen),
        region_body=jnp.asarray(rb), region_pos=jnp.asarray(rp), region_rot=jnp.asarray(rr),
        region_size=jnp.asarray(rs),
        region_valid=jnp.asarray(rv),
        agent_cam_pos=jnp.asarray(np.array([c["pos"] for c in cams], np.float32)),
        agent_cam_xmat=jnp.asarray(np.array([np.reshape(c["xmat"], (3, 3)) for c in cams], np.float32)),
        agent_cam_fovy=jnp.asarray(np.array([c["fovy"] for c in cams], np.float32)),
        geom_visible=jnp.asarray(vis),
        fixture_pos=jnp.asarray(np.array([[l.fixture_pos[f] for f in FIXTURES] for l in lays], np.float32)),
    )
    return Scene(cfg=cfg, mj_model=m0, mj_models=mjs, model=mx[0], model_params=params,
                 task_params=tp, ids=ids, layouts=lays, data_json=data, treedef=treedef,
                 data0=mjx.make_data(mx[0]), tasks=tasks,
                 task_layout=np.array([t.layout for t in tasks], np.int32),
                 goal_table=goal_table(tasks))


def _root_of(m, b):
    while m.body_parentid[b] != 0:
        b = m.body_parentid[b]
    return b


def layout_of(scene: Scene, task_id):
    """The scene row of a task of the scene's table (an int for an int task id, else traced)."""
    if isinstance(task_id, (int, np.integer)):
        return int(scene.task_layout[task_id])
    return jnp.asarray(scene.task_layout)[task_id]


def model_for_task(scene: Scene, task_id):
    """The mjx.Model of one task (task_id may be traced): shared leaves + its scene row's."""
    row = layout_of(scene, task_id)
    leaves = jax.tree_util.tree_leaves(scene.model)
    leaves = [scene.model_params[k][row] if k in scene.model_params else l for k, l in enumerate(leaves)]
    return jax.tree_util.tree_unflatten(scene.treedef, leaves)


def task_params_for(scene: Scene, task_id) -> TaskParams:
    """The TaskParams of a task's scene row (task_id may be traced)."""
    row = layout_of(scene, task_id)
    return jax.tree_util.tree_map(lambda x: x[row], scene.task_params)


def row_params(scene: Scene, layout) -> TaskParams:
    """The TaskParams of scene row `layout`."""
    return jax.tree_util.tree_map(lambda x: x[layout], scene.task_params)
