"""LIBERO's 50 fixed evaluation init states per task, and a keyed sampler of training states.

Both are per scene row (a task's `layout`; `layout_init_states` takes the row itself).
(a) `libero_init_states` maps each reference row `[time, qpos, qvel]` (LIBERO joint order)
    into the replica: object root poses into their slots, fixture joints by name; the robot
    starts at home. Rows are LIBERO's placements; objects drop onto the table while settling.
(b) `sample_init_states` draws training states from the BDDL init regions: each object's
    xy uniform in its region (the region box around the site, at least +-1 cm), its LIBERO
    height and orientation from row 0 with a yaw jitter of +-0.1 rad; fixture joints uniform
    over the range LIBERO's rows span. A draw equal to an eval state has probability zero.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.sim.env import InitState
from stagejax.sim.robot import quat_mul, yaw_quat
from stagejax.sim.scene import park_pose
from stagejax.sim.tasks import FIXTURE_JOINTS, LIBERO_FIXTURE_JOINTS, N_SLOTS, SCENE_ROWS


def map_row(data, layout, row):
    """One LIBERO row of scene row `layout` as (slot_pos, slot_quat, fixture_q) arrays."""
    t = data["tasks"][layout]
    pos = np.stack([park_pose(s)[0] for s in range(N_SLOTS)]).astype(np.float32)
    quat = np.tile(np.float32([1, 0, 0, 0]), (N_SLOTS, 1))
    fq = np.zeros(len(FIXTURE_JOINTS), np.float32)
    for j in t["joints"]:
        a = 1 + j["qposadr"]
        if j["type"] == "free":
            s = SCENE_ROWS[layout].slot_of(j["name"][: -len("_joint0")])
            pos[s], quat[s] = row[a:a + 3], row[a + 3:a + 7]
        elif j["name"] in LIBERO_FIXTURE_JOINTS:
            fq[FIXTURE_JOINTS.index(LIBERO_FIXTURE_JOINTS[j["name"]])] = row[a]
    return pos, quat, fq


def layout_init_states(scene, layout) -> InitState:
    """LIBERO's 50 fixed init states of scene row `layout`."""
    rows = scene.data_json["tasks"][layout]["init_states"]
    out = [map_row(scene.data_json, layout, r) for r in rows]
    return InitState(*(jnp.asarray(np.stack(x)) for x in zip(*out)))


def libero_init_states(scene, task_id) -> InitState:
    """LIBERO's 50 fixed init states of a task's scene row (`scene.tasks[task_id].layout`)."""
    return layout_init_states(scene, scene.tasks[task_id].layout)


def _regions_for(data, ti):
    """object -> (lo_xy, hi_xy) from the BDDL :init On(obj, region) and the region sites."""
    t = data["tasks"][ti]
    sites = {s["name"]: s for s in t["sites"]}
    b = t["bddl"]
    init = b[b.index("(:init"):b.index("(:goal")]  # the goal's On(...) clauses are not init regions
    out = {}
    for obj, reg in re.findall(r"\(On (\S+) (\S+)\)", init):
        if reg in sites:
            s = sites[reg]
            half = np.maximum(np.array(s["size"][:2]), 0.01)
            out[obj] = (np.array(s["pos"][:2]) - half, np.array(s["pos"][:2]) + half)
    return out


def sample_init_states(scene, key, task_id, n) -> InitState:
    """n training states of a task's scene row (its BDDL init regions; module docstring)."""
    data = scene.data_json
    layout = scene.tasks[task_id].layout
    t = data["tasks"][layout]
    base_pos, base_quat, base_fq = map_row(data, layout, t["init_states"][0])
    rows = np.array([map_row(data, layout, r)[2] for r in t["init_states"]])
    fq_lo, fq_hi = rows.min(0), rows.max(0)
    regions = _regions_for(data, layout)
    lo = base_pos[:, :2].copy()
    hi = base_pos[:, :2].copy()
    row = SCENE_ROWS[layout]
    for obj, s in zip(row.objects, row.slots):
        if obj in regions:
            lo[s], hi[s] = regions[obj]
            # the region is around the LIBERO site; keep the object's offset from it (row 0)
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)

    def one(k):
        k1, k2, k3 = jax.random.split(k, 3)
        xy = jax.random.uniform(k1, lo.shape, minval=lo, maxval=hi)
        yaw = jax.random.uniform(k2, (N_SLOTS,), minval=-0.1, maxval=0.1)
        # yaw (world z) applied on top of LIBERO's orientation
        quat = quat_mul(yaw_quat(yaw), jnp.asarray(base_quat))
        fq = jax.random.uniform(k3, (len(FIXTURE_JOINTS),), minval=jnp.asarray(fq_lo), maxval=jnp.asarray(fq_hi))
        pos = jnp.concatenate([xy, jnp.asarray(base_pos[:, 2:])], -1)
        return InitState(pos, quat, fq)

    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))
    return jax.vmap(one)(keys)
