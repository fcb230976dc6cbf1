"""Oracle stage predicates: when the simulator's privileged state says a stage's subgoal holds.

The oracle pointer (`rollout.pointer = "oracle"`) and the pointer diagnostics (the true stage
recorded beside every learned-pointer request) both use these. A stage's predicate is a
conjunction of *conditions*, written below as data, one table per annotation set
(`data.stages.ANNOTATION_SETS`) and per LIBERO-10 task, one row per stage in the set's
canonical order:

  ("goal", i)          LIBERO goal term i of the task holds (`sim.success`'s goal_i, the order
                       of `sim.tasks.TASKS[t].goal`: LIBERO's own BDDL predicate)
  ("held", obj)        the grasp assist holds obj (`Privileged.attached` is its slot)
  ("released", obj)    the grasp assist does not hold obj
  ("eef_out", region)  the grip site is outside the region's box (`Privileged.region_lo/hi`)
  ("near_door",)       the grip site is within NEAR_DOOR_M of the point outside the open
                       microwave door from which it is pushed shut (the experts' approach
                       point, `data.experts.P_DOOR_APPROACH`)

Why these and not the goal terms alone: a "Place X" stage covers the release and the back-off
(`data.stages`, the "subgoal" grouping), and LIBERO's In/On predicates can already hold while
X is still in the hand, so a place stage also needs X released; a "Pick up X" stage ("fine"
set, and the default "study" set's task 9) ends with X held. Task 9's withdrawal and door
approach ("fine" and "study") have no LIBERO term, so they use the grip site's position. The
last stage of every set is "Retract arms": its row is empty and never consulted, because the
pointer never goes past K_tau.

In a closed-loop episode the last subgoal's stage never completes: the episode ends at the
first step where the whole goal holds. (From the scripted experts, which run on, the oracle
reaches the retract in every task but 5, whose book rests just below LIBERO's caddy region
once released: `In` holds only while the hand lowers it. tests/test_oracle_pointer.py.)

The oracle advances by the same rule as the learned pointer (`pointer.update`: the same
min_stage_frames and progress stride), with "the active stage's predicate holds" in place of
"p_hat > threshold". Predicates are evaluated on the observation's state at each progress
request, from the goal terms the loop already carries (no second goal evaluation).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from stagejax.config import POINTERS
from stagejax.data.stages import ANNOTATION_SETS, K_MAX, SIX_STAGE_TASKS
from stagejax.errors import ConfigError

NEAR_DOOR_M = 0.03
MAX_CONDITIONS = 3

# Per task (LIBERO-10 order) the conditions of each stage but the last (the retract).
# Goal-term indices follow sim.tasks.TASKS[t].goal:
#   0 (In soup, In tomato)  1 (In cheese, In butter)  2 (TurnOn knob, On moka stove)
#   3 (Close drawer, In bowl drawer)  4 (On white mug plate_1, On yellow mug plate_2)
#   5 (In book caddy_back)  6 (On mug plate, On pudding right of plate)
#   7 (In soup, In cheese)  8 (On moka_pot_1 stove, On moka_pot_2 stove, TurnOn knob;
#   the "left" pot is moka_pot_2, done first by the experts)  9 (In mug microwave, Close door)
_SUBGOAL = (
    ((("goal", 0), ("released", "alphabet_soup_1")), (("goal", 1), ("released", "tomato_sauce_1"))),
    ((("goal", 0), ("released", "cream_cheese_1")), (("goal", 1), ("released", "butter_1"))),
    ((("goal", 0),), (("goal", 1), ("released", "moka_pot_1"))),
    ((("goal", 1), ("released", "akita_black_bowl_1")), (("goal", 0),)),
    ((("goal", 0), ("released", "porcelain_mug_1")), (("goal", 1), ("released", "white_yellow_mug_1"))),
    ((("goal", 0), ("released", "black_book_1")),),
    ((("goal", 0), ("released", "porcelain_mug_1")), (("goal", 1), ("released", "chocolate_pudding_1"))),
    ((("goal", 0), ("released", "alphabet_soup_1")), (("goal", 1), ("released", "cream_cheese_1"))),
    ((("goal", 1), ("released", "moka_pot_2")), (("goal", 0), ("released", "moka_pot_1"))),
    # the mug's stage ends with the hand out of the microwave (data.stages: the withdrawal)
    ((("goal", 0), ("released", "white_yellow_mug_1"), ("eef_out", "microwave_heating")),
     (("goal", 1),)),
)


def _pick_place(obj, goal):
    return ((("held", obj),), (("goal", goal), ("released", obj)))


_FINE = (
    _pick_place("alphabet_soup_1", 0) + _pick_place("tomato_sauce_1", 1),
    _pick_place("cream_cheese_1", 0) + _pick_place("butter_1", 1),
    ((("goal", 0),),) + _pick_place("moka_pot_1", 1),
    _pick_place("akita_black_bowl_1", 1) + ((("goal", 0),),),
    _pick_place("porcelain_mug_1", 0) + _pick_place("white_yellow_mug_1", 1),
    _pick_place("black_book_1", 0),
    _pick_place("porcelain_mug_1", 0) + _pick_place("chocolate_pudding_1", 1),
    _pick_place("alphabet_soup_1", 0) + _pick_place("cream_cheese_1", 1),
    _pick_place("moka_pot_2", 1) + _pick_place("moka_pot_1", 0),
    _pick_place("white_yellow_mug_1", 0) + ((("eef_out", "microwave_heating"),), (("near_door",),),
                                            (("goal", 1),)),
)

# The default "study" set: "subgoal"'s stages but for its six-stage task(s), which are "fine"'s.
_STUDY = tuple(_FINE[t] if t in SIX_STAGE_TASKS else _SUBGOAL[t] for t in range(len(_FINE)))

STAGE_CONDITIONS: dict[str, tuple] = {"study": _STUDY, "subgoal": _SUBGOAL, "fine": _FINE}

# condition kind codes of the traced table; ALWAYS pads a stage's row
ALWAYS, GOAL, HELD, RELEASED, EEF_OUT, NEAR_DOOR, NEVER = range(7)
_KIND = {"goal": GOAL, "held": HELD, "released": RELEASED, "eef_out": EEF_OUT,
         "near_door": NEAR_DOOR}


def check_pointer(pointer: str) -> str:
    if pointer not in POINTERS:
        raise ConfigError(f"rollout.pointer {pointer!r}: choose one of {', '.join(POINTERS)}")
    return pointer


def condition_table(set_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(kind i32[10, K_MAX, C], arg i32[10, K_MAX, C]) of an annotation set, host numpy.

    Stage k (one-based) of task t is row [t, k - 1]. The retract and stages past K_tau are
    NEVER (the pointer never leaves them). ConfigError for a set without a table."""
    from stagejax.sim.tasks import REGIONS, TASKS

    if set_name not in STAGE_CONDITIONS:
        raise ConfigError(f"rollout.pointer: no oracle stage predicates for annotation set "
                          f"{set_name!r}; sets with predicates: {', '.join(STAGE_CONDITIONS)}")
    table = STAGE_CONDITIONS[set_name]
    stages = ANNOTATION_SETS[set_name]
    kind = np.full((len(TASKS), K_MAX, MAX_CONDITIONS), NEVER, np.int32)
    arg = np.zeros_like(kind)
    for t, rows in enumerate(table):
        if len(rows) != stages.num_stages(t) - 1:
            raise ValueError(f"oracle table {set_name!r}, task {t}: {len(rows)} predicates for "
                             f"{stages.num_stages(t)} stages (all but the retract)")
        for k, conds in enumerate(rows):
            kind[t, k] = ALWAYS
            for c, cond in enumerate(conds):
                kind[t, k, c] = _KIND[cond[0]]
                if cond[0] == "goal":
                    if not 0 <= cond[1] < len(TASKS[t].goal):
                        raise ValueError(f"oracle table {set_name!r}, task {t}: goal term "
                                         f"{cond[1]} of {len(TASKS[t].goal)}")
                    arg[t, k, c] = cond[1]
                elif cond[0] in ("held", "released"):
                    arg[t, k, c] = TASKS[t].slot_of(cond[1])
                elif cond[0] == "eef_out":
                    arg[t, k, c] = REGIONS.index(cond[1])
    return kind, arg


