"""The study's tasks, one record each (`TaskSpec`); every per-task table derives from these.

A task is what the instruction asks for, stated once: its goal (LIBERO's BDDL `:goal` terms),
its stages in the experts' fine split and in the subgoal split (each stage a phrase, the fine
stages it spans, the oracle's test that it is done and, for a fine stage, what it does in the
pretraining corpus's words: `Stage.does`, a `Subtask`), its expert plan (a list of primitive
steps) and the LIBERO-10 scene it is set in (`layout`, a row of `sim/data/libero10.json`,
which gives its objects, fixtures and init states; `SCENES[layout]` says in words what the
scene holds). `TASKS` is the registry; a task's id is its position, LIBERO-10's benchmark
order. The pretraining corpus's own sub-tasks are records of the same kind in
`stagejax.corpus_registry`; the sim places both in one task table (ids 10, 11, ... after
these), each in its layout's scene row.

Each layer reads the part it interprets, by a function of the records (the module-level
tables are those functions applied to `TASKS`, so a test can pass `TASKS + (variant,)`):

  sim.tasks            the scene facts: objects -> slots, fixtures; the goal in slot form
  data.corpus_prompts  the corpus's prompts (Stage.does, SCENES)
  data.stages          the annotation sets (phrases and fine-stage groups per task)
  data.experts.plans   the expert plans (each `PlanStep.kind` names a step builder there)
  rollout.oracle       the stage predicates (`Stage.done_when`, conditions on the sim state)

The records are declarative (strings and numbers) so that they can sit below every layer
that reads them: a step or condition kind is a name here and code in its interpreter, which
names the task and the kind when it does not know one. JAX-free and MuJoCo-free on purpose,
like `interface_registry`: `data.stages` (the CLI, the tokenizer) imports it without loading
the simulator. `NUM_TASKS` (`len(TASKS)`) is the study's task count every layer reads
(`config`, `sim.tasks`, `data`, the CLI): the task ids are 0..NUM_TASKS - 1, and the corpus's
sub-tasks follow them in the sim's task table.

Goal terms, with object names (`sim.tasks` turns them into slots):
  ("In", obj, region)          LIBERO In: root-body position inside the region box
  ("OnObj", obj, plate_obj)    LIBERO On(object, object)
  ("OnRegion", obj, region)    LIBERO On(object, region site)
  ("Open"|"Close", joint), ("TurnOn", "stove_knob")
Oracle conditions (`rollout.oracle`): ("goal", i) goal term i holds; ("held", obj),
("released", obj) the grasp assist does / does not hold obj; ("eef_out", region) the grip
site is outside the region; ("near_door",) the grip site is at the microwave door's push-off
point. Plan steps (`data.experts.plans.STEPS`): each covers one or more consecutive fine
stages in order; the retract (`RETRACT`) closes every plan and every split.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple


RETRACT = "Retract arms"  # the last stage of every task in every set
GOAL_KINDS = {"In": 2, "OnObj": 2, "OnRegion": 2, "Open": 1, "Close": 1, "TurnOn": 1}  # -> args


class Subtask(NamedTuple):
    """What one fine stage does, in the pretraining corpus's words (`data.corpus_prompts`
    words it by its templates): `kind` (a template kind), the object or fixture acted on,
    and where it goes ("" when the kind needs no place)."""

    kind: str
    target: str = ""
    place: str = ""


REST = Subtask("rest")  # the retract's: the arm back to its rest pose


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: its phrase, the oracle's conditions for "done" (all must hold), the
    experts' fine stages it spans (one-based; a fine stage spans itself, filled in) and,
    for a fine stage, what it does in the corpus's words (`does`)."""

    phrase: str
    done_when: tuple[tuple, ...] = ()
    fine: tuple[int, ...] = ()
    does: Subtask | None = None


@dataclasses.dataclass(frozen=True)
class PlanStep:
    """One step of an expert plan: `data.experts.plans.STEPS[kind]` on the named objects."""

    kind: str
    objects: tuple[str, ...] = ()
    options: tuple[tuple[str, Any], ...] = ()  # keyword arguments, as (name, value) pairs


