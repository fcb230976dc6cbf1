"""The task plans: each task record's `plan` (`task_registry.PlanStep`s) turned into phases.

A plan is a list of steps, each a primitive (`STEPS[kind]`) applied to the task's objects with
the step's options, covering the next one or more fine stages in order; the retract closes
it. `task_plan` builds one task's `TaskPlan` from its host-side `Geometry` and its record:
the phase list in the canonical subgoal order and in the swapped one (the same list twice
unless the record says `either_order`). A new task made of known steps is one record in
`stagejax.task_registry`; a new kind of step is one builder here; `task_plans` runs them all.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

from stagejax.data.experts.machine import LATCH, YAW_KEEP, Phase, PlanTable, pack_plans
from stagejax.data.experts.primitives import (HALF_PI, Geometry, back_off, door_close,
                                              drawer_close, grasp_dz, knob_on, pick, place,
                                              region_point, resolve_retry, retract,
                                              two_object_plan)
from stagejax.data.experts.view import P_ROOT
from stagejax.sim.tasks import ALL_TASKS, BASKET_SLOT, REGIONS, Task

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


class TaskPlan(NamedTuple):
    """One task's phase lists in both subgoal orders."""

    canonical: list[Phase]
    swapped: list[Phase]  # the canonical list again where the order is fixed
    swappable: bool


Slots = dict  # object name -> slot index of the task


class StepKind(NamedTuple):
    """A plan step's builder `build(geometry, slots, first_stage, *objects, **options)` ->
    phases, and how many consecutive fine stages (from first_stage) those phases cover."""

    stages: int
    build: Callable[..., list[Phase]]


# ----------------------------------------------------------------------------- steps


def _into_basket(g: Geometry, s: Slots, k: int, obj: str, y: float) -> list[Phase]:
    """Tasks 0, 1, 7: `obj` into the basket, released at `y` across it (the two objects of a
    task go to either side)."""
    basket = region_point("basket_contain")
    # basket rim over the region centre; the release keeps the palm RIM_CLEAR over it
    rim = float(g.cen_w[BASKET_SLOT, 2] + g.ext[BASKET_SLOT, 2]) - BASKET_REGION_Z
    h = float(g.half[s[obj], 2])
    release = max(-BASKET_REGION_Z + 0.04 + h, rim + RIM_CLEAR - PALM_UNDER - grasp_dz(g, s[obj]))
    return (pick(g, s[obj], k) +
            place(g, s[obj], basket, k + 1, carry_root=False, release_dz=release,
                  clear_dz=0.07 + h + 0.05, xy=(0.0, y), xy_noise=0.012) + [back_off(k + 1)])


def _onto_plate(g: Geometry, s: Slots, k: int, obj: str, plate_obj: str) -> list[Phase]:
    """Stages k, k + 1: `obj` (upright) onto the plate `plate_obj` (tasks 4, 6)."""
    sl, plate = s[obj], s[plate_obj]
    bottom = g.bottom(sl)  # root -> box bottom (upright)
    plate_top = float(g.cen_w[plate, 2] + g.ext[plate, 2])
    goal = P_ROOT + plate
    rel = plate_top - bottom + 0.006
    return pick(g, sl, k) + place(g, sl, goal, k + 1, carry_root=True, release_dz=rel,
                                  clear_dz=rel + 0.10, xy_noise=0.008) + [back_off(k + 1)]


def _beside_plate(g: Geometry, s: Slots, k: int, obj: str, plate_obj: str) -> list[Phase]:
    """Task 6: the pudding to the right of the plate, next to the mug on it."""
    sl = s[obj]
    bottom = g.bottom(sl)  # root -> box bottom (upright)
    # right of the plate (PUDDING_DY from its root, inside table_plate_right);
    # the plate root is -bottom(plate) over the table top
    plate = s[plate_obj]
    goal = P_ROOT + plate
    rel = -bottom + 0.008 + g.bottom(plate)
    # the pudding lands next to the mug: a full open swings the left pad
    # 1.7 cm towards it (knocked the mug off the plate). Open only to a 6 cm gap
    # (grip -0.5: released, pads ~7 mm clear of the pudding) and lift clear of
    # the mug's rim before the retract opens the hand fully.
    pl = place(g, sl, goal, k + 1, carry_root=True, release_dz=rel, clear_dz=rel + 0.10,
               xy=(0.0, PUDDING_DY), xy_noise=0.006)
    pl[-1] = dataclasses.replace(pl[-1], grip=PUDDING_RELEASE_GRIP)
    bo = dataclasses.replace(back_off(k + 1, dz=0.13, dy=0.02), grip=PUDDING_RELEASE_GRIP)
    return pick(g, sl, k) + pl + [bo]


