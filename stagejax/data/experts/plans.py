"""The ten task plans: one builder per task in `PLAN_BUILDERS`, keyed by task index.

A builder takes the task's host-side `Geometry` and its object -> slot map and returns a
`TaskPlan`: the phase list in the canonical subgoal order and in the swapped one (the same list
twice where the instruction fixes the order). Adding or changing a task's plan touches only its
builder; `task_plans` runs them all.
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
from stagejax.data.stages import NUM_STAGES
from stagejax.sim.tasks import BASKET_SLOT, TASKS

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
PlanBuilder = Callable[[Geometry, Slots], TaskPlan]


def _either_order(first: list[Phase], second: list[Phase]) -> TaskPlan:
    """Two independent subgoals (stages 1-2 and 3-4), then the retract (stage 5)."""
    return TaskPlan(*[two_object_plan(first, second, retract(5), sw) for sw in (False, True)], True)


def _fixed_order(seq: list[Phase]) -> TaskPlan:
    plan = resolve_retry(seq)
    return TaskPlan(plan, plan, False)


# ----------------------------------------------------------------------------- builders


def _two_into_basket(a: str, b: str) -> PlanBuilder:
    """Tasks 0, 1, 7: objects `a` then `b` into the basket."""

    def build(g: Geometry, s: Slots) -> TaskPlan:
        basket = region_point("basket_contain")
        # basket rim over the region centre; the release keeps the palm RIM_CLEAR over it
        rim = float(g.cen_w[BASKET_SLOT, 2] + g.ext[BASKET_SLOT, 2]) - BASKET_REGION_Z

        def into_basket(obj, k, y):
            h = float(g.half[s[obj], 2])
            release = max(-BASKET_REGION_Z + 0.04 + h, rim + RIM_CLEAR - PALM_UNDER - grasp_dz(g, s[obj]))
            return (pick(g, s[obj], k) +
                    place(g, s[obj], basket, k + 1, False, release_dz=release,
                          clear_dz=0.07 + h + 0.05, xy=(0.0, y), xy_noise=0.012) + [back_off(k + 1)])

        return _either_order(into_basket(a, 1, -0.022), into_basket(b, 3, 0.022))

    return build


def _onto_plate(g: Geometry, s: Slots, obj: str, plate: int, k: int) -> list[Phase]:
    """Stages k, k + 1: `obj` (upright) onto the plate in slot `plate`."""
    sl = s[obj]
    bottom = g.bottom(sl)  # root -> box bottom (upright)
    plate_top = float(g.cen_w[plate, 2] + g.ext[plate, 2])
    goal = P_ROOT + plate
    rel = plate_top - bottom + 0.006
    return pick(g, sl, k) + place(g, sl, goal, k + 1, True, rel, rel + 0.10,
                                  xy_noise=0.008) + [back_off(k + 1)]


def _mugs_on_plates(g: Geometry, s: Slots) -> TaskPlan:
    """Task 4: the porcelain mug onto plate_1, the white-yellow mug onto plate_2."""
    return _either_order(_onto_plate(g, s, "porcelain_mug_1", s["plate_1"], 1),
                         _onto_plate(g, s, "white_yellow_mug_1", s["plate_2"], 3))


def _mug_on_plate_pudding_beside(g: Geometry, s: Slots) -> TaskPlan:
    """Task 6: the porcelain mug onto the plate, the pudding to the right of the plate."""
    sl, k = s["chocolate_pudding_1"], 3
    bottom = g.bottom(sl)  # root -> box bottom (upright)
    # right of the plate (PUDDING_DY from its root, inside table_plate_right);
    # the plate root is -bottom(plate) over the table top
    plate = s["plate_1"]
    goal = P_ROOT + plate
    rel = -bottom + 0.008 + g.bottom(plate)
    # the pudding lands next to the mug: a full open swings the left pad
    # 1.7 cm towards it (knocked the mug off the plate). Open only to a 6 cm gap
    # (grip -0.5: released, pads ~7 mm clear of the pudding) and lift clear of
    # the mug's rim before the retract opens the hand fully.
    pl = place(g, sl, goal, k + 1, True, rel, rel + 0.10, xy=(0.0, PUDDING_DY), xy_noise=0.006)
    pl[-1] = dataclasses.replace(pl[-1], grip=PUDDING_RELEASE_GRIP)
    bo = dataclasses.replace(back_off(k + 1, dz=0.13, dy=0.02), grip=PUDDING_RELEASE_GRIP)
    return _either_order(_onto_plate(g, s, "porcelain_mug_1", s["plate_1"], 1),
                         pick(g, sl, k) + pl + [bo])


def _both_pots_on_stove(g: Geometry, s: Slots) -> TaskPlan:
    """Task 8: both moka pots on the stove; the left one (pot 2, smaller y) first."""
    cook = region_point("stove_cook")
    parts = []
    for n, (obj, dx) in enumerate((("moka_pot_2", 0.046), ("moka_pot_1", -0.046))):
        sl, k = s[obj], 1 + 2 * n
        bottom = g.bottom(sl)
        rel = 0.0025 + 0.02 - bottom + 0.006  # burner top is 2 cm over the site
        parts.append(pick(g, sl, k) + place(g, sl, cook, k + 1, True, rel, rel + 0.19, xy=(dx, 0.0),
                                            xy_noise=0.003) + [back_off(k + 1)])
    return _either_order(parts[0], parts[1])


def _knob_then_pot(g: Geometry, s: Slots) -> TaskPlan:
    """Task 2: turn on the stove, then the moka pot onto it."""
    cook, sl = region_point("stove_cook"), s["moka_pot_1"]
    bottom = g.bottom(sl)
    rel = 0.0025 + 0.02 - bottom + 0.006
    return _fixed_order(knob_on(1) + pick(g, sl, 2) + place(g, sl, cook, 3, True, rel, rel + 0.12,
                                                            xy_noise=0.02) + [back_off(3)] + retract(4))


def _bowl_into_drawer(g: Geometry, s: Slots) -> TaskPlan:
    """Task 3: the bowl into the open bottom drawer, then close it."""
    sl = s["akita_black_bowl_1"]
    bottom = g.bottom(sl)
    reg = region_point("cabinet_bottom")
    # drawer floor top is 0.0208 over the cabinet origin; region centre is 0.047 over it
    rel = 0.0208 - 0.047 - bottom + 0.005
    return _fixed_order(pick(g, sl, 1) + place(g, sl, reg, 2, True, rel, rel + 0.14, xy=(0.0, -0.013),
                                               xy_noise=0.004) + [back_off(2, dz=0.06)] + drawer_close(3)
                        + retract(4))


def _book_into_caddy(g: Geometry, s: Slots) -> TaskPlan:
    """Task 5: the book into the caddy's back compartment, upright, spine along y."""
    sl = s["black_book_1"]
    reg = region_point("caddy_back")
    rel = -0.0605 + 0.014  # root just above the region bottom
    return _fixed_order(pick(g, sl, 1) + place(g, sl, reg, 2, True, rel, rel + 0.20, xy_noise=0.006,
                                               yaw=-HALF_PI) + [back_off(2)] + retract(3))


