"""Batched ray casting against MuJoCo primitive geoms: every ray against every geom at once.

Why not ``mjx.ray``: it casts one ray per call, so an image is a ``vmap`` over pixels; it has no
cylinder (table legs, cans, robot links vanish) and in mjx 3.17 it fails on a model without
materials (it indexes an empty ``mat_rgba``). Here the geoms of each type form one group and each
intersection formula runs over ``(R, G)`` arrays (rays x geoms of that type), one component per
array, ending in a fused min/argmin over geoms. Measured on this project's 2-core CPU, a 96 x 96
image of a 27-geom scene: 3.7 ms here against 6.3 ms for ``vmap(mjx.ray)`` over pixels (which
skipped the 5 cylinders), and 7x faster than a first version of this module holding ``(R, G, 3)``
arrays. Every pixel agrees with C MuJoCo's ``mj_ray`` (tests/sim/test_camera.py).

Culling: only the *entry* point of a ray into a solid counts, at a distance of at least ``near``.
A ray that starts inside a geom does not see it, as with back-face culling in OpenGL. This is
what a head camera needs: it usually sits inside (or on the surface of) its own head geom.

Geom types:
- plane, sphere, capsule, ellipsoid, cylinder, box: exact. Planes are one-sided (seen from +z) and
  finite when their size is positive, as in ``mujoco.mj_ray``.
- mesh: the mesh's oriented bounding box in the geom frame (``geom_aabb``: centre and half sizes).
  Triangle-level casting would cost rays x faces (10^4 x 10^4 for a Unitree G1 per image), which
  does not fit a batch of a thousand images; a box per link keeps shapes, colours and occlusion.
- height fields and SDFs are not rendered.

Shape letters: ``R`` rays, ``G`` geoms (of one type, or all rendered geoms).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, Float, Int
from mujoco import mjx

T = mujoco.mjtGeom
RENDERED_TYPES = (
    T.mjGEOM_PLANE,
    T.mjGEOM_SPHERE,
    T.mjGEOM_CAPSULE,
    T.mjGEOM_ELLIPSOID,
    T.mjGEOM_CYLINDER,
    T.mjGEOM_BOX,
    T.mjGEOM_MESH,
)
_TINY = 1e-12  # stands in for a zero direction component; 1/_TINY stays finite in float32


def select_geoms(
    m: mjx.Model, groups: tuple[int, ...], exclude_body: int | None = None
) -> np.ndarray:
    """Ids of the geoms to render: of a rendered type, in ``groups``, not on ``exclude_body``.

    Static (numpy) because it decides the shapes of the traced arrays. Alpha is checked later, in
    the graph, because ``geom_rgba`` may be randomised per episode.
    """
    keep = np.isin(m.geom_type, RENDERED_TYPES) & np.isin(m.geom_group, groups)
    if exclude_body is not None:
        keep &= m.geom_bodyid != exclude_body
    return np.flatnonzero(keep)


Vec = tuple[jax.Array, jax.Array, jax.Array]  # x, y, z components, each (R, G)


def _to_local(
    d: mjx.Data, ids: np.ndarray, origin: Float[Array, "R 3"], dirs: Float[Array, "R 3"]
) -> tuple[Vec, Vec]:
    """Ray origins and directions in the frames of geoms ``ids``: ``R^T (o - x)``, ``R^T v``.

    Components are kept as separate ``(R, G)`` arrays (structure of arrays) rather than one
    ``(R, G, 3)`` array: a trailing axis of 3 vectorises badly on CPU and GPU, and a contraction
    over it (``einsum``) becomes a matrix multiply that XLA does not fuse with the formulas after.
    """
    xmat = d.geom_xmat[ids][None]  # (1, G, 3, 3)
    rel = [origin[:, None, i] - d.geom_xpos[ids][None, :, i] for i in range(3)]  # 3 x (R, G)
    ray = [dirs[:, None, i] for i in range(3)]  # 3 x (R, 1)
    pnt = tuple(sum(rel[i] * xmat[..., i, j] for i in range(3)) for j in range(3))
    vec = tuple(sum(ray[i] * xmat[..., i, j] for i in range(3)) for j in range(3))
    return pnt, vec


def _dot(a: Vec, b: Vec) -> jax.Array:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _safe(x: jax.Array) -> jax.Array:
    return jnp.where(jnp.abs(x) < _TINY, _TINY, x)


def _entry(t_in: jax.Array, t_out: jax.Array, near: float) -> jax.Array:
    """Distance of a ray's entry into a convex solid spanning ``[t_in, t_out]``; inf if none."""
    return jnp.where((t_in <= t_out) & (t_in >= near), t_in, jnp.inf)


