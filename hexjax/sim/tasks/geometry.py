"""Small pose helpers in JAX: quaternions are (w, x, y, z) as in MuJoCo, over trailing axes."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def quat_mul(a: Float[Array, "... 4"], b: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: Float[Array, "... 4"], v: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    vq = jnp.concatenate([jnp.zeros_like(v[..., :1]), v], -1)
    return quat_mul(quat_mul(q, vq), quat_conj(q))[..., 1:]


def yaw_quat(yaw: Float[Array, "..."]) -> Float[Array, "... 4"]:
    half = 0.5 * yaw
    zero = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], -1)


def quat_yaw(q: Float[Array, "... 4"]) -> Float[Array, "..."]:
    """Heading of an orientation: the yaw of its x axis projected on the floor."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def relative_pose(frame_pos, frame_quat, pos, quat):
    """Pose (pos, quat) expressed in the frame (frame_pos, frame_quat)."""
    inv = quat_conj(frame_quat)
    return quat_rotate(inv, pos - frame_pos), quat_mul(inv, quat)


def compose_pose(frame_pos, frame_quat, rel_pos, rel_quat):
    """World pose of a pose given relative to a frame (inverse of ``relative_pose``)."""
    return frame_pos + quat_rotate(frame_quat, rel_pos), quat_mul(frame_quat, rel_quat)


def wrap_angle(a: Float[Array, "..."]) -> Float[Array, "..."]:
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def clip_norm(v: Float[Array, "... n"], max_norm, eps: float = 1e-6) -> Float[Array, "... n"]:
    """``v`` scaled down to length ``max_norm`` where it is longer (``eps`` guards zero)."""
    return v * jnp.minimum(1.0, max_norm / (jnp.linalg.norm(v, axis=-1, keepdims=True) + eps))


def to_heading(yaw: Float[Array, "..."], v: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    """A world-frame planar vector expressed in the heading frame of ``yaw``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)


def from_heading(yaw: Float[Array, "..."], v: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)
