"""The tasks in the simulator: each record of `stagejax.task_registry` (benchmark order) placed
in its LIBERO-10 scene (`Task`: objects -> slots, fixtures, the goal in slot form), and the
slot layout, fixtures and regions every scene shares. A new task is a record there, set in
one of the ten scenes (`place_task`); this module only reads its goal and scene.

Slot layout shared by every task (one MJX structure, see scene.py):
  object slots 0..6  one collision box each (the AABB of the LIBERO object's collision boxes)
  slot 7             the basket (LIBERO's 5 collision boxes), a free body like in LIBERO
Fixtures (static bodies, parked far away in tasks that do not use them): cabinet (3 slide
drawers), stove (knob hinge), microwave (door hinge), caddy, wine rack.

Goal terms of a `Task` are tuples (the record names objects; here they are slots):
  ("In", slot, region)            LIBERO In: root-body position inside the region box
  ("OnObj", slot, plate_slot)     LIBERO On(object, object): plate not above, contact, xy<0.03
  ("OnRegion", slot, region)      LIBERO On(object, region site) incl. touching the site's body
  ("Open"|"Close", joint)         joint thresholds; joint in FIXTURE_JOINTS
  ("TurnOn", "stove_knob")        knob q >= 0.5
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass

from stagejax import task_registry
from stagejax._host import NUM_INIT_STATES, NUM_TASKS  # noqa: F401 (re-exported for sim and up)
from stagejax.errors import UnknownTaskError
from stagejax.task_registry import TaskSpec

_DATA = os.path.join(os.path.dirname(__file__), "data", "libero10.json")

N_OBJECT_SLOTS = 7
BASKET_SLOT = 7
N_SLOTS = 8
FIXTURES = ("cabinet", "stove", "microwave", "caddy", "rack")
FIXTURE_JOINTS = ("drawer_top", "drawer_middle", "drawer_bottom", "stove_knob", "microwave_door")
# LIBERO joint names -> our fixture joints
LIBERO_FIXTURE_JOINTS = {
    "white_cabinet_1_top_level": "drawer_top",
    "white_cabinet_1_middle_level": "drawer_middle",
    "white_cabinet_1_bottom_level": "drawer_bottom",
    "flat_stove_1_button": "stove_knob",
    "microwave_1_microjoint": "microwave_door",
}
LIBERO_FIXTURE_BODIES = {
    "white_cabinet_1_main": "cabinet", "flat_stove_1_main": "stove", "microwave_1_main": "microwave",
    "desk_caddy_1_main": "caddy", "wine_rack_1_main": "rack",
}
# Named goal/placement regions: LIBERO site -> (our name, the body it rides on)
REGIONS = ("basket_contain", "cabinet_top", "cabinet_middle", "cabinet_bottom", "caddy_back",
           "caddy_front", "caddy_left", "caddy_right", "microwave_heating", "stove_cook",
           "table_plate_left", "table_plate_right")
LIBERO_REGIONS = {
    "basket_1_contain_region": ("basket_contain", "basket"),
    "white_cabinet_1_top_region": ("cabinet_top", "drawer_top"),
    "white_cabinet_1_middle_region": ("cabinet_middle", "drawer_middle"),
    "white_cabinet_1_bottom_region": ("cabinet_bottom", "drawer_bottom"),
    "desk_caddy_1_back_contain_region": ("caddy_back", "caddy"),
    "desk_caddy_1_front_contain_region": ("caddy_front", "caddy"),
    "desk_caddy_1_left_contain_region": ("caddy_left", "caddy"),
    "desk_caddy_1_right_contain_region": ("caddy_right", "caddy"),
    "microwave_1_heating_region": ("microwave_heating", "microwave"),
    "flat_stove_1_cook_region": ("stove_cook", "stove"),
    "living_room_table_plate_left_region": ("table_plate_left", "table"),
    "living_room_table_plate_right_region": ("table_plate_right", "table"),
}


@dataclass(frozen=True)
class Task:
    """A task record (`task_registry.TaskSpec`) placed in its LIBERO-10 scene: the scene's
    objects in slot order, its fixtures, and the goal with slot numbers (what `sim.success`
    evaluates). `spec` is the record itself (stages, plan)."""

    index: int
    name: str
    language: str
    scene: str  # "living_room" | "kitchen" | "study"
    objects: tuple[str, ...]  # LIBERO object names (e.g. "alphabet_soup_1"), slot order
    slots: tuple[int, ...]  # slot index of each object
    fixtures: tuple[str, ...]  # fixtures in use
    goal: tuple[tuple, ...]
    init_fixture_q: dict  # LIBERO-start fixture joint values named in the task text
    layout: int  # the libero10.json row (and sim scene row) it is set in
    spec: TaskSpec

    def slot_of(self, obj: str) -> int:
        if obj not in self.objects:
            raise UnknownTaskError(f"task {self.index} has no object {obj!r}; it has {list(self.objects)}")
        return self.slots[self.objects.index(obj)]


def _scene_objects(row: dict) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """A LIBERO scene's free objects in joint order and their slots (the basket has its own)."""
    names, slots = [], []
    k = 0
    for j in row["joints"]:
        if j["type"] != "free":
            continue
        obj = j["name"][: -len("_joint0")]
        names.append(obj)
        if obj == "basket_1":
            slots.append(BASKET_SLOT)
        else:
            slots.append(k)
            k += 1
    return tuple(names), tuple(slots)