def _onto_stove(g: Geometry, s: Slots, k: int, obj: str, clear: float, xy_noise: float,
                xy=(0.0, 0.0)) -> list[Phase]:
    """A moka pot onto the stove's burner, carried `clear` over the release (tasks 2, 8)."""
    cook, sl = region_point("stove_cook"), s[obj]
    bottom = g.bottom(sl)
    rel = 0.0025 + 0.02 - bottom + 0.006  # burner top is 2 cm over the site
    return pick(g, sl, k) + place(g, sl, cook, k + 1, carry_root=True, release_dz=rel,
                                  clear_dz=rel + clear, xy=xy, xy_noise=xy_noise) + [back_off(k + 1)]


def _onto_table(g: Geometry, s: Slots, k: int, obj: str, region: str, clear: float = 0.12,
                xy_noise: float = 0.01) -> list[Phase]:
    """`obj` (upright) set down on the table inside a table region (the corpus's scene-8 spot),
    carried `clear` over the release; the region's centre is its site, at the table body's
    origin height (`Geometry.table_top` over it is the surface)."""
    sl = s[obj]
    site_z = float(g.region_pos[REGIONS.index(region), 2])  # a table region: world = table frame
    rel = g.table_top - site_z - g.bottom(sl) + 0.006
    return pick(g, sl, k) + place(g, sl, region_point(region), k + 1, carry_root=True,
                                  release_dz=rel, clear_dz=rel + clear, xy_noise=xy_noise) + [
        back_off(k + 1)]


def _into_drawer(g: Geometry, s: Slots, k: int, obj: str, xy=(0.0, -0.013),
                 top_grasp: bool | None = None) -> list[Phase]:
    """Task 3: the bowl into the open bottom drawer, released at `xy` from the region centre
    (`top_grasp`: `pick`'s `top`, for the corpus's tall wine bottle)."""
    sl = s[obj]
    bottom = g.bottom(sl)
    reg = region_point("cabinet_bottom")
    # drawer floor top is 0.0208 over the cabinet origin; region centre is 0.047 over it
    rel = 0.0208 - 0.047 - bottom + 0.005
    return pick(g, sl, k, top_grasp) + place(g, sl, reg, k + 1, carry_root=True, release_dz=rel,
                                  clear_dz=rel + 0.14, xy=tuple(xy), xy_noise=0.004) + [
        back_off(k + 1, dz=0.06)]


def _into_caddy(g: Geometry, s: Slots, k: int, obj: str, region: str = "caddy_back",
                yaw: float | None = -HALF_PI) -> list[Phase]:
    """Task 5: the book into the caddy's back compartment, upright, spine along y (`yaw`;
    None keeps the object's heading). `region`: another compartment (the corpus's)."""
    sl = s[obj]
    reg = region_point(region)
    rel = -0.0605 + 0.014  # root just above the region bottom
    return pick(g, sl, k) + place(g, sl, reg, k + 1, carry_root=True, release_dz=rel,
                                  clear_dz=rel + 0.20, xy_noise=0.006, yaw=yaw) + [back_off(k + 1)]


def _into_microwave(g: Geometry, s: Slots, k: int, obj: str, withdraw_stage: int = 2) -> list[Phase]:
    """Task 9: the mug into the microwave through its opening, then the hand back out (in
    fine stage k + `withdraw_stage`: 2, a stage of its own; 1, the place's)."""
    sl = s[obj]
    reg = region_point("microwave_heating")
    bottom = g.bottom(sl)
    rel = 0.024 - 0.096 - bottom + 0.008  # floor top 0.024 over the microwave origin
    return (pick(g, sl, k) +
            place(g, sl, reg, k + 1, carry_root=True, release_dz=rel, clear_dz=rel + 0.01,
                  xy=(0.0, -0.02), xy_noise=0.006, via=(0.0, -0.22, 0.012)) +
            [Phase(k + withdraw_stage, LATCH, offset=(0, -0.24, 0.0), noise=(0.01, 0.02, 0.01, 0),
                   speed=0.7, tol=0.02, max_steps=40, yaw_mode=YAW_KEEP, name="withdraw")])


