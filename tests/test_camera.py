"""Contract: cameras (stagejax/sim/camera.py).

Facts tested against: MuJoCo's own C ray caster (`mujoco.mj_ray`) on a scene of every
supported geom type, the pinhole model of MuJoCo cameras (-z forward, +y up, vertical fovy),
LIBERO's evaluator orientation (180-degree rotation of robosuite's frames), and the
real LIBERO image of task 0 (`shared/libero10/images/task0.png`, basket on the left).
"""

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mujoco import mjx

from stagejax.errors import InputError
from stagejax.sim import camera

TABLE_RGB = (0.6, 0.4, 0.2)
BALL_RGB = (0.9, 0.1, 0.1)
BALL0 = (0.15, -0.15, 0.5)  # the ball's initial position

XML = f"""
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" rgba="0.3 0.3 0.3 1"/>
    <geom name="table" type="box" pos="0 0 0.4" size="0.5 0.6 0.02" rgba="{' '.join(map(str, TABLE_RGB))} 1"/>
    <body name="obj" pos="{BALL0[0]} {BALL0[1]} {BALL0[2]}"><freejoint/>
      <geom name="ball" type="sphere" size="0.05" rgba="{' '.join(map(str, BALL_RGB))} 1"/></body>
    <geom name="cap" type="capsule" pos="0.1 0.2 0.5" size="0.03 0.06" euler="0.4 0.3 0" rgba="0.1 0.8 0.1 1"/>
    <geom name="cyl" type="cylinder" pos="0.1 -0.1 0.5" size="0.04 0.05" euler="0 0.5 0.2" rgba="0.1 0.1 0.9 1"/>
    <geom name="ell" type="ellipsoid" pos="-0.15 0.0 0.5" size="0.08 0.04 0.03" euler="0.2 0 0.7" rgba="0.9 0.9 0.1 1"/>
    <geom name="crate" type="box" pos="-0.1 -0.25 0.48" size="0.05 0.04 0.06" euler="0 0 0.6" rgba="0.5 0.1 0.6 1"/>
    <camera name="agentview" pos="0.6066 0 0.96" xyaxes="0 1 0 -0.5288 0 0.8488" fovy="45"/>
    <camera name="top" pos="0 0 2" xyaxes="1 0 0 0 1 0" fovy="75"/>
  </worldbody>
</mujoco>"""

MODEL = mujoco.MjModel.from_xml_string(XML)
MX = mjx.put_model(MODEL)
GEOM = {mujoco.mj_id2name(MODEL, mujoco.mjtObj.mjOBJ_GEOM, i): i for i in range(MODEL.ngeom)}
TOP = 1  # camera index of the straight-down camera


@jax.jit
def _forward(qpos):
    return mjx.forward(MX, mjx.make_data(MX).replace(qpos=qpos))


def _inputs(qpos=None) -> camera.RenderInputs:
    d = _forward(jnp.asarray(MODEL.qpos0 if qpos is None else qpos, jnp.float32))
    return _inputs_from_data(d)


def _inputs_from_data(d) -> camera.RenderInputs:
    return camera.RenderInputs(
        geom_type=np.asarray(MODEL.geom_type, np.int32),
        geom_size=jnp.asarray(MODEL.geom_size, jnp.float32),
        geom_rgba=jnp.asarray(MODEL.geom_rgba, jnp.float32),
        geom_xpos=d.geom_xpos, geom_xmat=d.geom_xmat,
        geom_visible=jnp.ones(MODEL.ngeom, bool),
        cam_pos=d.cam_xpos, cam_xmat=d.cam_xmat,
        cam_fovy=jnp.asarray(MODEL.cam_fovy, jnp.float32))


def _ball_qpos(xyz):
    q = np.array(MODEL.qpos0, np.float64)
    q[:3] = xyz
    return q