def place_task(spec: TaskSpec, index: int) -> Task:
    """`spec` in its layout's LIBERO scene as task `index` (UnknownTaskError naming what the
    record refers to and the scene lacks)."""
    if not 0 <= spec.layout < len(_LIBERO):
        raise UnknownTaskError(f"task {index}: layout {spec.layout} is not a LIBERO-10 scene "
                               f"(0..{len(_LIBERO) - 1})")
    row = _LIBERO[spec.layout]
    if spec.name is None and spec.language != row["language"]:
        raise UnknownTaskError(f"task {index}: the record has no name of its own, so it is "
                               f"LIBERO's {row['name']!r}, whose instruction is "
                               f"{row['language']!r}, not {spec.language!r}")
    names, slots = _scene_objects(row)
    fixtures = tuple(sorted({LIBERO_FIXTURE_BODIES[b["body"]] for b in row["bodies"]
                             if b["body"] in LIBERO_FIXTURE_BODIES}, key=FIXTURES.index))
    task = Task(index, spec.name or row["name"], spec.language, row["name"].split("_SCENE")[0].lower(),
                names, slots, fixtures, (), dict(spec.init_fixture_q), spec.layout, spec)
    goal = []
    for term in spec.goal:
        kind, args = term[0], term[1:]
        if kind in ("Open", "Close", "TurnOn"):
            if args[0] not in FIXTURE_JOINTS:
                raise UnknownTaskError(f"task {index}: goal {term}: no fixture joint {args[0]!r}; "
                                       f"joints are {list(FIXTURE_JOINTS)}")
            goal.append(term)
        elif kind == "OnObj":
            goal.append((kind, task.slot_of(args[0]), task.slot_of(args[1])))
        else:
            if args[1] not in REGIONS:
                raise UnknownTaskError(f"task {index}: goal {term}: no region {args[1]!r}; "
                                       f"regions are {list(REGIONS)}")
            goal.append((kind, task.slot_of(args[0]), args[1]))
    return dataclasses.replace(task, goal=tuple(goal))


def _build_tasks() -> tuple[Task, ...]:
    # the sim's scene rows are LIBERO-10's, in benchmark order: record i is set in scene i
    for i, spec in enumerate(task_registry.TASKS):
        if spec.layout != i:
            raise RuntimeError(f"task_registry.TASKS[{i}] is set in layout {spec.layout}; the "
                               f"registry lists LIBERO-10's tasks in benchmark order")
    return tuple(place_task(spec, i) for i, spec in enumerate(task_registry.TASKS))


with open(_DATA) as _f:
    _LIBERO = json.load(_f)["tasks"]
TASKS = _build_tasks()


def check_task_id(task_id) -> int:
    """Host-side check: an int in 0..9 (raises UnknownTaskError naming the value)."""
    try:
        i = int(task_id)
        ok = i == task_id and 0 <= i < len(TASKS)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise UnknownTaskError(f"unknown task id {task_id!r}; LIBERO-10 task ids are 0..{len(TASKS) - 1}")
    return i


# Goal predicates and fixture arguments as LIBERO's BDDL `:goal` spells them (its `Turnon`,
# `On` for both object and region targets; `Close` of a drawer names the drawer's region).
_LIBERO_PREDICATE = {"In": "In", "OnObj": "On", "OnRegion": "On", "Open": "Open",
                     "Close": "Close", "TurnOn": "Turnon"}
_LIBERO_JOINT_ARG = {"drawer_top": "white_cabinet_1_top_region",
                     "drawer_middle": "white_cabinet_1_middle_region",
                     "drawer_bottom": "white_cabinet_1_bottom_region",
                     "stove_knob": "flat_stove_1", "microwave_door": "microwave_1"}
_LIBERO_REGION_SITE = {ours: site for site, (ours, _) in LIBERO_REGIONS.items()}


def libero_goal_name(task: "Task", term) -> str:
    """A goal term in LIBERO's names, e.g. `In(alphabet_soup_1,basket_1_contain_region)`,
    `Turnon(flat_stove_1)`: the BDDL `:goal` clause `(In alphabet_soup_1 ...)` as a call."""
    kind = term[0]
    if kind in ("Open", "Close", "TurnOn"):
        args = (_LIBERO_JOINT_ARG[term[1]],)
    else:
        obj = task.objects[task.slots.index(term[1])]
        target = (task.objects[task.slots.index(term[2])] if kind == "OnObj"
                  else _LIBERO_REGION_SITE[term[2]])
        args = (obj, target)
    return f"{_LIBERO_PREDICATE[kind]}({','.join(args)})"


def libero_goal_names(task_id) -> tuple[str, ...]:
    """LIBERO names of a task's goal terms, in `TASKS[task_id].goal` order (the order of
    `sim.success`'s goal_0..goal_2)."""
    task = TASKS[check_task_id(task_id)]
    return tuple(libero_goal_name(task, term) for term in task.goal)