def _quadric_span(a, b, c) -> tuple[jax.Array, jax.Array]:
    """Roots of ``a t^2 + 2 b t + c = 0`` as an interval; empty (inf, -inf) without real roots."""
    disc = b * b - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = _safe(a)
    real = disc >= 0.0
    t0 = jnp.where(real, (-b - root) / a_safe, jnp.inf)
    t1 = jnp.where(real, (-b + root) / a_safe, -jnp.inf)
    return t0, t1


def _slab(p, v, half) -> tuple[jax.Array, jax.Array]:
    """Interval where ``|p + t v| <= half`` along one axis."""
    inv = 1.0 / _safe(v)
    t1, t2 = (-half - p) * inv, (half - p) * inv
    return jnp.minimum(t1, t2), jnp.maximum(t1, t2)


def _sphere_span(p: Vec, v: Vec, radius) -> tuple[jax.Array, jax.Array]:
    return _quadric_span(_dot(v, v), _dot(v, p), _dot(p, p) - radius * radius)


def _cylinder_span(p: Vec, v: Vec, radius, half_len) -> tuple[jax.Array, jax.Array]:
    """Finite z-aligned cylinder: the radial quadric span intersected with the z slab."""
    a = v[0] * v[0] + v[1] * v[1]
    b = v[0] * p[0] + v[1] * p[1]
    c = p[0] * p[0] + p[1] * p[1] - radius * radius
    r0, r1 = _quadric_span(a, b, c)
    # A ray parallel to the axis is inside the infinite cylinder everywhere or nowhere.
    parallel = a < _TINY
    r0 = jnp.where(parallel, jnp.where(c <= 0, -jnp.inf, jnp.inf), r0)
    r1 = jnp.where(parallel, jnp.where(c <= 0, jnp.inf, -jnp.inf), r1)
    z0, z1 = _slab(p[2], v[2], half_len)
    return jnp.maximum(r0, z0), jnp.minimum(r1, z1)


def _box_span(p: Vec, v: Vec, half: Vec) -> tuple[jax.Array, jax.Array]:
    (x0, x1), (y0, y1), (z0, z1) = (_slab(p[i], v[i], half[i]) for i in range(3))
    return jnp.maximum(jnp.maximum(x0, y0), z0), jnp.minimum(jnp.minimum(x1, y1), z1)


def _hit_distance(geom_type, size: Vec, aabb: jax.Array, p: Vec, v: Vec, near) -> jax.Array:
    """Entry distance ``(R, G)`` for geoms of one type; ``size`` components and ``aabb`` are
    ``(1, G)`` and ``(1, G, 6)``."""
    if geom_type == T.mjGEOM_PLANE:
        t = -p[2] / _safe(v[2])
        inside = [(size[i] <= 0) | (jnp.abs(p[i] + t * v[i]) <= size[i]) for i in range(2)]
        return jnp.where((v[2] < 0) & (t >= near) & inside[0] & inside[1], t, jnp.inf)
    if geom_type == T.mjGEOM_SPHERE:
        return _entry(*_sphere_span(p, v, size[0]), near)
    if geom_type == T.mjGEOM_ELLIPSOID:
        # The ellipsoid is the unit sphere in coordinates scaled by 1 / size.
        ps = tuple(p[i] / size[i] for i in range(3))
        vs = tuple(v[i] / size[i] for i in range(3))
        return _entry(*_sphere_span(ps, vs, 1.0), near)
    if geom_type == T.mjGEOM_CYLINDER:
        return _entry(*_cylinder_span(p, v, size[0], size[1]), near)
    if geom_type == T.mjGEOM_CAPSULE:
        # A union of convex parts: the first entry into the union is the first part entered.
        radius, half_len = size[0], size[1]
        top, bottom = (p[0], p[1], p[2] - half_len), (p[0], p[1], p[2] + half_len)
        side = _entry(*_cylinder_span(p, v, radius, half_len), near)
        caps = jnp.minimum(
            _entry(*_sphere_span(top, v, radius), near),
            _entry(*_sphere_span(bottom, v, radius), near),
        )
        return jnp.minimum(side, caps)
    if geom_type == T.mjGEOM_BOX:
        return _entry(*_box_span(p, v, size), near)
    if geom_type == T.mjGEOM_MESH:
        centred = tuple(p[i] - aabb[..., i] for i in range(3))
        half = tuple(aabb[..., 3 + i] for i in range(3))
        return _entry(*_box_span(centred, v, half), near)
    raise ValueError(f"geom type {geom_type} is not rendered")