def _project(cam, point, res, libero_flip=True):
    """Pixel (row, col) of a world point in camera `cam` (MuJoCo pinhole model, float64)."""
    d = mujoco.MjData(MODEL)
    mujoco.mj_forward(MODEL, d)
    R = d.cam_xmat[cam].reshape(3, 3)
    local = R.T @ (np.asarray(point, np.float64) - d.cam_xpos[cam])
    f = 0.5 * res / np.tan(np.deg2rad(MODEL.cam_fovy[cam]) / 2)
    x, y = f * local[0] / -local[2], f * local[1] / -local[2]
    if libero_flip:
        x = -x
    return res / 2 - y - 0.5, res / 2 + x - 0.5


@functools.lru_cache(maxsize=None)
def _render_fn(res, flip):
    gt = np.asarray(MODEL.geom_type, np.int32)  # static: closed over, not a jit argument
    return jax.jit(lambda i: camera.render(i._replace(geom_type=gt), res, flip))


def _render(inp, res=32, flip=True):
    return np.asarray(_render_fn(res, flip)(inp._replace(geom_type=None)))


def test_matches_mujoco_mj_ray():
    """Depth and geom id of every pixel agree with MuJoCo's C ray caster (all geom types)."""
    res = 24
    inp = _inputs()
    depth, gid, normal = (np.asarray(a) for a in jax.jit(
        lambda i: camera.raycast(i._replace(geom_type=inp.geom_type), res, libero_flip=False))(
            inp._replace(geom_type=None)))
    d = mujoco.MjData(MODEL)
    mujoco.mj_forward(MODEL, d)
    geomid = np.zeros(1, np.int32)
    agree, total, seen_types = 0, 0, set()
    for c in range(MODEL.ncam):
        R = d.cam_xmat[c].reshape(3, 3)
        f = 0.5 * res / np.tan(np.deg2rad(MODEL.cam_fovy[c]) / 2)
        for i in range(res):
            for j in range(res):
                v = R @ np.array([j + 0.5 - res / 2, res / 2 - i - 0.5, -f])
                v /= np.linalg.norm(v)
                dist = mujoco.mj_ray(MODEL, d, d.cam_xpos[c], v, None, 1, -1, geomid)
                total += 1
                if geomid[0] == gid[c, i, j]:
                    agree += 1
                    if dist >= 0:
                        seen_types.add(int(MODEL.geom_type[geomid[0]]))
                        assert depth[c, i, j] == pytest.approx(dist, rel=1e-4, abs=1e-4)
    assert agree / total > 0.99, f"geom ids agree on only {agree}/{total} pixels"
    assert seen_types >= {0, 2, 3, 4, 5, 6}, seen_types  # every supported type was checked
    assert np.all(np.isfinite(depth)) and np.all(np.isfinite(normal))


def test_table_pixel_shows_table_colour():
    """The top camera's centre ray hits the table top (nothing else is at x=y=0)."""
    img = _render(_inputs())[TOP]
    px = img[15:17, 15:17].reshape(-1, 3).astype(float).mean(0)
    assert px.max() > 40
    # shading scales brightness only: the colour's proportions are the table's
    np.testing.assert_allclose(px / px.sum(), np.array(TABLE_RGB) / sum(TABLE_RGB), atol=0.02)


def test_moved_object_changes_only_where_it_is():
    res = 32
    before = _render(_inputs(), res)
    target = np.array([0.0, 0.1, 0.6])  # above the table, seen by both cameras
    after = _render(_inputs(_ball_qpos(target)), res)
    for cam in range(2):
        r, c = _project(cam, target, res)
        rr, cc = np.rint(r).astype(int), np.rint(c).astype(int)
        assert 2 <= rr < res - 2 and 2 <= cc < res - 2
        px = after[cam, rr, cc].astype(float)
        np.testing.assert_allclose(px / px.sum(), np.array(BALL_RGB) / sum(BALL_RGB), atol=0.03)
        changed = np.any(after[cam] != before[cam], axis=-1)
        rows, cols = np.nonzero(changed)
        # the ball's image radius plus its old spot (BALL0)
        r0, c0 = _project(cam, BALL0, res)
        near_new = np.hypot(rows - r, cols - c) < 6
        near_old = np.hypot(rows - r0, cols - c0) < 6
        assert np.all(near_new | near_old), "pixels changed far from the moved object"
        assert near_new.sum() >= 2


