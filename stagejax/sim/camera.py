"""Pure-JAX ray-cast cameras for the MJX LIBERO-10 replica.

`RenderInputs` is everything a frame needs (geom shapes, colours, world poses, camera poses);
`render(inputs, resolution)` turns it into `uint8[C, H, W, 3]` images. The policy observation
`sim.Observation(images, state)` is `sim.env.observe(scene, state, cam_cfg)` (the env builds the inputs;
this module knows nothing of the env).

The caster intersects every camera ray with every geom analytically in the geom's local
frame (plane, sphere, capsule, ellipsoid, cylinder, box; other types are never hit) and keeps
the nearest hit. It is one fused, vectorised (pixels x geoms) computation: no Python loop
runs per pixel or per env, so it works under `jit` and `vmap` and is deterministic.

Camera convention is MuJoCo's: the camera looks along its frame's -z, +y is image-up, and
`cam_fovy` is the vertical field of view in degrees. Images are upright (row 0 = top of the
view). With `libero_flip=True` (the default) they are also mirrored left-right, exactly like
LIBERO's evaluators show them: robosuite's raw frames are upside down and the evaluators
rotate them 180 degrees, which turns them upright *and* mirrors them (in task 0 the basket
sits at world +y, the agentview camera's right, yet appears on the left of
`shared/libero10/images/task0.png`). `libero_flip=False` gives the true camera view.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax.errors import InputError

# MuJoCo's mjtGeom codes.
GEOM_PLANE, GEOM_HFIELD, GEOM_SPHERE, GEOM_CAPSULE = 0, 1, 2, 3
GEOM_ELLIPSOID, GEOM_CYLINDER, GEOM_BOX, GEOM_MESH = 4, 5, 6, 7
SUPPORTED_TYPES = (GEOM_PLANE, GEOM_SPHERE, GEOM_CAPSULE, GEOM_ELLIPSOID, GEOM_CYLINDER, GEOM_BOX)

NEAR = 0.01  # m; like MuJoCo's znear, and keeps the wrist camera from seeing its own mount
FAR = 50.0  # m
_BIG = 1e10  # "no hit" distance; finite so that no inf/NaN arithmetic can appear
_INFINITE_PLANE = 1e4  # half-extent used for a plane whose size is 0 (MuJoCo: infinite)

BACKGROUND = (0.16, 0.16, 0.18)
AMBIENT = 0.4
DIFFUSE = 0.6
LIGHT_DIR = (0.3, 0.2, 1.0)  # towards the light, world frame (above, slightly in front)
DEPTH_FADE = 0.08  # brightness lost per metre of distance (mild depth cue) ...
DEPTH_FADE_MIN = 0.7  # ... down to at most this factor


class RenderInputs(NamedTuple):
    """One env's scene for the cameras. G geoms, C cameras; matrices map local -> world."""

    geom_type: jax.Array  # i32[G]  MuJoCo mjtGeom codes
    geom_size: jax.Array  # f32[G,3] MuJoCo geom_size (half-extents / radius, half-length)
    geom_rgba: jax.Array  # f32[G,4] in [0, 1]; alpha is ignored (all geoms are opaque)
    geom_xpos: jax.Array  # f32[G,3]
    geom_xmat: jax.Array  # f32[G,3,3]
    geom_visible: jax.Array  # bool[G]
    cam_pos: jax.Array  # f32[C,3]
    cam_xmat: jax.Array  # f32[C,3,3]  columns: camera x (right), y (up), z (backwards)
    cam_fovy: jax.Array  # f32[C]  vertical field of view, degrees


# ----------------------------------------------------------------------------- validation


