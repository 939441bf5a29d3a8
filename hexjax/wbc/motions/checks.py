"""Validation of a reference motion against its robot, recomputed from ``qpos`` alone.

- joint limits: every limited joint within its range (+ ``limit_tol``), unit root quaternions;
- floor: the lowest point of every floor-contact geom of the feet >= ``-floor_tol``;
- IK error: every checked target of the clip (``target_names`` / ``target_pos``; NaN axes free)
  met to within ``ik_tol``, by forward kinematics of ``qpos``;
- leg self-penetration: each leg is swept as capsules along its kinematic chain (hip -> knee ->
  ankle body origins -> sole centre) plus a foot capsule from heel to toe at sole height; the
  left and right capsules must not overlap. Capsule radii come from the robot's size
  (``leg_radius`` x leg length for the limbs, the sole's half width for the feet), so the test
  is model-independent and works on robots whose link geometry is meshes without collisions. It
  is conservative where links are slimmer than the capsules and blind to a single leg hitting
  itself (which the joint limits prevent);
- consistency: finite arrays, phase in [0, 1), ``qvel`` equal to the finite differences of
  ``qpos`` (so the velocities are those of the positions).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import DataError
from hexjax.wbc.motions.clip import MotionClip
from hexjax.wbc.motions.geometry import SIDES, measure
from hexjax.wbc.motions.kinematics import finite_difference, forward


@dataclass(frozen=True)
class CheckConfig:
    """Tolerances of ``check``."""

    limit_tol: float = 1e-6  # rad (or m) beyond a joint limit
    floor_tol: float = 1e-3  # m below the floor
    ik_tol: float = 0.01  # m between a checked target and where the IK put it
    leg_radius: float = 0.06  # limb capsule radius as a fraction of the leg length


@dataclass(frozen=True)
class CheckReport:
    """What ``check`` measured (worst values over the clip) and which checks failed."""

    clip: str
    joint_limit_excess: float  # rad beyond the worst limit (<= 0: inside)
    worst_joint: str
    min_foot_height: float  # m, lowest sole point
    max_ik_error: float  # m
    min_leg_clearance: float  # m between the two legs' capsules (< 0: they overlap)
    max_qvel_mismatch: float  # largest |qvel - finite difference of qpos|
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures

    def raise_if_failed(self) -> None:
        if self.failures:
            raise DataError(f"motion {self.clip!r} fails its checks: {'; '.join(self.failures)}")


def _segment_distance(p0, p1, q0, q1) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 (clamped closest points)."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c, d, e = u @ u, u @ v, v @ v, u @ w, v @ w
    den = a * c - b * b
    s = np.clip((b * e - c * d) / den, 0.0, 1.0) if den > 1e-12 else 0.0
    t = np.clip((b * s + e) / c, 0.0, 1.0) if c > 1e-12 else 0.0
    s = np.clip((b * t - d) / a, 0.0, 1.0) if a > 1e-12 else 0.0
    return float(np.linalg.norm(w + s * u - t * v))


def _leg_capsules(emb: Embodiment, d: mujoco.MjData, side: str, limb_radius: float) -> list:
    """(start, end, radius) capsules of one leg in the current kinematics."""
    leg = measure(emb).leg(side)
    points = [d.body(b).xpos.copy() for b in leg.chain_bodies]
    points.append(d.site(leg.foot_site).xpos.copy())
    caps = [(a, b, limb_radius) for a, b in zip(points[:-1], points[1:], strict=True)]
    soles = np.array([d.geom(g).xpos for g in leg.sole_geoms])  # (G, 3)
    axis = d.site(leg.foot_site).xmat.reshape(3, 3)[:, 0]
    along = (soles - soles.mean(axis=0)) @ axis
    centre = soles.mean(axis=0)
    heel, toe = centre + along.min() * axis, centre + along.max() * axis
    caps.append((heel, toe, leg.foot_half_width))
    return caps


def leg_clearance(emb: Embodiment, qpos: np.ndarray, leg_radius: float = 0.06) -> np.ndarray:
    """(T,) smallest gap between left and right leg capsules per frame (negative: overlap)."""
    m = emb.mj_model
    d = mujoco.MjData(m)
    radius = leg_radius * measure(emb).leg_length
    out = np.zeros(len(qpos))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        left, right = (_leg_capsules(emb, d, s, radius) for s in SIDES)
        out[t] = min(
            _segment_distance(a0, a1, b0, b1) - ra - rb
            for a0, a1, ra in left
            for b0, b1, rb in right
        )
    return out


def foot_heights(emb: Embodiment, qpos: np.ndarray) -> np.ndarray:
    """(T,) lowest point of the feet's floor-contact spheres per frame."""
    m = emb.mj_model
    d = mujoco.MjData(m)
    geo = measure(emb)
    geoms = [m.geom(g).id for s in SIDES for g in geo.leg(s).sole_geoms]
    out = np.zeros(len(qpos))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[t] = np.min(d.geom_xpos[geoms, 2] - m.geom_size[geoms, 0])
    return out


