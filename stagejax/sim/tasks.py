"""The tasks in the simulator. The sim keeps one scene row per LIBERO-10 scene (`SCENE_ROWS`,
a row of `data/libero10.json`: its objects -> slots, fixtures) and a task table that maps
each task to its scene row (`layout`), its goal in slot form and its record (stages, plan):
`TASKS` are the study's records of `stagejax.task_registry` (ids 0..NUM_TASKS - 1:
LIBERO-10's ten, benchmark order), `ALL_TASKS` those followed by the pretraining corpus's
sub-tasks (`stagejax.corpus_registry`, ids NUM_TASKS, NUM_TASKS + 1, ...). `build_scene`
builds one scene for a task table (default `ALL_TASKS`), so the demos and the corpus run in
one compiled program. A new task is a record set in one of the ten scenes (`place_task`);
this module only reads its goal and scene.

Slot layout shared by every scene (one MJX structure, see scene.py):
  object slots 0..6  one collision box each (the AABB of the LIBERO object's collision boxes)
  slot 7             the basket (LIBERO's 5 collision boxes), a free body like in LIBERO
Fixtures (static bodies, parked far away in scenes that do not use them): cabinet (3 slide
drawers), stove (knob hinge), microwave (door hinge), caddy, wine rack.

Goal terms of a `Task` are tuples (the record names objects; here they are slots):
  ("In", slot, region)            LIBERO In: root-body position inside the region box
  ("OnObj", slot, plate_slot)     LIBERO On(object, object): plate not above, contact, xy<0.03
  ("OnRegion", slot, region)      LIBERO On(object, region site) incl. touching the site's body
  ("Open"|"Close", joint)         joint thresholds; joint in FIXTURE_JOINTS
  ("TurnOn", "stove_knob")        knob q >= 0.5
`goal_table(tasks)` is the same as integer rows, what the traced `sim.success` evaluates.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass

import numpy as np

from stagejax import corpus_registry, task_registry
from stagejax._host import NUM_INIT_STATES  # noqa: F401 (re-exported for sim and up)
from stagejax.errors import UnknownTaskError
from stagejax.task_registry import NUM_TASKS, TaskSpec  # noqa: F401 (NUM_TASKS re-exported)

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
           "table_plate_left", "table_plate_right", "table_spot")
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
    "stagejax_kitchen_table_spot_region": ("table_spot", "table"),
}
# Region sites of our own, by scene row (LIBERO's site format): scene 8 (two moka pots and the
# stove) has no free target but the stove, so the corpus's sub-task there goes to an empty
# spot of the table, a box like LIBERO's kitchen-table init regions (5 cm half-width, at the
# table body's origin height 0.875, unrotated), clear of the pots' and the stove's regions.
EXTRA_SITES = {8: ({"name": "stagejax_kitchen_table_spot_region", "body": "table",
                    "pos": [0.10, -0.14, 0.875], "size": [0.05, 0.05, 0.007],
                    "xmat": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},)}


@dataclass(frozen=True)
class SceneRow:
    """One LIBERO-10 scene, a row of libero10.json (what a record's `layout` names): its free
    objects in slot order and its fixtures. The sim's per-scene numbers are indexed by it."""

    layout: int
    name: str  # LIBERO's task name of the row, e.g. "KITCHEN_SCENE3_turn_on_the_stove..."
    language: str  # LIBERO's instruction of the row
    scene: str  # "living_room" | "kitchen" | "study"
    objects: tuple[str, ...]  # LIBERO object names (e.g. "alphabet_soup_1"), slot order
    slots: tuple[int, ...]  # slot index of each object
    fixtures: tuple[str, ...]  # fixtures in use

    def slot_of(self, obj: str) -> int:
        if obj not in self.objects:
            raise UnknownTaskError(f"scene {self.layout} ({self.name}) has no object {obj!r}; "
                                   f"it has {list(self.objects)}")
        return self.slots[self.objects.index(obj)]


@dataclass(frozen=True)
class Task:
    """A task record (`task_registry.TaskSpec`) placed in its LIBERO-10 scene row: the row's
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
    layout: int  # the scene row (libero10.json row) it is set in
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


def _scene_row(layout: int, row: dict) -> SceneRow:
    names, slots = _scene_objects(row)
    fixtures = tuple(sorted({LIBERO_FIXTURE_BODIES[b["body"]] for b in row["bodies"]
                             if b["body"] in LIBERO_FIXTURE_BODIES}, key=FIXTURES.index))
    return SceneRow(layout, row["name"], row["language"], row["name"].split("_SCENE")[0].lower(),
                    names, slots, fixtures)


MAX_TERMS = 3  # goal terms a task may have (the traced success pads to this many)


def place_task(spec: TaskSpec, index: int) -> Task:
    """`spec` in its layout's LIBERO scene as task `index` (UnknownTaskError naming what the
    record refers to and the scene lacks)."""
    if not 0 <= spec.layout < len(SCENE_ROWS):
        raise UnknownTaskError(f"task {index}: layout {spec.layout} is not a LIBERO-10 scene "
                               f"(0..{len(SCENE_ROWS) - 1})")
    row = SCENE_ROWS[spec.layout]
    if spec.name is None and spec.language != row.language:
        raise UnknownTaskError(f"task {index}: the record has no name of its own, so it is "
                               f"LIBERO's {row.name!r}, whose instruction is "
                               f"{row.language!r}, not {spec.language!r}")
    if len(spec.goal) > MAX_TERMS:
        raise UnknownTaskError(f"task {index}: {len(spec.goal)} goal terms; the sim evaluates "
                               f"at most {MAX_TERMS}")
    task = Task(index, spec.name or row.name, spec.language, row.scene, row.objects, row.slots,
                row.fixtures, (), dict(spec.init_fixture_q), spec.layout, spec)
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


def place_tasks(specs) -> tuple[Task, ...]:
    """A task table: record i placed as task i."""
    return tuple(place_task(spec, i) for i, spec in enumerate(specs))


# goal_table's kind codes (0: no term, which holds)
GOAL_CODES = {"In": 1, "OnObj": 2, "OnRegion": 3, "Open": 4, "Close": 5, "TurnOn": 6}


def goal_table(tasks) -> np.ndarray:
    """int32[T, MAX_TERMS, 3]: each task's goal terms as (kind code, a, b), padded with
    (0, 0, 0): In / OnRegion (slot, region index), OnObj (slot, plate slot), a fixture term
    (joint index, 0)."""
    out = np.zeros((len(tasks), MAX_TERMS, 3), np.int32)
    for i, task in enumerate(tasks):
        for j, term in enumerate(task.goal):
            kind = term[0]
            if kind in ("Open", "Close", "TurnOn"):
                row = (FIXTURE_JOINTS.index(term[1]), 0)
            elif kind == "OnObj":
                row = (term[1], term[2])
            else:
                row = (term[1], REGIONS.index(term[2]))
            out[i, j] = (GOAL_CODES[kind], *row)
    return out


with open(_DATA) as _f:
    _LIBERO = json.load(_f)["tasks"]
SCENE_ROWS: tuple[SceneRow, ...] = tuple(_scene_row(i, row) for i, row in enumerate(_LIBERO))
# the default scene's task table (`corpus_registry.TASK_TABLE`): the study's, ids
# 0..NUM_TASKS - 1, then the corpus's sub-tasks, ids NUM_TASKS, NUM_TASKS + 1, ...
ALL_TASKS: tuple[Task, ...] = place_tasks(corpus_registry.TASK_TABLE)
TASKS: tuple[Task, ...] = ALL_TASKS[:len(task_registry.TASKS)]
CORPUS_TASKS: tuple[Task, ...] = ALL_TASKS[len(task_registry.TASKS):]


def corpus_task_id(name: str) -> int:
    """The sim task id of a corpus record (UnknownTaskError naming the known ones)."""
    for t in CORPUS_TASKS:
        if t.name == name:
            return t.index
    raise UnknownTaskError(f"no corpus sub-task {name!r}; they are "
                           f"{', '.join(t.name for t in CORPUS_TASKS)}")


def check_task_id(task_id, n_tasks: int | None = None) -> int:
    """Host-side check: a study task id (0..NUM_TASKS - 1), or with `n_tasks` an id of a
    scene's task table of that length (the corpus's sub-tasks follow the study's); raises
    UnknownTaskError naming the value."""
    n = len(TASKS) if n_tasks is None else int(n_tasks)
    try:
        i = int(task_id)
        ok = i == task_id and 0 <= i < n
    except (TypeError, ValueError):
        ok = False
    if not ok:
        what = "LIBERO-10 task ids" if n_tasks is None else "the scene's task ids"
        raise UnknownTaskError(f"unknown task id {task_id!r}; {what} are 0..{n - 1}")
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