def _check(inputs: RenderInputs, resolution) -> None:
    """Host-side shape checks (on the trailing, per-env axes; leading batch axes are fine)."""
    if not isinstance(inputs, RenderInputs):
        raise InputError(f"render: inputs must be camera.RenderInputs, got {type(inputs).__name__}")
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution < 1:
        raise InputError(f"render: resolution must be a positive int, got {resolution!r}")
    g = np.shape(inputs.geom_type)[-1:] or (None,)
    c = np.shape(inputs.cam_fovy)[-1:] or (None,)
    (G,), (C,) = g, c
    want = {
        "geom_type": (G,), "geom_size": (G, 3), "geom_rgba": (G, 4), "geom_xpos": (G, 3),
        "geom_xmat": (G, 3, 3), "geom_visible": (G,), "cam_pos": (C, 3),
        "cam_xmat": (C, 3, 3), "cam_fovy": (C,),
    }
    for name, shape in want.items():
        got = tuple(np.shape(getattr(inputs, name)))
        if got[len(got) - len(shape):] != shape or len(got) < len(shape):
            raise InputError(f"RenderInputs.{name}: expected trailing shape {shape}, got {got}")
    if C == 0:
        raise InputError("RenderInputs: no cameras (cam_fovy has length 0)")


def _static_types(geom_type):
    """The geom types as a host array when they are known at trace time, else None."""
    if isinstance(geom_type, jax.core.Tracer):
        return None
    try:
        types = np.asarray(geom_type)
    except Exception:  # noqa: BLE001 - anything not concrete takes the generic path
        return None
    return types if types.ndim == 1 else None


# ----------------------------------------------------------------------------- intersections
# Each kernel takes the ray origin o and unit direction d in the geom's local frame and the
# geom size s, each as a tuple of three component arrays (structure-of-arrays keeps every
# step elementwise, so XLA fuses a whole kernel into one loop over pixels x geoms). It returns
# the entry distance, or _BIG for no hit (a ray starting inside a geom does not see it, like
# back-face culling).


def _valid(t, ok):
    return jnp.where(ok & (t > NEAR) & (t < FAR), t, _BIG)


def _safe_inv(x):
    return 1.0 / jnp.where(jnp.abs(x) < 1e-12, jnp.where(x < 0, -1e-12, 1e-12), x)


def _hit_box(o, d, s):
    t_near, t_far = None, None
    for oi, di, si in zip(o, d, s):
        inv = _safe_inv(di)
        t1 = (-si - oi) * inv
        t2 = (si - oi) * inv
        lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
        t_near = lo if t_near is None else jnp.maximum(t_near, lo)
        t_far = hi if t_far is None else jnp.minimum(t_far, hi)
    return _valid(t_near, t_far >= t_near)


def _hit_plane(o, d, s):
    # Front side (+z) only, like MuJoCo's renderer; size 0 means infinite.
    hx = jnp.where(s[0] > 0, s[0], _INFINITE_PLANE)
    hy = jnp.where(s[1] > 0, s[1], _INFINITE_PLANE)
    t = -o[2] * _safe_inv(d[2])
    x = o[0] + t * d[0]
    y = o[1] + t * d[1]
    ok = (d[2] < 0) & (o[2] > 0) & (jnp.abs(x) <= hx) & (jnp.abs(y) <= hy)
    return _valid(t, ok)


def _entry_root(a, b, c):
    """Smaller root of a t^2 + 2 b t + c = 0 and whether it is an entry (origin outside)."""
    disc = b * b - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    t = (-b - root) / jnp.maximum(a, 1e-20)
    return t, (disc >= 0) & (a > 1e-20) & (c > 0)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _hit_ellipsoid(o, d, s):
    inv_s = [1.0 / jnp.maximum(si, 1e-9) for si in s]
    os_ = [oi * k for oi, k in zip(o, inv_s)]
    ds = [di * k for di, k in zip(d, inv_s)]
    t, ok = _entry_root(_dot(ds, ds), _dot(os_, ds), _dot(os_, os_) - 1.0)
    return _valid(t, ok)


def _sphere_at(o, d, r, cz=0.0):
    oc = (o[0], o[1], o[2] - cz)
    t, ok = _entry_root(1.0, _dot(oc, d), _dot(oc, oc) - r * r)
    return _valid(t, ok)


def _hit_sphere(o, d, s):
    return _sphere_at(o, d, s[0])


