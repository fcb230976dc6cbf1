"""Oracle stage predicates: when the simulator's privileged state says a stage's subgoal holds.

The oracle pointer (`rollout.pointer = "oracle"`) and the pointer diagnostics (the true stage
recorded beside every learned-pointer request) both use these. A stage's predicate is a
conjunction of *conditions*, data in each task record (`task_registry.Stage.done_when`, one per
stage of the task's fine and subgoal splits), gathered here into one table per annotation set
(`data.stages.ANNOTATION_SETS`), one row per task and stage in the set's canonical order:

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

from stagejax.data.experts.view import P_DOOR_APPROACH, make_view
from stagejax.data.stages import ANNOTATION_SETS, K_MAX, set_stages
from stagejax.errors import ConfigError
from stagejax.sim.tasks import REGIONS, TASKS, Task

NEAR_DOOR_M = 0.03
MAX_CONDITIONS = 3

# condition kind codes of the traced table; ALWAYS pads a stage's row
ALWAYS, GOAL, HELD, RELEASED, EEF_OUT, NEAR_DOOR, NEVER = range(7)
_KIND = {"goal": GOAL, "held": HELD, "released": RELEASED, "eef_out": EEF_OUT,
         "near_door": NEAR_DOOR}


def stage_conditions(set_name: str, tasks: tuple[Task, ...] = TASKS) -> tuple:
    """Per task, the conditions of each stage of a built-in set but the last (the retract):
    the records' `Stage.done_when` (`STAGE_CONDITIONS` holds them for the registry's tasks)."""
    return tuple(tuple(s.done_when for s in set_stages(t.spec, set_name)[:-1]) for t in tasks)


STAGE_CONDITIONS: dict[str, tuple] = {name: stage_conditions(name) for name in ANNOTATION_SETS}


def condition_table(set_name: str, tasks: tuple[Task, ...] = TASKS) -> tuple[np.ndarray, np.ndarray]:
    """(kind i32[T, K_MAX, C], arg i32[T, K_MAX, C]) of an annotation set, host numpy.

    Stage k (one-based) of task t is row [t, k - 1]. The retract and stages past K_tau are
    NEVER (the pointer never leaves them). ConfigError for a set without a table; ValueError
    (or UnknownTaskError) for a record whose condition this cannot evaluate."""
    if set_name not in STAGE_CONDITIONS:
        raise ConfigError(f"rollout.pointer: no oracle stage predicates for annotation set "
                          f"{set_name!r}; sets with predicates: {', '.join(STAGE_CONDITIONS)}")
    kind = np.full((len(tasks), K_MAX, MAX_CONDITIONS), NEVER, np.int32)
    arg = np.zeros_like(kind)
    for t, rows in enumerate(stage_conditions(set_name, tasks)):
        task = tasks[t]
        for k, conds in enumerate(rows):
            where = f"oracle table {set_name!r}, task {t}, stage {k + 1}"
            if len(conds) > MAX_CONDITIONS or any(c[0] not in _KIND for c in conds):
                raise ValueError(f"{where}: conditions {conds}: at most {MAX_CONDITIONS}, each "
                                 f"one of {', '.join(_KIND)}")
            kind[t, k] = ALWAYS
            for c, cond in enumerate(conds):
                kind[t, k, c] = _KIND[cond[0]]
                if cond[0] == "goal":
                    if not 0 <= cond[1] < len(task.goal):
                        raise ValueError(f"{where}: goal term {cond[1]} of {len(task.goal)}")
                    arg[t, k, c] = cond[1]
                elif cond[0] in ("held", "released"):
                    arg[t, k, c] = task.slot_of(cond[1])
                elif cond[0] == "eef_out":
                    if cond[1] not in REGIONS:
                        raise ValueError(f"{where}: no region {cond[1]!r}; regions are {list(REGIONS)}")
                    arg[t, k, c] = REGIONS.index(cond[1])
    return kind, arg


def stage_holds(kind, arg, task_id, k, goal_terms, priv):
    """bool[]: stage k's predicate of task `task_id` holds (traced; one env).

    kind/arg: `condition_table`; goal_terms: bool[G] of this state; priv: `sim.privileged`."""
    kinds = jnp.asarray(kind)[task_id, jnp.clip(k - 1, 0, K_MAX - 1)]
    args = jnp.asarray(arg)[task_id, jnp.clip(k - 1, 0, K_MAX - 1)]
    goal_terms = jnp.asarray(goal_terms, jnp.bool_)
    eef = priv.eef_pos
    inside = jnp.all((eef > priv.region_lo[args]) & (eef < priv.region_hi[args]), axis=-1)
    door = make_view(priv).points[P_DOOR_APPROACH]
    near_door = jnp.linalg.norm(eef - door) < NEAR_DOOR_M
    value = jnp.select(
        [kinds == ALWAYS, kinds == GOAL, kinds == HELD, kinds == RELEASED, kinds == EEF_OUT,
         kinds == NEAR_DOOR],
        [jnp.ones_like(inside), goal_terms[jnp.clip(args, 0, goal_terms.shape[0] - 1)],
         priv.attached == args, priv.attached != args, ~inside,
         jnp.broadcast_to(near_door, inside.shape)],
        default=jnp.zeros_like(inside))
    return jnp.all(value)