STEPS: dict[str, StepKind] = {
    "into_basket": StepKind(2, _into_basket),
    "onto_plate": StepKind(2, _onto_plate),
    "beside_plate": StepKind(2, _beside_plate),
    "onto_stove": StepKind(2, _onto_stove),
    "into_drawer": StepKind(2, _into_drawer),
    "onto_table": StepKind(2, _onto_table),
    "into_caddy": StepKind(2, _into_caddy),
    "into_microwave": StepKind(3, _into_microwave),
    # the corpus's: the withdrawal ends the place, as every other place's back-off does
    "in_microwave": StepKind(2, lambda g, s, k, obj: _into_microwave(g, s, k, obj, withdraw_stage=1)),
    "knob_on": StepKind(1, lambda g, s, k: knob_on(k)),
    "close_drawer": StepKind(1, lambda g, s, k: drawer_close(k)),
    "close_door": StepKind(2, lambda g, s, k: door_close(k, k + 1)),
}


def task_plan(g: Geometry, task: Task) -> TaskPlan:
    """One task's plan from its record's steps (ValueError naming the task and the step)."""
    spec, slots = task.spec, dict(zip(task.objects, task.slots))
    parts, k = [], 1
    for st in spec.plan:
        where = f"task {task.index} ({task.language!r}), plan step {st.kind!r}"
        if st.kind not in STEPS:
            raise ValueError(f"{where}: unknown step; steps are {', '.join(STEPS)}")
        if missing := [o for o in st.objects if o not in slots]:
            raise ValueError(f"{where}: no object {missing} in its scene; it has {list(task.objects)}")
        kind = STEPS[st.kind]
        parts.append(kind.build(g, slots, k, *st.objects, **dict(st.options)))
        k += kind.stages
    if spec.either_order:
        if [STEPS[st.kind].stages for st in spec.plan] != [2, 2]:
            raise ValueError(f"task {task.index}: either_order needs two two-stage steps")
        # two independent subgoals (stages 1-2 and 3-4), then the retract (stage 5)
        return TaskPlan(*[two_object_plan(parts[0], parts[1], retract(k), sw) for sw in (False, True)], True)
    plan = resolve_retry([ph for part in parts for ph in part] + retract(k))
    return TaskPlan(plan, plan, False)


def task_plans(scene, tasks: tuple[Task, ...] | None = None) -> tuple[list, list]:
    """(canonical, swapped) phase lists of every task (default the scene's task table), and
    which tasks can swap."""
    tasks = scene.tasks if tasks is None else tasks
    plans, swappable = [], []
    for t in tasks:
        plan = task_plan(Geometry(scene, t.layout), t)
        plans.append([plan.canonical, plan.swapped])
        swappable.append(plan.swappable)
    return plans, swappable


def pack_checked(plans: list, swappable: list, tasks: tuple[Task, ...] = ALL_TASKS) -> PlanTable:
    """`task_plans`' output for `tasks` (default the default scene's table), checked (each
    stage one contiguous run of phases, all of 1..K_tau, retract last) and packed into the
    machine's PlanTable (host)."""
    if len(plans) != len(tasks):
        raise ValueError(f"{len(plans)} task plans for a table of {len(tasks)} tasks")
    for t, variants in enumerate(plans):
        n = len(tasks[t].spec.fine_stages)
        for v, phases in enumerate(variants):
            blocks = []
            for p in phases:
                if not blocks or blocks[-1] != p.stage:
                    blocks.append(p.stage)
            if sorted(blocks) != list(range(1, n + 1)) or blocks[-1] != n:
                raise ValueError(f"task {t} variant {v}: stage blocks {blocks} are not a "
                                 f"contiguous ordering of 1..{n} ending with retract")
    return pack_plans(plans, swappable)