def _side(o, d, r, h):
    """Entry into the side of the z-aligned cylinder of radius r, valid within |z| <= h."""
    a = d[0] * d[0] + d[1] * d[1]
    b = o[0] * d[0] + o[1] * d[1]
    c = o[0] * o[0] + o[1] * o[1] - r * r
    t, ok = _entry_root(a, b, c)
    z = o[2] + t * d[2]
    return _valid(t, ok & (jnp.abs(z) <= h))


def _hit_capsule(o, d, s):
    # A capsule is the union of a finite cylinder and two end spheres; the entry into a union
    # of convex sets is the nearest entry, and the flat cylinder caps lie inside the spheres.
    r, h = s[0], s[1]
    best = _side(o, d, r, h)
    best = jnp.minimum(best, _sphere_at(o, d, r, h))
    return jnp.minimum(best, _sphere_at(o, d, r, -h))


def _hit_cylinder(o, d, s):
    r, h = s[0], s[1]
    side = _side(o, d, r, h)
    cap_z = jnp.where(d[2] < 0, h, -h)  # the cap facing the ray
    t = (cap_z - o[2]) * _safe_inv(d[2])
    x = o[0] + t * d[0]
    y = o[1] + t * d[1]
    cap = _valid(t, (jnp.abs(o[2]) > h) & (x * x + y * y <= r * r))
    return jnp.minimum(side, cap)


_KERNELS = {
    GEOM_PLANE: _hit_plane, GEOM_SPHERE: _hit_sphere, GEOM_CAPSULE: _hit_capsule,
    GEOM_ELLIPSOID: _hit_ellipsoid, GEOM_CYLINDER: _hit_cylinder, GEOM_BOX: _hit_box,
}


def _local_normal(geom_type, p, s):
    """Outward normal at local hit point p [..., 3] of a geom of (traced) type [...]."""
    h = s[..., 1:2]
    z = p[..., 2:3]
    zero = jnp.zeros_like(z)
    # box: the face whose normalised coordinate is largest
    q = jnp.abs(p) / jnp.maximum(s, 1e-9)
    axis = jnp.argmax(q, axis=-1)
    n_box = jax.nn.one_hot(axis, 3, dtype=p.dtype) * jnp.sign(p)
    n_sphere = p
    n_ellipsoid = p / jnp.maximum(s * s, 1e-12)
    n_capsule = p - jnp.concatenate([zero, zero, jnp.clip(z, -h, h)], -1)
    on_cap = jnp.abs(z) >= h - 1e-5
    n_cyl = jnp.where(on_cap, jnp.concatenate([zero, zero, jnp.sign(z)], -1),
                      jnp.concatenate([p[..., :2], zero], -1))
    n_plane = jnp.concatenate([zero, zero, jnp.ones_like(z)], -1)
    t = geom_type[..., None]
    n = jnp.select(
        [t == GEOM_PLANE, t == GEOM_SPHERE, t == GEOM_CAPSULE, t == GEOM_ELLIPSOID,
         t == GEOM_CYLINDER],
        [n_plane, n_sphere, n_capsule, n_ellipsoid, n_cyl], n_box)
    return n


# ----------------------------------------------------------------------------- rendering


def _min_and_argmin(t):
    """Row-wise (min, argmin) of t [P, g] > 0 as ONE fused min-reduction.

    The column index is packed into the low mantissa bits of t (positive floats order like
    their int32 bit patterns), so t is computed once; a separate min and argmin would each
    recompute the fused kernel. Costs ceil(log2 g) bits of depth precision (relative 2^-15
    at 256 geoms), far below a pixel's footprint. Ties go to the lower index.
    """
    n = t.shape[1]
    bits = max(1, int(np.ceil(np.log2(max(n, 2)))))
    mask = (1 << bits) - 1
    iota = jax.lax.broadcasted_iota(jnp.int32, t.shape, 1)
    key = (jax.lax.bitcast_convert_type(t, jnp.int32) & ~mask) | iota
    best = jnp.min(key, axis=1)
    return jax.lax.bitcast_convert_type(best & ~mask, jnp.float32), best & mask