def _limit_excess(emb: Embodiment, qpos: np.ndarray) -> tuple[float, str]:
    m = emb.mj_model
    worst, name = -np.inf, ""
    for j in range(m.njnt):
        if not m.jnt_limited[j] or m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            continue
        q = qpos[:, m.jnt_qposadr[j]]
        lo, hi = m.jnt_range[j]
        excess = float(max(np.max(lo - q), np.max(q - hi)))
        if excess > worst:
            worst, name = excess, m.joint(j).name
    return worst, name


def check(clip: MotionClip, emb: Embodiment, cfg: CheckConfig = CheckConfig()) -> CheckReport:
    """Check a clip against its robot; ``report.ok`` is False if any check fails."""
    failures = []
    if clip.robot != emb.name:
        failures.append(f"made for robot {clip.robot!r}, checked against {emb.name!r}")
    if clip.qpos.shape[1:] != (emb.mj_model.nq,) or clip.qvel.shape[1:] != (emb.mj_model.nv,):
        raise DataError(
            f"motion {clip.name!r}: qpos/qvel shapes {clip.qpos.shape}/{clip.qvel.shape} do not "
            f"fit robot {emb.name!r} (nq={emb.mj_model.nq}, nv={emb.mj_model.nv}); regenerate it"
        )
    arrays = (clip.qpos, clip.qvel, clip.site_pos, clip.com, clip.phase)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        failures.append("non-finite values")
    if np.any(clip.phase < 0) or np.any(clip.phase >= 1):
        failures.append("phase outside [0, 1)")
    a = measure(emb).root_qpos
    if np.max(np.abs(np.linalg.norm(clip.qpos[:, a + 3 : a + 7], axis=1) - 1)) > 1e-6:
        failures.append("root quaternions are not unit")
    excess, joint = _limit_excess(emb, clip.qpos)
    if excess > cfg.limit_tol:
        failures.append(f"joint {joint} is {excess:.4f} beyond its limit")
    lowest = float(foot_heights(emb, clip.qpos).min())
    if lowest < -cfg.floor_tol:
        failures.append(f"a foot goes {-lowest * 1000:.1f} mm below the floor")
    ik_error = 0.0
    if clip.target_names:
        _, _, reached = forward(emb, clip.qpos, clip.target_names)
        diff = np.where(np.isnan(clip.target_pos), 0.0, reached - clip.target_pos)
        ik_error = float(np.max(np.linalg.norm(diff, axis=-1)))
        if ik_error > cfg.ik_tol:
            failures.append(f"IK error {ik_error * 100:.2f} cm > {cfg.ik_tol * 100:.2f} cm")
    clearance = float(leg_clearance(emb, clip.qpos, cfg.leg_radius).min())
    if clearance < 0:
        failures.append(f"the legs overlap by {-clearance * 1000:.1f} mm")
    fd = finite_difference(emb, clip.qpos, clip.dt, clip.cyclic, clip.root_delta)
    mismatch = float(np.max(np.abs(fd - clip.qvel)))
    if mismatch > 1e-6:
        failures.append(f"qvel differs from the finite differences of qpos by {mismatch:.2e}")
    return CheckReport(
        clip=clip.name,
        joint_limit_excess=excess,
        worst_joint=joint,
        min_foot_height=lowest,
        max_ik_error=ik_error,
        min_leg_clearance=clearance,
        max_qvel_mismatch=mismatch,
        failures=tuple(failures),
    )
