"""The source checkpoint's own sub-tasks (the `disjoint` pretraining corpus), one record each.

GR00T N1.6, the study's source, had never done LIBERO-10's sub-tasks. These records are
pick-and-place sub-tasks set in the LIBERO-10 scenes whose (object, target) pair is in no
study sub-task: the scenes' other objects (ketchup, milk, orange juice, the red coffee mug,
the frying pan, the wine bottle), and study objects carried to other targets (the book and
the yellow and white mug into the caddy's side compartments, the white mug into the
microwave or beside the plate). Each is a `task_registry.TaskSpec` (layout, goal terms, fine
stages with what each does in the corpus's words, the expert plan as primitive steps), so a
new corpus sub-task is one record here; the simulator places them after the study's tasks
(task ids NUM_TASKS, NUM_TASKS + 1, ... in this order: 10, 11, ...; `sim.tasks.ALL_TASKS`),
the experts run them in their scene and `sim.success` judges them by their own goal terms
with LIBERO's predicates.

Each record's fine stages are a pick ("grasp") and its place, then the retract every record
gets (`TaskSpec.fine_stages`). The retract stays in the corpus although the study's tasks
end with one too: it has no object and no target, GR00T's pretraining data (robot episodes
that end at rest) had it, and its words ("retract", "arms") are study words the frozen
stub must know. The fixture sub-tasks (the stove's button, closing the drawer or the door)
stay out: they are study sub-tasks themselves.

`goal_pairs(spec)` reads a record's (object kind, target kind) off its goal terms, and
`STUDY_PAIRS` are those of the study's tasks (a fixture term as (joint, predicate));
`tests/test_pretrain_corpus.py` checks that no corpus record's pair is a study pair.
JAX-free, like `task_registry`.
"""

from __future__ import annotations

from stagejax import task_registry
from stagejax._registry import Registry
from stagejax.task_registry import Subtask, TaskSpec, as_subgoal, pick_place, step


def instance_kind(name: str) -> str:
    """A LIBERO instance's kind: "plate_2" -> "plate", "moka_pot_1" -> "moka_pot"."""
    return name.rsplit("_", 1)[0] if name.rsplit("_", 1)[-1].isdigit() else name


def goal_pairs(spec: TaskSpec) -> frozenset[tuple[str, str]]:
    """The (object kind, target kind) of each goal term of a record, read off the goal
    LIBERO judges it by: In / On a region -> (object, region), On an object -> (object, that
    object's kind), a fixture term -> (joint, predicate)."""
    out = set()
    for term in spec.goal:
        if term[0] in ("In", "OnRegion", "OnObj"):
            out.add((instance_kind(term[1]), instance_kind(term[2])))
        else:
            out.add((term[1], term[0]))
    return frozenset(out)


STUDY_PAIRS: frozenset[tuple[str, str]] = frozenset(
    p for t in task_registry.TASKS for p in goal_pairs(t))


def _record(name: str, layout: int, obj: str, noun: str, kind: str, where: str, goal: tuple,
            plan_step) -> TaskSpec:
    """One pick-and-place sub-task: `obj` (LIBERO instance, called `noun` in the corpus's
    prompts) to `where` (as the prompts name it), judged by `goal`, done by `plan_step`."""
    relation = {"put_in": "in", "put_on": "on", "put_right_of": "to the right of"}[kind]
    fine = pick_place(f"Pick up the {noun}", f"Place the {noun} {relation} the {where}", obj, 0,
                      Subtask(kind, noun, where))
    return TaskSpec(f"put the {noun} {relation} the {where}", layout, (goal,), fine,
                    (as_subgoal(fine[1], 1),), (plan_step,), name=name)


def _into_basket(name: str, layout: int, obj: str, noun: str) -> TaskSpec:
    return _record(name, layout, obj, noun, "put_in", "basket", ("In", obj, "basket_contain"),
                   step("into_basket", obj, y=0.0))


def _on_plate(name: str, layout: int, obj: str, noun: str, plate: str, where: str) -> TaskSpec:
    return _record(name, layout, obj, noun, "put_on", where, ("OnObj", obj, plate),
                   step("onto_plate", obj, plate))