def pixel_directions(resolution: int, fovy_deg, libero_flip: bool = True):
    """Unit ray directions f32[H*W, 3] in the camera frame, row-major from the top-left."""
    n = resolution
    f = 0.5 * n / jnp.tan(jnp.deg2rad(fovy_deg) * 0.5)
    idx = jnp.arange(n, dtype=jnp.float32) + 0.5
    u = idx - 0.5 * n  # camera +x (right) across columns
    if libero_flip:
        u = -u
    v = 0.5 * n - idx  # camera +y (up) down the rows
    uu, vv = jnp.meshgrid(u, v)  # [row, col]
    d = jnp.stack([uu, vv, -jnp.broadcast_to(f, uu.shape)], -1).reshape(-1, 3)
    return d / jnp.linalg.norm(d, axis=-1, keepdims=True)


def _groups(geom_type):
    """Per supported type: (type, geom indices, mask-by-type?) — static when types are known."""
    static = _static_types(geom_type)
    G = np.shape(geom_type)[-1]
    if static is not None:
        return [(k, np.nonzero(static == k)[0], False) for k in SUPPORTED_TYPES
                if np.any(static == k)]
    # Types traced: every geom through every kernel, masked by its type (slower, same result).
    return [(k, np.arange(G), True) for k in SUPPORTED_TYPES]


def _trace_camera(inputs: RenderInputs, groups, cam_pos, cam_xmat, fovy, resolution,
                  libero_flip):
    """Nearest hit per pixel: (dirs [P,3], t [P], geom [P], hit [P], unit normal [P,3])."""
    dirs = pixel_directions(resolution, fovy, libero_flip) @ cam_xmat.T  # world [P,3]
    types = jnp.asarray(inputs.geom_type, jnp.int32)
    size = jnp.asarray(inputs.geom_size, jnp.float32)
    xpos = jnp.asarray(inputs.geom_xpos, jnp.float32)
    xmat = jnp.asarray(inputs.geom_xmat, jnp.float32)
    visible = jnp.asarray(inputs.geom_visible, bool)

    dx, dy, dz = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]  # [P,1] each
    t_hit = jnp.full((dirs.shape[0],), _BIG, jnp.float32)
    g = jnp.zeros((dirs.shape[0],), jnp.int32)
    for k, idx, by_type in groups:
        R, p, s = xmat[idx], xpos[idx], size[idx]  # [g,3,3], [g,3], [g,3]
        o_l = jnp.einsum("gji,gj->gi", R, cam_pos[None, :] - p)  # R^T (o - p)   [g,3]
        # R^T d, component by component so that it fuses into the kernel: [P,g] each
        d_l = tuple(dx * R[None, :, 0, i] + dy * R[None, :, 1, i] + dz * R[None, :, 2, i]
                    for i in range(3))
        o_c = tuple(o_l[None, :, i] for i in range(3))
        s_c = tuple(s[None, :, i] for i in range(3))
        t = _KERNELS[k](o_c, d_l, s_c)  # [P,g]
        keep = visible[idx]
        if by_type:
            keep = keep & (types[idx] == k)
        t = jnp.where(keep[None, :], t, _BIG)
        t_k, col = _min_and_argmin(t)
        closer = t_k < t_hit
        g = jnp.where(closer, jnp.asarray(idx, jnp.int32)[col], g)
        t_hit = jnp.where(closer, t_k, t_hit)
    hit = t_hit < _BIG * 0.5

    # Normals only for the winning geom of each pixel.
    R, p, s = xmat[g], xpos[g], size[g]
    t_safe = jnp.where(hit, t_hit, 0.0)
    world_hit = cam_pos[None, :] + t_safe[:, None] * dirs
    p_local = jnp.einsum("pji,pj->pi", R, world_hit - p)
    n_local = _local_normal(types[g], p_local, s)
    n = jnp.einsum("pij,pj->pi", R, n_local)
    n = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-9)
    n = jnp.where(jnp.sum(n * dirs, -1, keepdims=True) > 0, -n, n)  # face the viewer
    return dirs, t_safe, g, hit, n


