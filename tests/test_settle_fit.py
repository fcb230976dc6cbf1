"""The one-box-per-object fit against LIBERO's own collision boxes (host MuJoCo and numpy only):
objects interpenetrate at LIBERO's init rows only where LIBERO's boxes do, mugs' boxes are
the cup without the handle, and a round object's square has the mean width of LIBERO's ring."""

import importlib.util
import os

import jax
import numpy as np
import pytest

from stagejax import sim
from stagejax.config import SimConfig
from stagejax.sim import scene as S
from stagejax.sim.robot import quat_to_mat_np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def scene():
    return sim.build_scene(SimConfig())


@pytest.fixture(scope="module")
def settle_bench():
    spec = importlib.util.spec_from_file_location("settle_bench", os.path.join(ROOT, "benchmarks", "settle.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _box_corners(g):
    """8 corners (body frame) of one LIBERO collision box."""
    r = quat_to_mat_np(g["local_quat"])
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return np.asarray(g["local_pos"]) + (signs * np.asarray(g["size"])) @ r.T


def _objects(scene):
    """(task json, object name) once per LIBERO object model, from the first task that has it."""
    seen = {}
    for ti, task in enumerate(sim.TASKS):
        for obj in task.objects:
            seen.setdefault(S._kind(obj), (scene.data_json["tasks"][ti], obj))
    return seen


def test_init_rows_overlap_only_where_libero_boxes_do(scene, settle_bench):
    """At each of LIBERO's 50 init rows of every task, no replica pair interpenetrates by more
    than 1 mm unless LIBERO's own boxes for that pair do, and then by at most 1 mm more. Before
    the handle-free, round-aware fit: 14 mm mug-plate (task 4), 11 mm mug-mug (task 6), 9.7 mm
    can-can (task 7, LIBERO 1.4 mm)."""
    bad = []
    for t in range(10):
        init = jax.tree_util.tree_map(np.asarray, sim.libero_init_states(scene, t))
        args = (t, init.slot_pos, init.slot_quat, init.fixture_q)
        rep = settle_bench.overlaps(scene, scene.mj_models[t], *args)
        lib = settle_bench.overlaps(scene, settle_bench.libero_boxes_model(scene, t), *args)
        for r in range(len(rep)):
            for pair, depth in rep[r].items():
                if depth > lib[r].get(pair, 0.0) + 1.0:
                    bad.append((t, r, pair, round(depth, 1), round(lib[r].get(pair, 0.0), 1)))
    assert not bad, bad


def test_mug_box_is_the_cup_without_its_handle(scene):
    """The handle boxes named in MUG_HANDLE_BOXES are the three whose centres lie farthest from
    the cup's axis (least-squares circle through the other boxes' centres); the slot box is
    centred on that axis within 4 mm (the AABB of LIBERO's 7-sided porcelain wall sits 3 mm
    off it: a face on one side, a corner on the other; the handle-inclusive box was 15-18 mm
    off), leaves every handle box centre outside, and spans LIBERO's full height (1 mm)."""
    mugs = {k: v for k, v in _objects(scene).items() if k.endswith("_mug")}
    assert set(mugs) == set(S.MUG_HANDLE_BOXES)
    for kind, (t, obj) in mugs.items():
        body = S._body(t, obj + "_main")
        gs = body["collision_geoms"]
        handle = set(S.MUG_HANDLE_BOXES[kind])
        cen = np.array([g["local_pos"] for g in gs])
        cup = cen[[k for k in range(len(gs)) if k not in handle], :2]
        d, e, _ = np.linalg.lstsq(np.c_[cup, np.ones(len(cup))], -(cup ** 2).sum(1), rcond=None)[0]
        axis = -np.array([d, e]) / 2  # x^2 + y^2 + d x + e y + f = 0
        radial = np.linalg.norm(cen[:, :2] - axis, axis=1)
        assert set(np.argsort(radial)[-3:].tolist()) == handle, (kind, np.round(radial, 3))
        c, h = S.object_box(obj, body)
        np.testing.assert_allclose(c[:2], axis, atol=0.004, err_msg=kind)
        for k in handle:
            assert np.any(np.abs(cen[k] - c) > h), (kind, k)
        corners = np.concatenate([_box_corners(g) for g in gs])
        np.testing.assert_allclose([c[2] - h[2], c[2] + h[2]], [corners[:, 2].min(), corners[:, 2].max()],
                                   atol=0.001, err_msg=kind)


def test_round_objects_keep_libero_mean_width(scene):
    """A round object's square footprint has the mean width (mean caliper width over yaw) of
    LIBERO's ring of boxes, computed from the box corners, within 5% (the ring is a polygon, not
    a circle: the plate's 9 tilted rim boxes are 3.6% wider on average than across its AABB);
    the AABB square it replaces is 23-27% wider on average."""
    n = 360
    dirs = np.stack([np.cos(np.linspace(0, np.pi, n, endpoint=False)),
                     np.sin(np.linspace(0, np.pi, n, endpoint=False))], 1)
    ratios = {}
    # LIBERO's cylinders and cups that its rows set close to a neighbour (tasks 3, 4, 6, 7)
    round_models = {"alphabet_soup", "tomato_sauce", "wine_bottle", "porcelain_mug", "red_coffee_mug",
                    "white_yellow_mug", "plate"}
    for kind, (t, obj) in _objects(scene).items():
        if kind not in round_models:
            continue
        body = S._body(t, obj + "_main")
        up = int(np.argmax(np.abs(quat_to_mat_np(body["quat"])[2])))
        flat = [k for k in range(3) if k != up]
        pts = np.concatenate([_box_corners(g) for g in S._collision_boxes(obj, body)])[:, flat]
        proj = pts @ dirs.T
        libero_mean_width = float((proj.max(0) - proj.min(0)).mean())
        c, h = S.object_box(obj, body)
        a, b = h[flat]
        box_mean_width = 4 * (a + b) / np.pi  # Cauchy: perimeter / pi
        ratios[kind] = box_mean_width / libero_mean_width
        assert abs(ratios[kind] - 1) < 0.05, (kind, box_mean_width, libero_mean_width)
        assert h[up] == pytest.approx(S.boxes_aabb(S._collision_boxes(obj, body))[1][up])
    assert set(ratios) == round_models  # every round model is checked
