"""From solved configurations to a ``MotionClip``: velocities, site positions, centre of mass.

Velocities are central finite differences of the positions (one-sided at the ends of a
non-cyclic clip; across the wrap for a cyclic one) through ``mujoco.mj_differentiatePos``, so the
free joint's angular velocity is in the pelvis frame and its linear velocity in the world frame,
exactly as MuJoCo's ``qvel``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.wbc.motions.clip import KINDS, SITE_ROLES, MotionClip
from hexjax.wbc.motions.geometry import measure
from hexjax.wbc.motions.ik import frame_position


def shift_root(emb: Embodiment, qpos: np.ndarray, delta, inverse: bool = False) -> np.ndarray:
    """``qpos`` with its root moved by the planar motion ``delta`` = (dx, dy, dyaw) (or undone)."""
    geo = measure(emb)
    a = geo.root_qpos
    dx, dy, dyaw = delta
    q = qpos.copy()
    turn = np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), -dyaw if inverse else dyaw)
    c, s = np.cos(dyaw), np.sin(dyaw)
    rot = np.array([[c, -s], [s, c]])
    if inverse:
        q[a : a + 2] = rot.T @ (qpos[a : a + 2] - (dx, dy))
    else:
        q[a : a + 2] = rot @ qpos[a : a + 2] + (dx, dy)
    mujoco.mju_mulQuat(q[a + 3 : a + 7], turn, qpos[a + 3 : a + 7])
    return q


def finite_difference(
    emb: Embodiment, qpos: np.ndarray, dt: float, cyclic: bool, root_delta
) -> np.ndarray:
    """(T, nv) central-difference velocities of ``qpos`` (T, nq), quaternion-aware."""
    m = emb.mj_model
    if cyclic:
        before = np.concatenate([shift_root(emb, qpos[-1], root_delta, inverse=True)[None], qpos])
        after = np.concatenate([qpos, shift_root(emb, qpos[0], root_delta)[None]])
        prev, nxt, span = before[:-1], after[1:], np.full(len(qpos), 2.0)
    else:
        prev = np.concatenate([qpos[:1], qpos[:-1]])
        nxt = np.concatenate([qpos[1:], qpos[-1:]])
        span = np.full(len(qpos), 2.0)
        span[0] = span[-1] = 1.0
    qvel = np.zeros((len(qpos), m.nv))
    for t in range(len(qpos)):
        mujoco.mj_differentiatePos(m, qvel[t], span[t] * dt, prev[t], nxt[t])
    return qvel


def forward(emb: Embodiment, qpos: np.ndarray, frames=()) -> tuple[np.ndarray, ...]:
    """Site positions (T, S, 3) of SITE_ROLES, CoM (T, 3) and positions (T, G, 3) of ``frames``."""
    m = emb.mj_model
    d = mujoco.MjData(m)
    sites = [emb.site_id(role) for role in SITE_ROLES]
    root = m.body(measure(emb).root_body).id
    site_pos = np.zeros((len(qpos), len(sites), 3))
    com = np.zeros((len(qpos), 3))
    frame_pos = np.zeros((len(qpos), len(frames), 3))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        site_pos[t] = d.site_xpos[sites]
        com[t] = d.subtree_com[root]
        for g, frame in enumerate(frames):
            frame_pos[t, g] = frame_position(m, d, frame)
    return site_pos, com, frame_pos


def build_clip(
    emb: Embodiment,
    name: str,
    kind: str,
    qpos: np.ndarray,
    contact: np.ndarray,
    meta: dict,
    target_names: tuple[str, ...] = (),
    target_pos: np.ndarray | None = None,
    cyclic: bool = False,
    command=(0.0, 0.0, 0.0),
    posture=(0.0, 0.0, 0.0),
    root_delta=(0.0, 0.0, 0.0),
) -> MotionClip:
    """A clip from solved configurations: velocities, sites and CoM are derived here."""
    if kind not in KINDS:
        raise ConfigError(f"unknown motion kind {kind!r}; valid kinds are {KINDS}")
    n = len(qpos)
    site_pos, com, _ = forward(emb, qpos)
    return MotionClip(
        name=name,
        robot=emb.name,
        kind=kind,
        dt=emb.ctrl_dt,
        qpos=qpos,
        qvel=finite_difference(emb, qpos, emb.ctrl_dt, cyclic, root_delta),
        site_pos=site_pos,
        site_names=tuple(emb.sites[role] for role in SITE_ROLES),
        com=com,
        phase=np.arange(n) / n,
        cyclic=cyclic,
        command=np.asarray(command, float),
        contact=np.asarray(contact, bool),
        meta=meta,
        root_delta=np.asarray(root_delta, float),
        posture=np.asarray(posture, float),
        target_names=target_names,
        target_pos=np.zeros((n, 0, 3)) if target_pos is None else target_pos,
    )