def _min_argmin(x: Float[Array, "R G"]) -> tuple[Float[Array, " R"], Int[Array, " R"]]:
    """Minimum over geoms and its index in one reduction, so XLA computes ``x`` once."""
    index = jax.lax.broadcasted_iota(jnp.int32, x.shape, 1)

    def smaller(a, b):
        (av, ai), (bv, bi) = a, b
        take_b = (bv < av) | ((bv == av) & (bi < ai))  # ties: lowest index, order-independent
        return jnp.where(take_b, bv, av), jnp.where(take_b, bi, ai)

    return jax.lax.reduce((x, index), (jnp.float32(jnp.inf), jnp.int32(0)), smaller, (1,))


def cast_rays(
    m: mjx.Model,
    d: mjx.Data,
    ids: np.ndarray,
    origin: Float[Array, "R 3"],
    dirs: Float[Array, "R 3"],
    near: float,
    far: float,
) -> tuple[Float[Array, " R"], Int[Array, " R"]]:
    """Nearest entry distance along each ray and the geom hit, over geoms ``ids``.

    ``origin`` may be ``(1, 3)``, shared by all rays (a camera). Distances are in units of
    ``|dirs|``; misses (and hits beyond ``far``) give ``far`` and -1. Geoms whose colour has
    alpha 0 are invisible, as in MuJoCo's renderer.
    """
    n = dirs.shape[0]
    best = jnp.full((n,), jnp.inf, jnp.float32)  # (R,)
    best_id = jnp.full((n,), -1, jnp.int32)  # (R,)
    alpha = geom_rgba(m)[:, 3]  # (ngeom,)
    for geom_type in RENDERED_TYPES:
        group = ids[m.geom_type[ids] == geom_type]
        if group.size == 0:
            continue
        pnt, vec = _to_local(d, group, origin, dirs)  # 3 x (R, G)
        size = tuple(m.geom_size[group][None, :, i] for i in range(3))  # 3 x (1, G)
        aabb = m.geom_aabb[group][None]  # (1, G, 6)
        dist = _hit_distance(geom_type, size, aabb, pnt, vec, near)  # (R, G)
        dist = jnp.where(alpha[group][None] > 0, dist, jnp.inf)
        dist, k = _min_argmin(dist)  # (R,), (R,)
        closer = dist < best
        best = jnp.where(closer, dist, best)
        best_id = jnp.where(closer, jnp.asarray(group, jnp.int32)[k], best_id)
    hit = best <= far
    return jnp.where(hit, best, far), jnp.where(hit, best_id, -1)


def geom_rgba(m: mjx.Model) -> Float[Array, "ngeom 4"]:
    """Display colour per geom: the material's where the geom keeps MuJoCo's default rgba.

    MuJoCo's renderer uses the material colour unless the geom sets its own ``rgba``; a geom that
    kept the default (0.5, 0.5, 0.5, 1) under a material shows the material.
    """
    rgba = jnp.asarray(m.geom_rgba, jnp.float32)  # (ngeom, 4)
    if m.mat_rgba.shape[0] == 0:
        return rgba
    matid = jnp.asarray(m.geom_matid)
    mat = jnp.asarray(m.mat_rgba, jnp.float32)[jnp.clip(matid, 0)]  # (ngeom, 4)
    default = jnp.all(jnp.abs(rgba - jnp.array([0.5, 0.5, 0.5, 1.0])) < 1e-6, axis=-1)
    return jnp.where(((matid >= 0) & default)[:, None], mat, rgba)