CORPUS_TASKS: tuple[TaskSpec, ...] = (
    # the living-room basket scenes: the objects no LIBERO-10 goal moves
    _into_basket("s0_ketchup_in_basket", 0, "ketchup_1", "ketchup"),
    _into_basket("s0_milk_in_basket", 0, "milk_1", "milk"),
    _into_basket("s1_milk_in_basket", 1, "milk_1", "milk"),
    _into_basket("s1_orange_juice_in_basket", 1, "orange_juice_1", "orange juice"),
    _into_basket("s7_ketchup_in_basket", 7, "ketchup_1", "ketchup"),
    # the plate scenes: the red coffee mug (no study goal moves it), the pudding onto the plate
    _on_plate("s4_red_mug_on_left_plate", 4, "red_coffee_mug_1", "red coffee mug", "plate_1",
              "left plate"),
    _on_plate("s4_red_mug_on_right_plate", 4, "red_coffee_mug_1", "red coffee mug", "plate_2",
              "right plate"),
    _on_plate("s6_red_mug_on_plate", 6, "red_coffee_mug_1", "red coffee mug", "plate_1", "plate"),
    _on_plate("s6_pudding_on_plate", 6, "chocolate_pudding_1", "chocolate pudding", "plate_1",
              "plate"),
    # the study scene: the caddy's side compartments
    _record("s5_book_in_right_compartment", 5, "black_book_1", "book", "put_in",
            "right compartment of the caddy", ("In", "black_book_1", "caddy_right"),
            step("into_caddy", "black_book_1", region="caddy_right")),
    _record("s5_mug_in_left_compartment", 5, "white_yellow_mug_1", "yellow and white mug",
            "put_in", "left compartment of the caddy", ("In", "white_yellow_mug_1", "caddy_left"),
            step("into_caddy", "white_yellow_mug_1", region="caddy_left", yaw=None)),
    # the kitchens: the other mug into the microwave, the frying pan onto the stove, the wine
    # bottle into the open drawer (taken by its top: the closing pads tipped the light bottle)
    _record("s9_white_mug_in_microwave", 9, "porcelain_mug_1", "white mug", "put_in",
            "microwave", ("In", "porcelain_mug_1", "microwave_heating"),
            step("in_microwave", "porcelain_mug_1")),
    _record("s2_frying_pan_on_stove", 2, "chefmate_8_frypan_1", "frying pan", "put_on",
            "stove", ("OnRegion", "chefmate_8_frypan_1", "stove_cook"),
            step("onto_stove", "chefmate_8_frypan_1", clear=0.12, xy_noise=0.01)),
    _record("s3_wine_bottle_in_bottom_drawer", 3, "wine_bottle_1", "wine bottle", "put_in",
            "open bottom drawer of the white cabinet", ("In", "wine_bottle_1", "cabinet_bottom"),
            step("into_drawer", "wine_bottle_1", xy=(0.0, -0.04), top_grasp=True)),
    # scene 8: the left moka pot to an empty spot of the table (a region of our own,
    # sim.tasks.EXTRA_SITES: the stove is the study's target for both pots)
    _record("s8_moka_pot_to_table_spot", 8, "moka_pot_2", "left moka pot", "put_on",
            "empty spot on the table", ("OnRegion", "moka_pot_2", "table_spot"),
            step("onto_table", "moka_pot_2", region="table_spot")),
)
# Not here: the white or red mug to the right of the plate (scene 6) fails
# LIBERO's On(region) test by its own geometry: On needs the root 2 mm over the table-top
# site, and a standing mug's root is 2 mm under (white) or 2 mm over (red) its bottom (the
# experts reached it in 0 and 4 of 10).

_REGISTRY: Registry[TaskSpec] = Registry("corpus sub-task", CORPUS_TASKS)  # refuses a repeated name

# The sim's default task table: the study's tasks (ids 0..NUM_TASKS - 1), then these.
TASK_TABLE: tuple[TaskSpec, ...] = task_registry.TASKS + CORPUS_TASKS
names = _REGISTRY.names


def task_id(name: str) -> int:
    """A corpus record's task id in TASK_TABLE (ConfigError naming the known names)."""
    _REGISTRY.get(name)
    return task_registry.NUM_TASKS + names().index(name)


def by_name(wanted) -> tuple[TaskSpec, ...]:
    """The records named in `wanted` (all of them for an empty selection), in registry order;
    ConfigError naming the unknown names and the known ones."""
    return _REGISTRY.select(wanted)
