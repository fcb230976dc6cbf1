"""LIBERO's success predicates on hand-placed poses, just inside / just outside thresholds.
Thresholds are LIBERO's (shared/libero10/README.md), restated here as independent facts."""

import jax.numpy as jnp
import pytest

from stagejax.sim import env as E
from stagejax.sim.tasks import TASKS

EPS = 1e-4


def test_in_region_strict_box_with_lowered_bottom():
    c, ext = jnp.array([0.0, 0.3, 0.55]), jnp.array([0.06, 0.06, 0.07])
    assert bool(E.pred_in(jnp.array([0.06 - EPS, 0.3, 0.55]), c, ext))
    assert not bool(E.pred_in(jnp.array([0.06 + EPS, 0.3, 0.55]), c, ext))
    # bottom lowered by 1 cm: 0.48 - 0.01 = 0.47
    assert bool(E.pred_in(jnp.array([0.0, 0.3, 0.47 + EPS]), c, ext))
    assert not bool(E.pred_in(jnp.array([0.0, 0.3, 0.47 - EPS]), c, ext))
    assert not bool(E.pred_in(jnp.array([0.0, 0.3, 0.62 + EPS]), c, ext))  # top not raised


def test_on_object_needs_contact_xy_and_plate_below():
    plate = jnp.array([0.0, 0.0, 0.48])
    assert bool(E.pred_on_object(jnp.array([0.03 - EPS, 0.0, 0.5]), plate, True))
    assert not bool(E.pred_on_object(jnp.array([0.03 + EPS, 0.0, 0.5]), plate, True))
    assert not bool(E.pred_on_object(jnp.array([0.0, 0.0, 0.5]), plate, False))
    assert not bool(E.pred_on_object(jnp.array([0.0, 0.0, 0.48 - EPS]), plate, True))


def test_on_region_height_window_xy_and_contact():
    site, r, size = jnp.array([0.0, 0.2, 0.905]), jnp.eye(3), jnp.array([0.075, 0.075, 0.0025])
    z = lambda dz: jnp.array([0.0, 0.2, 0.905 + dz])
    assert bool(E.pred_on_region(z(0.0025 - 0.005 + EPS), site, r, size, True))
    assert not bool(E.pred_on_region(z(0.0025 - 0.005 - EPS), site, r, size, True))
    assert bool(E.pred_on_region(z(0.1025 - EPS), site, r, size, True))
    assert not bool(E.pred_on_region(z(0.1025 + EPS), site, r, size, True))
    assert bool(E.pred_on_region(jnp.array([0.075 - EPS, 0.2, 0.95]), site, r, size, True))
    assert not bool(E.pred_on_region(jnp.array([0.075 + EPS, 0.2, 0.95]), site, r, size, True))
    assert not bool(E.pred_on_region(z(0.05), site, r, size, False))


def test_on_region_multiplies_by_the_site_matrix_itself():
    """LIBERO's SiteObject.under takes d = xmat @ (p - c), not xmat.T (kit README). With a site
    turned 90 deg about y (like the cabinet drawers), an object 3 cm along world -x of the site
    has d = (0, 0, 0.03): inside the height window; xmat.T would give d_z = -0.03: outside."""
    site, size = jnp.array([0.0, 0.2, 0.9]), jnp.array([0.05, 0.05, 0.01])
    turned_y = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    assert bool(E.pred_on_region(site + jnp.array([-0.03, 0.0, 0.0]), site, turned_y, size, True))
    assert not bool(E.pred_on_region(site + jnp.array([0.03, 0.0, 0.0]), site, turned_y, size, True))


@pytest.mark.parametrize("joint,kind,inside,outside", [
    ("microwave_door", "Open", -1.3 - EPS, -1.3 + EPS),
    ("microwave_door", "Close", -0.005 + EPS, -0.005 - EPS),
    ("drawer_bottom", "Open", -0.14 - EPS, -0.14 + EPS),
    ("drawer_bottom", "Close", 0.0 + EPS, 0.0 - EPS),
    ("stove_knob", "TurnOn", 0.5, 0.5 - EPS),
])
def test_joint_thresholds(joint, kind, inside, outside):
    assert bool(E.pred_joint(kind, joint, jnp.float32(inside)))
    assert not bool(E.pred_joint(kind, joint, jnp.float32(outside)))


def test_tasks_match_reference_language_and_goals():
    import json, os
    ref = os.path.join(os.path.dirname(E.__file__), "data", "libero10.json")
    data = json.load(open(ref))
    assert [t.language for t in TASKS] == [t["language"] for t in data["tasks"]]
    assert TASKS[0].language == "put both the alphabet soup and the tomato sauce in the basket"
    kinds = [[g[0] for g in t.goal] for t in TASKS]
    assert kinds[2] == ["TurnOn", "OnRegion"] and kinds[9] == ["In", "Close"]
    assert kinds[4] == ["OnObj", "OnObj"] and len(kinds[8]) == 3
