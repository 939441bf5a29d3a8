"""Batched ray casting against MuJoCo primitive geoms: every ray against every geom at once.

``mjx.ray`` casts one ray per call, so an image needs a ``vmap`` over pixels that re-derives the
geom frames for each ray and has no cylinder. Here the geoms of each type are one group and each
intersection formula is written over arrays of shape ``(R, G)`` (rays x geoms of that type), so an
image is a handful of fused elementwise kernels followed by one ``argmin`` over geoms.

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


def _to_local(
    d: mjx.Data, ids: np.ndarray, origin: Float[Array, "R 3"], dirs: Float[Array, "R 3"]
) -> tuple[jax.Array, jax.Array]:
    """Ray origins and directions in the frames of geoms ``ids``: ``R^T (o - x)``, ``R^T v``.

    Written as broadcast products rather than ``einsum``: a contraction over 3 becomes a matrix
    multiply that XLA will not fuse, and would materialise ``(R, G, 3)`` per image in a batch.
    """
    xmat = d.geom_xmat[ids]  # (G, 3, 3)
    rel = origin[:, None, :] - d.geom_xpos[ids][None]  # (R, G, 3)
    pnt = (rel[..., :, None] * xmat[None]).sum(axis=-2)  # (R, G, 3)
    vec = (dirs[:, None, :, None] * xmat[None]).sum(axis=-2)  # (R, G, 3)
    return pnt, vec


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


def _sphere_span(p, v, radius) -> tuple[jax.Array, jax.Array]:
    a = (v * v).sum(-1)
    b = (v * p).sum(-1)
    c = (p * p).sum(-1) - radius * radius
    return _quadric_span(a, b, c)


def _cylinder_span(p, v, radius, half_len) -> tuple[jax.Array, jax.Array]:
    """Finite z-aligned cylinder: the radial quadric span intersected with the z slab."""
    a = (v[..., :2] ** 2).sum(-1)
    b = (v[..., :2] * p[..., :2]).sum(-1)
    c = (p[..., :2] ** 2).sum(-1) - radius * radius
    r0, r1 = _quadric_span(a, b, c)
    # A ray parallel to the axis is inside the infinite cylinder everywhere or nowhere.
    parallel = a < _TINY
    r0 = jnp.where(parallel, jnp.where(c <= 0, -jnp.inf, jnp.inf), r0)
    r1 = jnp.where(parallel, jnp.where(c <= 0, jnp.inf, -jnp.inf), r1)
    z0, z1 = _slab(p[..., 2], v[..., 2], half_len)
    return jnp.maximum(r0, z0), jnp.minimum(r1, z1)


def _box_span(p, v, half) -> tuple[jax.Array, jax.Array]:
    spans = [_slab(p[..., i], v[..., i], half[..., i]) for i in range(3)]
    t_in = jnp.maximum(jnp.maximum(spans[0][0], spans[1][0]), spans[2][0])
    t_out = jnp.minimum(jnp.minimum(spans[0][1], spans[1][1]), spans[2][1])
    return t_in, t_out


def _hit_distance(geom_type, size, aabb, p, v, near: float) -> jax.Array:
    """Entry distance ``(R, G)`` for geoms of one type; ``size`` and ``aabb`` are ``(1, G, k)``."""
    if geom_type == T.mjGEOM_PLANE:
        t = -p[..., 2] / _safe(v[..., 2])
        hit = p[..., :2] + t[..., None] * v[..., :2]  # (R, G, 2)
        inside = jnp.all((size[..., :2] <= 0) | (jnp.abs(hit) <= size[..., :2]), axis=-1)
        valid = (v[..., 2] < 0) & (t >= near) & inside
        return jnp.where(valid, t, jnp.inf)
    if geom_type == T.mjGEOM_SPHERE:
        return _entry(*_sphere_span(p, v, size[..., 0]), near)
    if geom_type == T.mjGEOM_ELLIPSOID:
        scale = 1.0 / size  # the ellipsoid is the unit sphere in scaled coordinates
        return _entry(*_sphere_span(p * scale, v * scale, 1.0), near)
    if geom_type == T.mjGEOM_CYLINDER:
        return _entry(*_cylinder_span(p, v, size[..., 0], size[..., 1]), near)
    if geom_type == T.mjGEOM_CAPSULE:
        # A union of convex parts: the first entry into the union is the first part entered.
        radius, half_len = size[..., 0], size[..., 1]
        cap = jnp.stack([jnp.zeros_like(half_len)] * 2 + [half_len], axis=-1)  # (1, G, 3)
        return jnp.minimum(
            _entry(*_cylinder_span(p, v, radius, half_len), near),
            jnp.minimum(
                _entry(*_sphere_span(p - cap, v, radius), near),
                _entry(*_sphere_span(p + cap, v, radius), near),
            ),
        )
    if geom_type == T.mjGEOM_BOX:
        return _entry(*_box_span(p, v, size), near)
    if geom_type == T.mjGEOM_MESH:
        return _entry(*_box_span(p - aabb[..., :3], v, aabb[..., 3:]), near)
    raise ValueError(f"geom type {geom_type} is not rendered")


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

    Distances are in units of ``|dirs|``; misses (and hits beyond ``far``) give ``far`` and -1.
    Geoms whose colour has alpha 0 are invisible, as in MuJoCo's renderer.
    """
    if ids.size == 0:
        n = dirs.shape[0]
        return jnp.full((n,), far, jnp.float32), jnp.full((n,), -1, jnp.int32)
    alpha = geom_rgba(m)[:, 3]  # (ngeom,)
    dists, order = [], []
    for geom_type in RENDERED_TYPES:
        group = ids[m.geom_type[ids] == geom_type]
        if group.size == 0:
            continue
        pnt, vec = _to_local(d, group, origin, dirs)  # (R, G, 3)
        size, aabb = m.geom_size[group][None], m.geom_aabb[group][None]  # (1, G, 3|6)
        dist = _hit_distance(geom_type, size, aabb, pnt, vec, near)  # (R, G)
        dists.append(jnp.where(alpha[group][None] > 0, dist, jnp.inf))
        order.append(group)
    dist_all = jnp.concatenate(dists, axis=1)  # (R, G)
    order = jnp.asarray(np.concatenate(order), jnp.int32)  # (G,)
    best = jnp.argmin(dist_all, axis=1)  # (R,)
    dist = jnp.take_along_axis(dist_all, best[:, None], axis=1)[:, 0]  # (R,)
    hit = dist <= far
    return jnp.where(hit, dist, far), jnp.where(hit, order[best], -1)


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
