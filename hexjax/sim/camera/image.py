"""Render RGB, depth and geom ids from a model camera, inside jit and vmap, from MJX state.

One primary ray per pixel through the pixel centre (no anti-aliasing), the nearest geom wins, and
its colour is shaded by a directional light plus ambient (Lambert), with a checker on planes so
that ego-motion shows on a plain floor. Depth is MuJoCo's convention: distance along the optical
axis (what a depth camera and ``mujoco.Renderer(depth=True)`` report), not along the ray.

Image rows run top to bottom and columns left to right, as in ``mujoco.Renderer``. A MuJoCo camera
looks along its frame's -z with +y up and +x to the right; ``fovy`` is vertical and the
horizontal extent follows from the aspect ratio.

Shape letters: ``H`` height, ``W`` width, ``R = H * W`` rays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int, UInt8
from mujoco import mjx

from hexjax.errors import ConfigError
from hexjax.sim.camera.config import CameraConfig
from hexjax.sim.camera.raycast import cast_rays, geom_rgba, select_geoms

T = mujoco.mjtGeom


@struct.dataclass
class Frame:
    """One camera image. Under ``vmap`` every field gains the batch axis in front."""

    rgb: Float[Array, "H W 3"]  # linear colour in [0, 1]
    depth: Float[Array, "H W"]  # metres along the optical axis; ``far`` where nothing is hit
    geom_id: Int[Array, "H W"]  # geom seen at each pixel; -1 for background


def to_uint8(rgb: Float[Array, "*B H W 3"]) -> UInt8[Array, "*B H W 3"]:
    """Colour in [0, 1] to uint8, rounding to nearest, for datasets and image encoders."""
    return jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def _check_camera(m: mjx.Model, cam_id: int) -> None:
    ncam = m.cam_bodyid.shape[0]
    if not isinstance(cam_id, int | np.integer) or not 0 <= cam_id < ncam:
        raise ConfigError(
            f"cam_id must be a Python int in [0, {ncam}) (resolve it from a name with "
            f"hexjax.sim.camera.camera_id), got {cam_id!r}"
        )


def pixel_rays(
    m: mjx.Model, d: mjx.Data, cam_id: int, cfg: CameraConfig
) -> tuple[Float[Array, "3"], Float[Array, "H W 3"]]:
    """World origin of camera ``cam_id`` and the unit direction of the ray through each pixel."""
    _check_camera(m, cam_id)
    fovy = m.cam_fovy[cam_id] if cfg.fovy is None else cfg.fovy
    tan_half = jnp.tan(jnp.deg2rad(fovy) / 2.0)
    cols = (jnp.arange(cfg.width, dtype=jnp.float32) + 0.5) / cfg.width * 2.0 - 1.0  # (W,)
    rows = 1.0 - (jnp.arange(cfg.height, dtype=jnp.float32) + 0.5) / cfg.height * 2.0  # (H,)
    shape = (cfg.height, cfg.width)
    x = jnp.broadcast_to(cols[None, :] * tan_half * (cfg.width / cfg.height), shape)  # (H, W)
    y = jnp.broadcast_to(rows[:, None] * tan_half, shape)  # (H, W)
    local = jnp.stack([x, y, -jnp.ones_like(x)], axis=-1)  # (H, W, 3) in the camera frame
    local = local / jnp.linalg.norm(local, axis=-1, keepdims=True)
    xmat = d.cam_xmat[cam_id]  # (3, 3): columns are the camera axes in the world
    dirs = (local[..., None, :] * xmat).sum(axis=-1)  # (H, W, 3)
    return d.cam_xpos[cam_id], dirs


def _unit(v: jax.Array) -> jax.Array:
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _box_normal(q, half) -> list[jax.Array]:
    """Outward normal of the box face nearest to ``q``: the axis where ``|q| / half`` is largest."""
    r = [jnp.abs(q[i]) / jnp.maximum(half[i], 1e-9) for i in range(3)]
    on_x = (r[0] >= r[1]) & (r[0] >= r[2])
    on_y = ~on_x & (r[1] >= r[2])
    on_z = ~on_x & ~on_y
    return [jnp.where(on, jnp.sign(q[i]), 0.0) for i, on in enumerate((on_x, on_y, on_z))]


def _surface(
    m: mjx.Model, d: mjx.Data, gid: Int[Array, " R"], point: Float[Array, "R 3"]
) -> tuple[Float[Array, "R 3"], Float[Array, "R 3"]]:
    """World normal and geom-frame position of each hit point.

    Evaluated only for the geom each ray hit: one pass over rays per type, each vector component
    its own ``(R,)`` array (see ``raycast._to_local`` for why).
    """
    g = jnp.clip(gid, 0)
    xmat = d.geom_xmat[g]  # (R, 3, 3)
    rel = point - d.geom_xpos[g]  # (R, 3)
    p = [sum(rel[:, i] * xmat[:, i, j] for i in range(3)) for j in range(3)]  # 3 x (R,) local
    size = [m.geom_size[g, k] for k in range(3)]  # 3 x (R,)
    aabb = m.geom_aabb[g]  # (R, 6)
    zero, one = jnp.zeros_like(p[0]), jnp.ones_like(p[0])

    radial = jnp.sqrt(p[0] ** 2 + p[1] ** 2)
    on_cap = jnp.abs(jnp.abs(p[2]) - size[1]) < jnp.abs(radial - size[0])
    by_type = {
        T.mjGEOM_PLANE: [zero, zero, one],
        T.mjGEOM_SPHERE: p,
        T.mjGEOM_CAPSULE: [p[0], p[1], p[2] - jnp.clip(p[2], -size[1], size[1])],
        T.mjGEOM_ELLIPSOID: [p[i] / jnp.maximum(size[i], 1e-9) ** 2 for i in range(3)],
        T.mjGEOM_CYLINDER: [
            jnp.where(on_cap, 0.0, p[0]),
            jnp.where(on_cap, 0.0, p[1]),
            jnp.where(on_cap, jnp.sign(p[2]), 0.0),
        ],
        T.mjGEOM_BOX: _box_normal(p, size),
        T.mjGEOM_MESH: _box_normal([p[i] - aabb[:, i] for i in range(3)], aabb[:, 3:].T),
    }
    gtype = jnp.asarray(m.geom_type)[g]  # (R,)
    local = [zero, zero, one]
    for geom_type, n in by_type.items():
        local = [jnp.where(gtype == int(geom_type), n[i], local[i]) for i in range(3)]
    world = jnp.stack([sum(xmat[:, i, j] * local[j] for j in range(3)) for i in range(3)], -1)
    return _unit(world), jnp.stack(p, axis=-1)  # (R, 3), (R, 3)


def render(m: mjx.Model, d: mjx.Data, cam_id: int, cfg: CameraConfig) -> Frame:
    """Image of camera ``cam_id`` (a Python int; see ``camera_id``) for one ``mjx.Data``.

    Needs the kinematics of ``d`` (``geom_xpos``, ``geom_xmat``, ``cam_xpos``, ``cam_xmat``),
    which ``mjx.step`` and ``mjx.forward`` leave current. ``vmap`` over ``d`` for a batch.
    """
    _check_camera(m, cam_id)
    body = int(m.cam_bodyid[cam_id])
    exclude = body if cfg.exclude_camera_body and body != 0 else None
    ids = select_geoms(m, cfg.geom_groups, exclude)
    origin, dirs = pixel_rays(m, d, cam_id, cfg)  # (3,), (H, W, 3)
    dirs = dirs.reshape(-1, 3)  # (R, 3)
    dist, gid = cast_rays(m, d, ids, origin[None], dirs, cfg.near, cfg.far)  # (R,), (R,)
    hit = gid >= 0
    forward = -d.cam_xmat[cam_id][:, 2]  # (3,)
    depth = jnp.where(hit, dist * (dirs @ forward), cfg.far)  # (R,)

    point = origin + dist[:, None] * dirs  # (R, 3)
    normal, local = _surface(m, d, gid, point)  # (R, 3), (R, 3)
    normal = jnp.where(((normal * dirs).sum(-1) > 0)[:, None], -normal, normal)
    to_light = -_unit(jnp.asarray(cfg.light_dir, jnp.float32))  # (3,)
    direct = jnp.maximum(normal @ to_light, 0.0)  # (R,)
    if cfg.shadows:
        lift = point + 1e-3 * normal  # leave the surface so the ray does not hit it again
        toward = jnp.broadcast_to(to_light, lift.shape)  # (R, 3)
        _, blocker = cast_rays(m, d, ids, lift, toward, 0.0, cfg.far)
        direct = direct * jnp.where(blocker >= 0, 1.0 - cfg.shadow_strength, 1.0)
    light = cfg.ambient + (1.0 - cfg.ambient) * direct  # (R,)

    base = geom_rgba(m)[jnp.clip(gid, 0), :3]  # (R, 3)
    if cfg.checker_size > 0:
        cell = jnp.floor(local[:, :2] / cfg.checker_size).sum(-1)  # (R,)
        plane = jnp.asarray(m.geom_type)[jnp.clip(gid, 0)] == int(T.mjGEOM_PLANE)  # (R,)
        dark = (jnp.mod(cell, 2.0) == 1.0) & plane
        base = base * jnp.where(dark, 1.0 - cfg.checker_contrast, 1.0)[:, None]
    background = jnp.asarray(cfg.background, jnp.float32)
    rgb = jnp.where(hit[:, None], jnp.clip(base * light[:, None], 0.0, 1.0), background)  # (R, 3)

    shape = (cfg.height, cfg.width)
    return Frame(rgb=rgb.reshape(*shape, 3), depth=depth.reshape(shape), geom_id=gid.reshape(shape))
