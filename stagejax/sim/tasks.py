"""The ten LIBERO-10 tasks (benchmark order): instruction, objects -> slots, fixtures, goals.

Slot layout shared by every task (one MJX structure, see scene.py):
  object slots 0..6  one collision box each (the AABB of the LIBERO object's collision boxes)
  slot 7             the basket (LIBERO's 5 collision boxes), a free body like in LIBERO
Fixtures (static bodies, parked far away in tasks that do not use them): cabinet (3 slide
drawers), stove (knob hinge), microwave (door hinge), caddy, wine rack.

Goal terms are tuples:
  ("In", slot, region)            LIBERO In: root-body position inside the region box
  ("OnObj", slot, plate_slot)     LIBERO On(object, object): plate not above, contact, xy<0.03
  ("OnRegion", slot, region)      LIBERO On(object, region site) incl. touching the site's body
  ("Open"|"Close", joint)         joint thresholds; joint in FIXTURE_JOINTS
  ("TurnOn", "stove_knob")        knob q >= 0.5
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

from stagejax._host import NUM_INIT_STATES, NUM_TASKS  # noqa: F401 (re-exported for sim and up)
from stagejax.errors import UnknownTaskError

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
    index: int
    name: str
    language: str
    scene: str  # "living_room" | "kitchen" | "study"
    objects: tuple[str, ...]  # LIBERO object names (e.g. "alphabet_soup_1"), slot order
    slots: tuple[int, ...]  # slot index of each object
    fixtures: tuple[str, ...]  # fixtures in use
    goal: tuple[tuple, ...]
    init_fixture_q: dict  # LIBERO-start fixture joint values named in the task text

    def slot_of(self, obj: str) -> int:
        if obj not in self.objects:
            raise UnknownTaskError(f"task {self.index} has no object {obj!r}; it has {list(self.objects)}")
        return self.slots[self.objects.index(obj)]


def _build_tasks():
    with open(_DATA) as f:
        data = json.load(f)
    out = []
    for t in data["tasks"]:
        names, slots = [], []
        k = 0
        for j in t["joints"]:
            if j["type"] != "free":
                continue
            obj = j["name"][: -len("_joint0")]
            names.append(obj)
            if obj == "basket_1":
                slots.append(BASKET_SLOT)
            else:
                slots.append(k)
                k += 1
        fixtures = tuple(sorted({LIBERO_FIXTURE_BODIES[b["body"]] for b in t["bodies"]
                                 if b["body"] in LIBERO_FIXTURE_BODIES}, key=FIXTURES.index))
        scene = t["name"].split("_SCENE")[0].lower()
        s = dict(zip(names, slots))
        i = t["index"]
        goal = {
            0: lambda: (("In", s["alphabet_soup_1"], "basket_contain"), ("In", s["tomato_sauce_1"], "basket_contain")),
            1: lambda: (("In", s["cream_cheese_1"], "basket_contain"), ("In", s["butter_1"], "basket_contain")),
            2: lambda: (("TurnOn", "stove_knob"), ("OnRegion", s["moka_pot_1"], "stove_cook")),
            3: lambda: (("Close", "drawer_bottom"), ("In", s["akita_black_bowl_1"], "cabinet_bottom")),
            4: lambda: (("OnObj", s["porcelain_mug_1"], s["plate_1"]), ("OnObj", s["white_yellow_mug_1"], s["plate_2"])),
            5: lambda: (("In", s["black_book_1"], "caddy_back"),),
            6: lambda: (("OnObj", s["porcelain_mug_1"], s["plate_1"]),
                ("OnRegion", s["chocolate_pudding_1"], "table_plate_right")),
            7: lambda: (("In", s["alphabet_soup_1"], "basket_contain"), ("In", s["cream_cheese_1"], "basket_contain")),
            8: lambda: (("OnRegion", s["moka_pot_1"], "stove_cook"), ("OnRegion", s["moka_pot_2"], "stove_cook"),
                ("TurnOn", "stove_knob")),
            9: lambda: (("In", s["white_yellow_mug_1"], "microwave_heating"), ("Close", "microwave_door")),
        }[i]()
        init_q = {3: {"drawer_bottom": "open"}, 8: {"stove_knob": "on"}, 9: {"microwave_door": "open"}}.get(i, {})
        out.append(Task(i, t["name"], t["language"], scene, tuple(names), tuple(slots), fixtures, goal, init_q))
    return tuple(out)


TASKS = _build_tasks()
if len(TASKS) != NUM_TASKS:  # the packaged table must match the count every layer sizes by
    raise RuntimeError(f"{_DATA}: {len(TASKS)} tasks, expected LIBERO-10's {NUM_TASKS}")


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


def goal_term_name(term) -> str:
    kind = term[0]
    if kind in ("Open", "Close", "TurnOn"):
        return f"{kind}({term[1]})"
    return f"{kind}(slot{term[1]},{term[2]})"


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