def _render_camera(inputs: RenderInputs, groups, cam_pos, cam_xmat, fovy, resolution,
                   libero_flip):
    _, t, g, hit, n = _trace_camera(inputs, groups, cam_pos, cam_xmat, fovy, resolution,
                                    libero_flip)
    light = jnp.asarray(LIGHT_DIR, jnp.float32)
    light = light / jnp.linalg.norm(light)
    lambert = jnp.maximum(jnp.sum(n * light, -1), 0.0)
    depth = jnp.clip(1.0 - DEPTH_FADE * t, DEPTH_FADE_MIN, 1.0)
    shade = (AMBIENT + DIFFUSE * lambert) * depth
    rgb = jnp.asarray(inputs.geom_rgba, jnp.float32)[g, :3] * shade[:, None]
    rgb = jnp.where(hit[:, None], rgb, jnp.asarray(BACKGROUND, jnp.float32))
    img = jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    return img.reshape(resolution, resolution, 3)


def _per_camera(inputs, fn):
    cam_pos = jnp.asarray(inputs.cam_pos, jnp.float32)
    cam_xmat = jnp.asarray(inputs.cam_xmat, jnp.float32)
    fovy = jnp.asarray(inputs.cam_fovy, jnp.float32)
    return jax.vmap(fn)(cam_pos, cam_xmat, fovy)


def render(inputs: RenderInputs, resolution: int, libero_flip: bool = True) -> jax.Array:
    """Images uint8[C, resolution, resolution, 3] of one env's cameras (upright).

    Pure and jit/vmap-able (`resolution` and `libero_flip` are static Python values). When
    `inputs.geom_type` is a host numpy array (it is constant across envs: keep it unbatched
    and out of jit arguments, e.g. `mjx.Model.geom_type`) each geom runs only its own type's
    intersection; a traced `geom_type` gives the same images through every kernel, masked,
    at about 5x the cost.
    """
    _check(inputs, resolution)
    groups = _groups(inputs.geom_type)
    if not groups:
        C = np.shape(inputs.cam_fovy)[-1]
        bg = jnp.asarray(np.round(np.asarray(BACKGROUND) * 255), jnp.uint8)
        return jnp.broadcast_to(bg, (C, resolution, resolution, 3))
    return _per_camera(inputs, lambda cp, cm, fv: _render_camera(
        inputs, groups, cp, cm, fv, int(resolution), libero_flip))


def raycast(inputs: RenderInputs, resolution: int, libero_flip: bool = True):
    """What each pixel sees: (distance f32[C,H,W] along the unit ray, -1 on a miss;
    geom id i32[C,H,W], -1 on a miss; unit normal f32[C,H,W,3] facing the camera)."""
    _check(inputs, resolution)
    groups = _groups(inputs.geom_type)
    n = int(resolution)

    def one(cp, cm, fv):
        _, t, g, hit, nrm = _trace_camera(inputs, groups, cp, cm, fv, n, libero_flip)
        return (jnp.where(hit, t, -1.0).reshape(n, n), jnp.where(hit, g, -1).reshape(n, n),
                nrm.reshape(n, n, 3))

    return _per_camera(inputs, one)


_PER_ENV_NDIM = RenderInputs(1, 2, 2, 2, 3, 1, 2, 3, 1)


def render_batch(inputs: RenderInputs, resolution: int, libero_flip: bool = True) -> jax.Array:
    """`render` over a leading env axis: u8[B, C, H, W, 3].

    A field with one more axis than per env is batched; others (e.g. `geom_type`, which
    should stay a host array, or colours shared by all envs) are broadcast.
    """
    _check(inputs, resolution)
    axes = RenderInputs(*(0 if np.ndim(x) == n + 1 else None
                          for x, n in zip(inputs, _PER_ENV_NDIM)))
    if all(a is None for a in axes):
        raise InputError("render_batch: no RenderInputs field has a leading env axis")
    static = {f: getattr(inputs, f) for f, a in zip(RenderInputs._fields, axes) if a is None}
    batched = {f: getattr(inputs, f) for f, a in zip(RenderInputs._fields, axes) if a == 0}

    def one(fields):
        return render(RenderInputs(**fields, **static), resolution, libero_flip)

    return jax.vmap(one)(batched)