@pytest.mark.parametrize("flip", [False, True])
def test_orientation_left_and_up(flip):
    """Camera-left (-x) lands on the image's left in the true view and on the right after
    LIBERO's 180-degree rotation; camera-up (+y) is the top half either way."""
    d = mujoco.MjData(MODEL)
    mujoco.mj_forward(MODEL, d)
    R, o = d.cam_xmat[TOP].reshape(3, 3), d.cam_xpos[TOP]
    res = 32
    for offset, check in [((-0.25, 0.0), "left"), ((0.0, 0.25), "top")]:
        p = o + R @ np.array([offset[0], offset[1], -0.6])  # 0.6 m in front of the camera
        img_b = _render(_inputs(), res, flip)[TOP]
        img_a = _render(_inputs(_ball_qpos(p)), res, flip)[TOP]
        changed = np.any(img_a != img_b, axis=-1)
        rows, cols = np.nonzero(changed)
        # ignore the ball's old spot on the table
        r0, c0 = _project(TOP, BALL0, res, flip)
        keep = np.hypot(rows - r0, cols - c0) > 5
        rows, cols = rows[keep], cols[keep]
        assert len(rows) > 3
        if check == "left":
            assert np.all(cols < res / 2) if not flip else np.all(cols >= res / 2)
            assert np.abs(rows.mean() - (res / 2 - 0.5)) < 2
        else:
            assert np.all(rows < res / 2)
            assert np.abs(cols.mean() - (res / 2 - 0.5)) < 2


def test_batch_of_16_matches_batch_of_1():
    rng = np.random.default_rng(3)
    qs = np.stack([_ball_qpos(rng.uniform([-0.4, -0.5, 0.45], [0.4, 0.5, 0.9])) for _ in range(16)])
    batch = _inputs_from_data(jax.tree.map(lambda *x: jnp.stack(x), *[_forward(jnp.asarray(q, jnp.float32)) for q in qs]))
    gt = np.asarray(MODEL.geom_type, np.int32)
    f16 = jax.jit(lambda b: camera.render_batch(b._replace(geom_type=gt), 16))
    many = np.asarray(f16(batch._replace(geom_type=None)))
    assert many.shape == (16, 2, 16, 16, 3) and many.dtype == np.uint8
    for i in (0, 5, 15):
        one = _render(_inputs(qs[i]), 16)
        np.testing.assert_array_equal(many[i], one)
    assert len({m.tobytes() for m in many}) > 8  # the envs really differ


def test_traced_geom_type_renders_the_same():
    inp = _inputs()
    static = _render(inp, 16)
    traced = np.asarray(jax.jit(lambda i: camera.render(i, 16))(inp))  # geom_type traced
    np.testing.assert_array_equal(static, traced)


def test_invisible_geom_is_not_drawn():
    inp = _inputs()
    vis = np.ones(MODEL.ngeom, bool)
    vis[GEOM["table"]] = False
    img = _render(inp._replace(geom_visible=jnp.asarray(vis)))[TOP]
    px = img[15:17, 15:17].reshape(-1, 3).astype(float).mean(0)
    np.testing.assert_allclose(px / px.sum(), [1 / 3] * 3, atol=0.02)  # the grey floor


@settings(max_examples=8, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
       st.floats(0.0, 0.2), st.sampled_from([0.0, 1e-7, 0.3]))
def test_no_nan_for_any_pose(xyzq, size_scale, tilt):
    """Random object poses, degenerate sizes, and axis-aligned rays give finite outputs."""
    inp = _inputs(np.array(xyzq) * [0.5, 0.5, 1.0, 1, 1, 1, 1] + [0, 0, 0.5, 1e-3, 0, 0, 0])
    size = np.asarray(inp.geom_size) * np.float32(size_scale * 5)
    cam_xmat = np.asarray(inp.cam_xmat).copy()
    c, s = np.cos(tilt), np.sin(tilt)
    cam_xmat[TOP] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float32)
    inp = inp._replace(geom_size=jnp.asarray(size), cam_xmat=jnp.asarray(cam_xmat))
    depth, gid, normal = (np.asarray(a) for a in _RAYCAST(inp._replace(geom_type=None)))
    assert np.all(np.isfinite(depth)) and np.all(np.isfinite(normal))
    assert np.all((gid >= -1) & (gid < MODEL.ngeom))
    assert np.all((depth == -1) == (gid == -1))


