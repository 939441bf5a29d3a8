"""Canonical state packing: MJX data -> per-part arrays + masks, per-part actions -> controls.

All functions are pure JAX over the trailing axes, so the same call serves one env
(``qpos: (nq,)``) and a batch (``qpos: (B, nq)``) and works under ``jit``/``vmap``.

State of a joint part: joint positions then joint velocities. State of ``others``: projected
gravity (3) and gyro (3) of the IMU, then the planar base velocity in the base frame (3, wheeled
robots only), then tactile readings. Values are padded to ``MAX_PART_STATE_DIM``; ``mask`` marks
real entries and ``present`` marks parts the robot has. Absent parts are flagged, not just zeroed,
so that the policy can substitute its learned missing-part token.

Actions of a joint part are joint position targets (rad); actions of ``others`` are base velocity
commands of a wheeled robot. Padded to ``MAX_PART_ACTION_DIM``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float

from hexjax.embodiment.parts import (
    CANONICAL_PARTS,
    JOINT_PARTS,
    MAX_PART_ACTION_DIM,
    MAX_PART_STATE_DIM,
    NUM_PARTS,
    PART_INDEX,
)
from hexjax.embodiment.robot import Embodiment


@struct.dataclass
class PartState:
    values: Float[Array, "... P D"]
    mask: Bool[Array, "... P D"]
    present: Bool[Array, "... P"]


@dataclass(frozen=True, eq=False)
class PartLayout:
    """Static index tables of one embodiment (numpy, baked into the compiled graph)."""

    nq: int
    nv: int
    state_index: np.ndarray  # (P, D) int32 into the source vector [qpos, qvel, sensors]; -1 pad
    imu_site: int
    gyro: slice
    base_qpos: np.ndarray  # (3,) qpos addresses of base_x, base_y, base_yaw (wheeled) or empty
    base_dof: np.ndarray
    tactile: np.ndarray  # (K,) sensordata addresses of the touch sensors
    act_part: np.ndarray  # (nu,) canonical part feeding each actuator
    act_dim: np.ndarray  # (nu,) index within that part
    default_ctrl: np.ndarray  # (nu,)
    present: np.ndarray  # (P,) bool

    @property
    def n_sensor_values(self) -> int:
        return 6 + 3 * (self.base_qpos.size > 0) + self.tactile.size


@cache
def _layout_cached(emb: Embodiment) -> PartLayout:
    m = emb.mj_model
    nq, nv = m.nq, m.nv
    index = np.full((NUM_PARTS, MAX_PART_STATE_DIM), -1, dtype=np.int32)
    for part in JOINT_PARTS:
        joints = emb.parts[part]
        n = len(joints)
        index[PART_INDEX[part], :n] = emb.qpos_adr(joints)
        index[PART_INDEX[part], n : 2 * n] = nq + emb.dof_adr(joints)
    n_others = emb.state_dims["others"]
    index[PART_INDEX["others"], :n_others] = nq + nv + np.arange(n_others)

    tactile = np.array([emb.sensor_adr(t).start for t in emb.tactile], dtype=np.int32).reshape(-1)
    act_part = np.zeros(m.nu, dtype=np.int32)
    act_dim = np.zeros(m.nu, dtype=np.int32)
    for part in JOINT_PARTS:
        ids = emb.actuator_ids(emb.parts[part])
        act_part[ids] = PART_INDEX[part]
        act_dim[ids] = np.arange(len(ids))
    if emb.base_joints:
        ids = emb.actuator_ids(emb.base_joints)
        act_part[ids] = PART_INDEX["others"]
        act_dim[ids] = np.arange(len(ids))
    return PartLayout(
        nq=nq,
        nv=nv,
        state_index=index,
        imu_site=emb.site_id("imu"),
        gyro=emb.sensor_adr("imu_gyro"),
        base_qpos=emb.qpos_adr(emb.base_joints),
        base_dof=emb.dof_adr(emb.base_joints),
        tactile=tactile,
        act_part=act_part,
        act_dim=act_dim,
        default_ctrl=emb.default_ctrl.astype(np.float32),
        present=emb.present,
    )


def layout(emb: Embodiment) -> PartLayout:
    """The (cached) index tables of an embodiment."""
    return _layout_cached(emb)


def sensor_signals(
    lay: PartLayout,
    qpos: Float[Array, "... nq"],
    qvel: Float[Array, "... nv"],
    site_xmat: Float[Array, "... nsite 3 3"],
    sensordata: Float[Array, "... nsensordata"],
) -> Float[Array, "... S"]:
    """The `others` signals: IMU gravity and gyro, base velocity (wheeled), tactile."""
    rot = site_xmat[..., lay.imu_site, :, :]  # (..., 3, 3) IMU frame -> world
    gravity = -rot[..., 2, :]  # world -z expressed in the IMU frame: R^T (0, 0, -1)
    signals = [gravity, sensordata[..., lay.gyro]]
    if lay.base_qpos.size:
        yaw = qpos[..., lay.base_qpos[2]]
        vx, vy = qvel[..., lay.base_dof[0]], qvel[..., lay.base_dof[1]]
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        signals.append(
            jnp.stack([c * vx + s * vy, -s * vx + c * vy, qvel[..., lay.base_dof[2]]], -1)
        )
    if lay.tactile.size:
        signals.append(sensordata[..., lay.tactile])
    return jnp.concatenate(signals, axis=-1)


def read_state(
    lay: PartLayout,
    qpos: Float[Array, "... nq"],
    qvel: Float[Array, "... nv"],
    site_xmat: Float[Array, "... nsite 3 3"],
    sensordata: Float[Array, "... nsensordata"],
) -> PartState:
    """Pack one robot's physics state into the canonical per-part arrays.

    ``qpos`` and ``qvel`` may be longer than the robot's: a scene that composes the robot with
    props (the task scenes) appends the props' coordinates after the robot's own.
    """
    qpos, qvel = qpos[..., : lay.nq], qvel[..., : lay.nv]
    source = jnp.concatenate(
        [qpos, qvel, sensor_signals(lay, qpos, qvel, site_xmat, sensordata)], axis=-1
    )  # (..., nq + nv + S)
    index = jnp.asarray(lay.state_index)
    mask = index >= 0  # (P, D)
    values = jnp.where(mask, jnp.take(source, jnp.maximum(index, 0), axis=-1), 0.0)  # (..., P, D)
    batch = values.shape[:-2]
    return PartState(
        values=values,
        mask=jnp.broadcast_to(mask, (*batch, *mask.shape)),
        present=jnp.broadcast_to(jnp.asarray(lay.present), (*batch, NUM_PARTS)),
    )


def read_data(lay: PartLayout, data) -> PartState:
    """``read_state`` from an ``mjx.Data`` (or ``mujoco.MjData``), batched or not."""
    return read_state(
        lay,
        data.qpos,
        data.qvel,
        data.site_xmat.reshape(*data.qpos.shape[:-1], -1, 3, 3),
        data.sensordata,
    )


def action_mask(lay: PartLayout) -> np.ndarray:
    """(P, Da) bool: which padded action entries drive an actuator."""
    mask = np.zeros((NUM_PARTS, MAX_PART_ACTION_DIM), dtype=bool)
    mask[lay.act_part, lay.act_dim] = True
    return mask


def actions_to_ctrl(lay: PartLayout, actions: Float[Array, "... P Da"]) -> Float[Array, "... nu"]:
    """Per-part actions -> actuator controls (each actuator reads its own part entry)."""
    return actions[..., lay.act_part, lay.act_dim]


def ctrl_to_actions(lay: PartLayout, ctrl: Float[Array, "... nu"]) -> Float[Array, "... P Da"]:
    """Actuator controls -> per-part actions, zero where no actuator exists (see action_mask)."""
    shape = (*ctrl.shape[:-1], NUM_PARTS, MAX_PART_ACTION_DIM)
    return jnp.zeros(shape, ctrl.dtype).at[..., lay.act_part, lay.act_dim].set(ctrl)


__all__ = [
    "CANONICAL_PARTS",
    "PartLayout",
    "PartState",
    "action_mask",
    "actions_to_ctrl",
    "ctrl_to_actions",
    "layout",
    "read_data",
    "read_state",
]
