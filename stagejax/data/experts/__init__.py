"""Scripted stage experts for the ten LIBERO-10 tasks: one data-driven phase machine.

Public API:
    plans = build_plans(scene)                       # host, once per scene
    st = init(plans, task_id, key, priv, expert_params(cfg.data))   # pure, jit/vmap-able
    action, st, stage_k, done = act(plans, task_id, st, priv, robot_state)
    carry = expert_start(sim, scene, plans, task_id, init_state, key)
    carry, step = expert_step(sim, scene, plans, task_id, carry)   # one control step in the sim
    rollout_fn(scene, plans, steps, params) -> f(task_ids, init_states, keys) -> ExpertRollout  (to jit)
    evaluate_experts(scene, cfg, task_ids, n, key) -> dict  (prints a table)
    stage_order(plans, task_id, variant) -> list[int]       # canonical stage ids, executed order

Modules: `machine` (the generic phase machine: Phase, PlanTable, ExpertState, step_expert),
`view` (the sim's reference points, `make_view`), `primitives` (pick, place, retract, fixture
pushes), `plans` (each task record's plan steps, `STEPS`, into phases), `rollout` (the expert in
the sim: init/act, the shared step, rollouts and the report). Quaternion helpers are
`sim.robot`'s (re-exported here).

One program serves all ten tasks: each task is a table of phases (a target reference point,
an offset, a gripper command, speed, tolerance, timeouts, a canonical stage id), gathered with
a traced `task_id`, so demos of every task come out of one compile.

Variety per demonstration (keyed at `init`): overall speed, per-phase speed jitter, offsets
of approach/grasp/place points and yaw, random pauses, and, where the instruction allows it
(tasks 0, 1, 4, 6, 7, 8), which object goes first. The recorded stage id is always the
*canonical* index of the active phrase in `stages.STAGE_PHRASES`; `ExpertState.variant`
(0 canonical order, 1 swapped) gives the per-demo order via `stage_order`. The pace (speed
range, rotation speed, grasp/release dwell) is the config's `data.expert_*`: teleoperator-like
in `paper`, the plans' fast tuned pace in `cpu` and `smoke`.
"""

from __future__ import annotations

from stagejax.data.experts.machine import (ABS, CARRY, EXPERT, HOME, LATCH, P_MAX, YAW_ALIGN,
                                           YAW_ALIGN_FULL, YAW_HOME, YAW_KEEP, ExpertParams,
                                           ExpertState, Phase, PlanTable, View, current_yaw,
                                           init_state, pack_plans, stage_order, step_expert,
                                           wrap_half_pi, wrap_pi)
from stagejax.data.experts.plans import (BASKET_REGION_Z, PALM_UNDER, PUDDING_DY,
                                         PUDDING_RELEASE_GRIP, RIM_CLEAR, STEPS, TaskPlan,
                                         pack_checked, task_plans)
from stagejax.data.experts.primitives import (HALF_PI, TOP_TOUCH_WIDTH, Geometry, back_off,
                                              door_close, drawer_close, grasp_dz, knob_on, pick,
                                              place, retract)
from stagejax.data.experts.rollout import (ExpertCarry, ExpertRollout, ExpertStep, act,
                                           evaluate_experts, expert_params, expert_start,
                                           expert_step, init, rollout_fn)
from stagejax.data.experts.view import (DOOR_FACE, DOOR_HINGE, DOOR_LEAD, DOOR_R, DOOR_Z,
                                        DRAWER_HANDLE, DRAWER_PUSH_Q, DRAWER_PUSH_SPEED,
                                        DRAWER_TILT, F_CABINET, F_MICROWAVE, F_STOVE,
                                        KNOB_HALF_T, KNOB_LEAD, KNOB_R, KNOB_Z, N_POINTS,
                                        N_REGION, N_SLOT, P_BOX, P_DOOR_APPROACH, P_DOOR_PUSH,
                                        P_DRAWER_APPROACH, P_DRAWER_PUSH, P_KNOB_APPROACH,
                                        P_KNOB_PUSH, P_REG, P_ROOT, PAD_HALF, Q_DOOR,
                                        Q_DRAWER_BOTTOM, Q_KNOB, make_view)
# The experts' axis-angle is `quat_to_rotvec`, the smooth one (no dead zone at identity);
# `sim.robot.quat_to_axis_angle` is robosuite's, which the sim's observed state uses.
from stagejax.sim.robot import (axis_angle_to_quat, quat_conj, quat_mul, quat_to_rotvec, quat_yaw,
                                yaw_quat)


def build_plans(scene) -> PlanTable:
    """Host, once per scene: every task's phase table (both subgoal orders), checked.

    Reads this package's `task_plans`, so a swapped-in plan set is checked the same way."""
    return pack_checked(*task_plans(scene), scene.tasks)