def _mug_into_microwave(g: Geometry, s: Slots) -> TaskPlan:
    """Task 9: the mug into the microwave, out, round the door, push it shut."""
    sl = s["white_yellow_mug_1"]
    reg = region_point("microwave_heating")
    bottom = g.bottom(sl)
    rel = 0.024 - 0.096 - bottom + 0.008  # floor top 0.024 over the microwave origin
    return _fixed_order(
        pick(g, sl, 1) +
        place(g, sl, reg, 2, True, rel, rel + 0.01, xy=(0.0, -0.02), xy_noise=0.006,
              via=(0.0, -0.22, 0.012)) +
        [Phase(3, LATCH, offset=(0, -0.24, 0.0), noise=(0.01, 0.02, 0.01, 0), speed=0.7, tol=0.02,
               max_steps=40, yaw_mode=YAW_KEEP, name="withdraw")] +
        door_close(4, 5) + retract(6))


PLAN_BUILDERS: dict[int, PlanBuilder] = {
    0: _two_into_basket("alphabet_soup_1", "tomato_sauce_1"),
    1: _two_into_basket("cream_cheese_1", "butter_1"),
    2: _knob_then_pot,
    3: _bowl_into_drawer,
    4: _mugs_on_plates,
    5: _book_into_caddy,
    6: _mug_on_plate_pudding_beside,
    7: _two_into_basket("alphabet_soup_1", "cream_cheese_1"),
    8: _both_pots_on_stove,
    9: _mug_into_microwave,
}


def task_plans(scene) -> tuple[list, list]:
    """(canonical, swapped) phase lists of every task, and which tasks can swap."""
    plans, swappable = [], []
    for t in TASKS:
        if t.index not in PLAN_BUILDERS:
            raise ValueError(f"task {t.index} ({t.language!r}) has no plan builder in "
                             f"experts.plans.PLAN_BUILDERS")
        plan = PLAN_BUILDERS[t.index](Geometry(scene, t.index), {o: sl for o, sl in zip(t.objects, t.slots)})
        plans.append([plan.canonical, plan.swapped])
        swappable.append(plan.swappable)
    return plans, swappable


def pack_checked(plans: list, swappable: list) -> PlanTable:
    """`task_plans`' output, checked (each stage one contiguous run of phases, all of
    1..K_tau, retract last) and packed into the machine's PlanTable (host)."""
    for t, variants in enumerate(plans):
        for v, phases in enumerate(variants):
            blocks = []
            for p in phases:
                if not blocks or blocks[-1] != p.stage:
                    blocks.append(p.stage)
            if sorted(blocks) != list(range(1, NUM_STAGES[t] + 1)) or blocks[-1] != NUM_STAGES[t]:
                raise ValueError(f"task {t} variant {v}: stage blocks {blocks} are not a "
                                 f"contiguous ordering of 1..{NUM_STAGES[t]} ending with retract")
    return pack_plans(plans, swappable)