_RAYCAST = jax.jit(lambda i: camera.raycast(
    i._replace(geom_type=np.asarray(MODEL.geom_type, np.int32)), 12))


def test_bad_inputs_raise_clear_errors():
    inp = _inputs()
    with pytest.raises(InputError, match="resolution"):
        camera.render(inp, 0)
    with pytest.raises(InputError, match="geom_xmat"):
        camera.render(inp._replace(geom_xmat=inp.geom_xmat[:, :2]), 8)
    with pytest.raises(InputError, match="RenderInputs"):
        camera.render(dict(inp._asdict()), 8)


# ----------------------------------------------------------------------------- the real scene


def _reference_camera(task, name):
    import json

    ref = json.load(open(os.path.join(os.path.dirname(__file__), "..", "stagejax", "sim", "data",
                                      "libero10.json")))
    cam = next(c for c in ref["tasks"][task]["cameras"] if c["name"] == name)
    return np.array(cam["pos"]), np.array(cam["xmat"]).reshape(3, 3), cam["fovy"]


@pytest.mark.slow
def test_real_scene_agentview_task0():
    """LIBERO task 0 agentview: a table point free of objects shows the table (hit and
    colour), and the basket (world +y) is on the image's left as in images/task0.png."""
    from stagejax import config, sim
    from stagejax.sim import env
    from stagejax.sim.tasks import BASKET_SLOT

    scene = sim.build_scene(config.get_preset("smoke").sim)
    init = jax.tree.map(lambda x: x[0], sim.libero_init_states(scene, 0))
    gt = np.asarray(scene.mj_model.geom_type, np.int32)
    res = 32

    @jax.jit
    def look(i):
        s = env.reset(scene, 0, i)
        inp = env.render_inputs(scene, s)._replace(geom_type=gt)
        obs = env.observe(scene, s, dataclasses.replace(config.CameraConfig(), resolution=res))
        return camera.render(inp, res), camera.raycast(inp, res), inp.cam_pos, inp.cam_xmat, obs

    img, (depth, gid, _), cam_pos, cam_xmat, obs = jax.device_get(look(init))
    assert isinstance(obs, sim.Observation)
    assert obs.images.shape == (2, res, res, 3) and obs.images.dtype == np.uint8
    assert obs.state.shape == (8,) and obs.state.dtype == np.float32
    np.testing.assert_array_equal(obs.images, img)
    img, gid = np.asarray(img), np.asarray(gid)
    pos, R, fovy = _reference_camera(0, "agentview")
    np.testing.assert_allclose(cam_pos[0], pos, atol=1e-3)  # LIBERO's pose
    np.testing.assert_allclose(cam_xmat[0], R, atol=1e-3)
    # project the free table point (0.2, 0, 0.41) with LIBERO's camera (flipped view)
    local = R.T @ (np.array([0.2, 0.0, 0.41]) - pos)
    f = 0.5 * res / np.tan(np.deg2rad(fovy) / 2)
    row = int(np.rint(res / 2 - f * local[1] / -local[2] - 0.5))
    col = int(np.rint(res / 2 - f * local[0] / -local[2] - 0.5))
    names = {mujoco.mj_id2name(scene.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in [gid[0, row, col]]}
    assert names & {"table", "table_vis"}, names
    rgb = np.asarray(scene.mj_model.geom_rgba[gid[0, row, col], :3])
    px = img[0, row, col].astype(float)
    np.testing.assert_allclose(px / px.sum(), rgb / rgb.sum(), atol=0.03)
    basket = np.isin(gid[0], np.asarray(scene.ids.slot_geoms[BASKET_SLOT]))
    assert basket.sum() > 5
    assert np.nonzero(basket)[1].max() < res / 2  # left half, like the real LIBERO image
