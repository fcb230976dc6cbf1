"""Region boxes follow each site's own rotation, as LIBERO's In / On do.

Independent facts: the kit's site numbers (world `pos`, `xmat`, `size` at LIBERO's init state 0,
package copy of shared/libero10/reference.json) and LIBERO's formula from the kit README:
In holds iff the root lies strictly inside `pos +- |xmat| @ size`, bottom lowered by 0.01 m.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax import sim
from stagejax.config import SimConfig
from stagejax.sim import env as E
from stagejax.sim.robot import quat_to_mat_np
from stagejax.sim.tasks import LIBERO_REGIONS, REGIONS, TASKS

IN_BOTTOM_LOWER = 0.01  # LIBERO: In's box bottom lowered by 1 cm (kit README)
MARGIN = 5e-4  # m: hand-placed points sit this far inside / outside a face


def _libero_box(site):
    """LIBERO's In box from the kit's numbers: (lo, hi) with the lowered bottom."""
    ext = np.abs(np.reshape(site["xmat"], (3, 3))) @ np.array(site["size"])
    lo, hi = np.array(site["pos"]) - ext, np.array(site["pos"]) + ext
    lo[2] -= IN_BOTTOM_LOWER
    return lo, hi


def _site(scene, task_id, region):
    lib = next(k for k, v in LIBERO_REGIONS.items() if v[0] == region)
    return next(s for s in scene.data_json["tasks"][task_id]["sites"] if s["name"] == lib)


@pytest.fixture(scope="module")
def scene():
    return sim.build_scene(SimConfig())


@pytest.fixture(scope="module")
def at_init0(scene):
    """Env state and privileged view at LIBERO's init state 0 of every task, before settling
    (the kit's site poses are those of init state 0 itself)."""
    unsettled = dataclasses.replace(scene, cfg=dataclasses.replace(scene.cfg, settle_steps=0))
    inits = [jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(scene, t)) for t in range(10)]
    init = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *inits)
    st = jax.jit(jax.vmap(lambda ti, i: E.reset(unsettled, ti, i)))(jnp.arange(10), init)
    priv = jax.jit(jax.vmap(lambda s: E.privileged(unsettled, s)))(st)
    return st, priv


def _goal_regions():
    return sorted({(t.index, g[2]) for t in TASKS for g in t.goal if g[0] in ("In", "OnRegion")})


def test_goal_regions_cover_the_rotated_sites():
    regs = _goal_regions()
    assert (3, "cabinet_bottom") in regs and (5, "caddy_back") in regs
    assert {r for _, r in regs} == {"basket_contain", "stove_cook", "cabinet_bottom", "caddy_back",
                                    "table_plate_right", "microwave_heating"}


@pytest.mark.parametrize("task_id,region", _goal_regions())
def test_goal_box_equals_libero_formula_at_init0(scene, at_init0, task_id, region):
    _, priv = at_init0
    r = REGIONS.index(region)
    assert bool(priv.region_valid[task_id, r])
    site = _site(scene, task_id, region)
    lo, hi = _libero_box(site)
    lo[2] += IN_BOTTOM_LOWER  # region_lo is the box itself; In lowers its bottom
    np.testing.assert_allclose(np.asarray(priv.region_lo[task_id, r]), lo, atol=1e-3)
    np.testing.assert_allclose(np.asarray(priv.region_hi[task_id, r]), hi, atol=1e-3)


def test_every_valid_region_box_equals_libero_formula(scene, at_init0):
    _, priv = at_init0
    checked = 0
    for ti in range(10):
        for s in scene.data_json["tasks"][ti]["sites"]:
            if s["name"] not in LIBERO_REGIONS:
                continue
            r = REGIONS.index(LIBERO_REGIONS[s["name"]][0])
            ext = np.abs(np.reshape(s["xmat"], (3, 3))) @ np.array(s["size"])
            np.testing.assert_allclose(np.asarray(priv.region_lo[ti, r]), np.array(s["pos"]) - ext, atol=1e-3,
                                       err_msg=f"task {ti} {s['name']}")
            np.testing.assert_allclose(np.asarray(priv.region_hi[ti, r]), np.array(s["pos"]) + ext, atol=1e-3,
                                       err_msg=f"task {ti} {s['name']}")
            checked += 1
    assert checked >= 12


def test_local_rotation_matches_libero_body_frame(scene):
    """Where the replica carries a region on LIBERO's own body (basket, caddy, microwave), the
    stored local rotation is the kit's `local_quat` of the site in that body."""
    tp = scene.task_params
    for ti, lib_body, region_prefix in ((0, "basket_1_main", "basket_1_"), (5, "desk_caddy_1_main", "desk_caddy_1_"),
                                        (9, "microwave_1_main", "microwave_1_")):
        for s in scene.data_json["tasks"][ti]["sites"]:
            if s["name"] in LIBERO_REGIONS and s["body"] == lib_body:
                r = REGIONS.index(LIBERO_REGIONS[s["name"]][0])
                want = quat_to_mat_np(s["local_quat"])
                np.testing.assert_allclose(np.asarray(tp.region_rot[ti, r]), want, atol=2e-3, err_msg=s["name"])


def _face_points(lo, hi):
    """(point, inside?) just inside and just outside the middle of each of the 6 faces."""
    mid = (lo + hi) / 2
    out = []
    for axis in range(3):
        for face, inward in ((lo[axis], 1.0), (hi[axis], -1.0)):
            for sign, inside in ((1.0, True), (-1.0, False)):
                p = mid.copy()
                p[axis] = face + sign * inward * MARGIN
                out.append((p, inside, f"axis {axis} {'lo' if inward > 0 else 'hi'} {'in' if inside else 'out'}"))
    return out


@pytest.mark.parametrize("task_id,region", [(3, "cabinet_bottom"), (5, "caddy_back"), (5, "caddy_front")])
def test_in_predicate_at_each_face_of_rotated_regions(scene, at_init0, task_id, region):
    _, priv = at_init0
    r = REGIONS.index(region)
    lo, hi = _libero_box(_site(scene, task_id, region))
    c = (priv.region_lo[task_id, r] + priv.region_hi[task_id, r]) / 2
    ext = (priv.region_hi[task_id, r] - priv.region_lo[task_id, r]) / 2
    for p, inside, what in _face_points(lo, hi):
        assert bool(E.pred_in(jnp.asarray(p, jnp.float32), c, ext)) == inside, (region, what, p)


def test_bowl_in_bottom_drawer_counts_by_the_sites_rotation(scene, at_init0):
    """The issue's example through the goal term itself: a bowl 9 cm off-centre along x inside
    the drawer region counts (the site's x half-extent is its z size, 0.1022), a bowl 5 cm above
    the region centre does not (z half-extent 0.0299)."""
    st, _ = at_init0
    one = jax.tree_util.tree_map(lambda x: x[3], st)
    site = _site(scene, 3, "cabinet_bottom")
    slot = TASKS[3].slot_of("akita_black_bowl_1")
    key = f"In(slot{slot},cabinet_bottom)"
    qadr = int(scene.ids.slot_qadr[slot])

    def term_at(p):
        d = one.data.replace(qpos=one.data.qpos.at[qadr:qadr + 3].set(jnp.asarray(p, jnp.float32)))
        return bool(sim.success(scene, dataclasses.replace(one, data=d))[key])

    c = np.array(site["pos"])
    assert term_at(c)
    assert term_at(c + [0.09, 0.0, 0.0])
    assert not term_at(c + [0.0, 0.0, 0.05])