def step(kind: str, *objects: str, **options) -> PlanStep:
    return PlanStep(kind, objects, tuple(sorted(options.items())))


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task. `fine` and `subgoal` list the stages before the retract (appended by
    `fine_stages` / `subgoal_stages`); `either_order`: the plan's two steps are independent
    subgoals that a demo may do in the other order. `name` None: the LIBERO task of `layout`
    (its name; `language` must then be LIBERO's, which `sim.tasks` checks)."""

    language: str
    layout: int
    goal: tuple[tuple, ...]
    fine: tuple[Stage, ...]
    subgoal: tuple[Stage, ...]
    plan: tuple[PlanStep, ...]
    either_order: bool = False
    init_fixture_q: tuple[tuple[str, str], ...] = ()  # LIBERO-start fixture states in the text
    name: str | None = None

    def __post_init__(self):
        where = f"task record {self.name or self.language!r}"
        for term in self.goal:
            if term[0] not in GOAL_KINDS or len(term) != 1 + GOAL_KINDS[term[0]]:
                raise ValueError(f"{where}: goal term {term} is not one of "
                                 f"{', '.join(f'{k}/{n}' for k, n in GOAL_KINDS.items())}")
        if any(s.fine for s in self.fine):
            raise ValueError(f"{where}: fine stages span themselves; leave Stage.fine empty")
        if not self.fine or not self.plan:
            raise ValueError(f"{where}: needs at least one fine stage and one plan step")
        if self.either_order and len(self.plan) != 2:
            raise ValueError(f"{where}: either_order swaps two plan steps, not {len(self.plan)}")

    @property
    def fine_stages(self) -> tuple[Stage, ...]:
        """The experts' stages, fine stage k = position + 1, then the retract."""
        n = len(self.fine)
        return tuple(dataclasses.replace(s, fine=(k,)) for k, s in enumerate(self.fine, 1)) + (
            Stage(RETRACT, (), (n + 1,), REST),)

    @property
    def subgoal_stages(self) -> tuple[Stage, ...]:
        """One stage per subgoal, then the retract (the last fine stage)."""
        return self.subgoal + (Stage(RETRACT, (), (len(self.fine) + 1,)),)


def pick_place(pick: str, place: str, obj: str, goal: int, does: Subtask) -> tuple[Stage, Stage]:
    """Fine "Pick up X" (done: X held) and "Place X ..." (done: goal term `goal` and X let go;
    LIBERO's In/On can hold while X is still in the hand). `does`: the place's Subtask; the
    pick's is its "grasp" of the same object."""
    return (Stage(pick, (("held", obj),), does=Subtask("grasp", does.target)),
            Stage(place, (("goal", goal), ("released", obj)), does=does))


def as_subgoal(place: Stage, first: int) -> Stage:
    """A subgoal stage of a pick (fine `first`) and its place: named and judged as the place."""
    return dataclasses.replace(place, fine=(first, first + 1), does=None)


def _two_objects(language, layout, goal, a, b, plan, **kw) -> TaskSpec:
    """Two pick-and-place subgoals, either order: a = (pick, place, obj, goal term, does), b too."""
    fine = pick_place(*a) + pick_place(*b)
    return TaskSpec(language, layout, goal, fine, (as_subgoal(fine[1], 1), as_subgoal(fine[3], 3)),
                    plan, either_order=True, **kw)


def _into(what: str, where: str) -> Subtask:
    return Subtask("put_in", what, where)


def _onto(what: str, where: str) -> Subtask:
    return Subtask("put_on", what, where)


_SOUP = ("Pick up the alphabet soup", "Place the alphabet soup in the basket", "alphabet_soup_1")
_CHEESE = ("Pick up the cream cheese box", "Place the cream cheese box in the basket", "cream_cheese_1")

_MOKA = pick_place("Pick up the moka pot", "Place the moka pot on the stove", "moka_pot_1", 1,
                   _onto("moka pot", "stove"))
_BOWL = pick_place("Pick up the black bowl", "Place the black bowl in the bottom drawer",
                   "akita_black_bowl_1", 1, _into("black bowl", "bottom drawer"))
_BOOK = pick_place("Pick up the book", "Place the book in the back compartment of the caddy",
                   "black_book_1", 0, _into("book", "back compartment of the caddy"))
_MUG_IN = pick_place("Pick up the yellow and white mug", "Place the mug in the microwave",
                     "white_yellow_mug_1", 0, _into("yellow and white mug", "microwave"))

TASKS: tuple[TaskSpec, ...] = (
    _two_objects(
        "put both the alphabet soup and the tomato sauce in the basket", 0,
        (("In", "alphabet_soup_1", "basket_contain"), ("In", "tomato_sauce_1", "basket_contain")),
        (*_SOUP, 0, _into("alphabet soup", "basket")),
        ("Pick up the tomato sauce", "Place the tomato sauce in the basket", "tomato_sauce_1", 1,
         _into("tomato sauce", "basket")),
        (step("into_basket", "alphabet_soup_1", y=-0.022), step("into_basket", "tomato_sauce_1", y=0.022))),
    _two_objects(
        "put both the cream cheese box and the butter in the basket", 1,
        (("In", "cream_cheese_1", "basket_contain"), ("In", "butter_1", "basket_contain")),
        (*_CHEESE, 0, _into("cream cheese box", "basket")),
        ("Pick up the butter", "Place the butter in the basket", "butter_1", 1, _into("butter", "basket")),
        (step("into_basket", "cream_cheese_1", y=-0.022), step("into_basket", "butter_1", y=0.022))),
    TaskSpec(
        "turn on the stove and put the moka pot on it", 2,
        (("TurnOn", "stove_knob"), ("OnRegion", "moka_pot_1", "stove_cook")),
        fine=(Stage("Press the stove button", (("goal", 0),), does=Subtask("switch_on", "stove")),
              *_MOKA),
        # the paper's Table 1, verbatim (its spelling "PressButton" included)
        subgoal=(Stage("PressButton the stove", (("goal", 0),), (1,)), as_subgoal(_MOKA[1], 2)),
        plan=(step("knob_on"), step("onto_stove", "moka_pot_1", clear=0.12, xy_noise=0.02))),
    TaskSpec(
        "put the black bowl in the bottom drawer of the cabinet and close it", 3,
        (("Close", "drawer_bottom"), ("In", "akita_black_bowl_1", "cabinet_bottom")),
        fine=(*_BOWL, Stage("Close the bottom drawer", (("goal", 0),),
                            does=Subtask("shut", "bottom drawer"))),
        subgoal=(as_subgoal(_BOWL[1], 1), Stage("Close the bottom drawer", (("goal", 0),), (3,))),
        plan=(step("into_drawer", "akita_black_bowl_1"), step("close_drawer")),
        init_fixture_q=(("drawer_bottom", "open"),)),
    _two_objects(
        "put the white mug on the left plate and put the yellow and white mug on the right plate", 4,
        (("OnObj", "porcelain_mug_1", "plate_1"), ("OnObj", "white_yellow_mug_1", "plate_2")),
        ("Pick up the white mug", "Place the white mug on the left plate", "porcelain_mug_1", 0,
         _onto("white mug", "left plate")),
        ("Pick up the yellow and white mug", "Place the yellow and white mug on the right plate",
         "white_yellow_mug_1", 1, _onto("yellow and white mug", "right plate")),
        (step("onto_plate", "porcelain_mug_1", "plate_1"),
         step("onto_plate", "white_yellow_mug_1", "plate_2"))),
    TaskSpec(
        "pick up the book and place it in the back compartment of the caddy", 5,
        (("In", "black_book_1", "caddy_back"),),
        fine=_BOOK, subgoal=(as_subgoal(_BOOK[1], 1),), plan=(step("into_caddy", "black_book_1"),)),
    _two_objects(
        "put the white mug on the plate and put the chocolate pudding to the right of the plate", 6,
        (("OnObj", "porcelain_mug_1", "plate_1"), ("OnRegion", "chocolate_pudding_1", "table_plate_right")),
        ("Pick up the white mug", "Place the white mug on the plate", "porcelain_mug_1", 0,
         _onto("white mug", "plate")),
        ("Pick up the chocolate pudding", "Place the chocolate pudding to the right of the plate",
         "chocolate_pudding_1", 1, Subtask("put_right_of", "chocolate pudding", "plate")),
        (step("onto_plate", "porcelain_mug_1", "plate_1"),
         step("beside_plate", "chocolate_pudding_1", "plate_1"))),
    _two_objects(
        "put both the alphabet soup and the cream cheese box in the basket", 7,
        (("In", "alphabet_soup_1", "basket_contain"), ("In", "cream_cheese_1", "basket_contain")),
        (*_SOUP, 0, _into("alphabet soup", "basket")), (*_CHEESE, 1, _into("cream cheese box", "basket")),
        (step("into_basket", "alphabet_soup_1", y=-0.022), step("into_basket", "cream_cheese_1", y=0.022))),
    _two_objects(  # the "left" pot is moka_pot_2 (smaller y), done first by the experts
        "put both moka pots on the stove", 8,
        (("OnRegion", "moka_pot_1", "stove_cook"), ("OnRegion", "moka_pot_2", "stove_cook"),
         ("TurnOn", "stove_knob")),
        ("Pick up the left moka pot", "Place the left moka pot on the stove", "moka_pot_2", 1,
         _onto("left moka pot", "stove")),
        ("Pick up the right moka pot", "Place the right moka pot on the stove", "moka_pot_1", 0,
         _onto("right moka pot", "stove")),
        (step("onto_stove", "moka_pot_2", clear=0.19, xy=(0.046, 0.0), xy_noise=0.003),
         step("onto_stove", "moka_pot_1", clear=0.19, xy=(-0.046, 0.0), xy_noise=0.003)),
        init_fixture_q=(("stove_knob", "on"),)),
    TaskSpec(
        "put the yellow and white mug in the microwave and close it", 9,
        (("In", "white_yellow_mug_1", "microwave_heating"), ("Close", "microwave_door")),
        fine=(*_MUG_IN, Stage("Withdraw the gripper from the microwave", (("eef_out", "microwave_heating"),),
                              does=Subtask("leave", "microwave")),
              Stage("Move behind the microwave door", (("near_door",),),
                    does=Subtask("behind", "microwave door")),
              Stage("Push the microwave door closed", (("goal", 1),),
                    does=Subtask("swing_shut", "microwave door"))),
        # the withdrawal is the back-off that ends a placement, so it closes the mug's stage
        subgoal=(Stage("Place the yellow and white mug in the microwave",
                       (("goal", 0), ("released", "white_yellow_mug_1"), ("eef_out", "microwave_heating")),
                       (1, 2, 3)),
                 Stage("Close the microwave door", (("goal", 1),), (4, 5))),
        plan=(step("into_microwave", "white_yellow_mug_1"), step("close_door")),
        init_fixture_q=(("microwave_door", "open"),)),
)


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """A LIBERO-10 scene (a row of `sim/data/libero10.json`, what a record's `layout` names)
    in words: the things it holds, as a corpus prompt's context clause may name them (a true
    description of the scene: `tests/test_pretrain_corpus.py` checks each item against the
    row's objects and fixtures)."""

    items: tuple[str, ...]


_LIVING_ROOM_2 = SceneSpec(("alphabet soup", "cream cheese box", "tomato sauce", "ketchup",
                            "orange juice", "milk", "butter", "basket"))
SCENES: tuple[SceneSpec, ...] = (  # by layout
    _LIVING_ROOM_2,
    _LIVING_ROOM_2,
    SceneSpec(("frying pan", "moka pot", "stove with its pressbutton", "button on the stove")),
    SceneSpec(("black bowl", "wine bottle", "cabinet", "wine rack")),
    SceneSpec(("white mug", "red coffee mug", "yellow and white mug", "left plate", "right plate")),
    SceneSpec(("book", "yellow and white mug", "caddy with its back compartment")),
    SceneSpec(("white mug", "red coffee mug", "plate", "chocolate pudding")),
    SceneSpec(("alphabet soup", "cream cheese box", "tomato sauce", "ketchup", "basket")),
    SceneSpec(("two moka pots", "stove with its pressbutton", "button on the stove")),
    SceneSpec(("white mug", "yellow and white mug", "microwave with its door")),
)

NUM_TASKS = len(TASKS)  # the study's task count: ids 0..NUM_TASKS - 1 (the corpus's follow)

if any(not 0 <= t.layout < len(SCENES) for t in TASKS):
    raise RuntimeError(f"task_registry: a task's layout has no SceneSpec ({len(SCENES)} scenes, "
                       f"layouts {sorted({t.layout for t in TASKS})})")