def stage_holds(kind, arg, task_id, k, goal_terms, priv):
    """bool[]: stage k's predicate of task `task_id` holds (traced; one env).

    kind/arg: `condition_table`; goal_terms: bool[G] of this state; priv: `sim.privileged`."""
    from stagejax.data import experts

    kinds = jnp.asarray(kind)[task_id, jnp.clip(k - 1, 0, K_MAX - 1)]
    args = jnp.asarray(arg)[task_id, jnp.clip(k - 1, 0, K_MAX - 1)]
    goal_terms = jnp.asarray(goal_terms, jnp.bool_)
    eef = priv.eef_pos
    inside = jnp.all((eef > priv.region_lo[args]) & (eef < priv.region_hi[args]), axis=-1)
    door = experts.make_view(priv).points[experts.P_DOOR_APPROACH]
    near_door = jnp.linalg.norm(eef - door) < NEAR_DOOR_M
    value = jnp.select(
        [kinds == ALWAYS, kinds == GOAL, kinds == HELD, kinds == RELEASED, kinds == EEF_OUT,
         kinds == NEAR_DOOR],
        [jnp.ones_like(inside), goal_terms[jnp.clip(args, 0, goal_terms.shape[0] - 1)],
         priv.attached == args, priv.attached != args, ~inside,
         jnp.broadcast_to(near_door, inside.shape)],
        default=jnp.zeros_like(inside))
    return jnp.all(value)
