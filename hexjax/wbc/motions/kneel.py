"""The half-kneel transition (stand -> half-kneel -> hold -> stand); see ``postures``' docstring."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexjax.errors import ConfigError
from hexjax.wbc.motions.clip import MotionClip
from hexjax.wbc.motions.geometry import SIDES, RobotGeometry, min_jerk
from hexjax.wbc.motions.ik import IKSolver, Target, frame_position
from hexjax.wbc.motions.kinematics import build_clip
from hexjax.wbc.motions.postures import KneelConfig, _frames, _record


@dataclass(frozen=True, eq=False)
class KneelLayout:
    """Where things end up in the half-kneel (world frame of the stand pose)."""

    kneel: str  # side whose knee goes down
    front: str
    pelvis: np.ndarray  # (3,)
    knee: np.ndarray  # (3,) kneeling knee centre
    toe: np.ndarray  # (3,) kneeling toes' midpoint, on the floor
    back_foot: np.ndarray  # (3,) kneeling sole centre after its step back (still flat)
    front_foot: np.ndarray  # (3,) front sole centre


def kneel_layout(geo: RobotGeometry, cfg: KneelConfig, side: str) -> KneelLayout:
    if side not in SIDES:
        raise ConfigError(f"kneel side {side!r}: valid sides are {SIDES}")
    front = SIDES[1 - SIDES.index(side)]
    kl, fl = geo.leg(side), geo.leg(front)
    # The knee comes down until its floor collider touches (a model without one: knee_height).
    knee_z = kl.knee_radius if kl.knee_radius is not None else cfg.knee_height * geo.leg_length
    # Shin + foot rotate rigidly about the knee (sagittal plane) until the toes touch the floor.
    w = (kl.toe_pos - kl.knee_pos)[[0, 2]]
    wz = kl.sole_radius - knee_z
    wx = -np.sqrt(max(w @ w - wz**2, 0.0))  # toes behind the knee
    hip_z = knee_z + 0.97 * kl.thigh  # kneeling thigh (nearly) vertical
    pelvis_z = hip_z + geo.pelvis_pos[2] - kl.hip_pos[2]
    # Front shin vertical: its knee ``front_reach`` of the thigh's horizontal span ahead.
    dz = fl.ankle_pos[2] + fl.shin - hip_z
    ahead = cfg.front_reach * np.sqrt(max(fl.thigh**2 - dz**2, 0.0))
    # Positions relative to the final toe x; choose it so both steps are equally long.
    knee_x = -wx  # knee relative to the toe
    pelvis_x = knee_x - (kl.hip_pos[0] - geo.pelvis_pos[0])
    front_x = pelvis_x + (fl.hip_pos[0] - geo.pelvis_pos[0]) + ahead
    front_x += fl.foot_pos[0] - fl.ankle_pos[0]
    toe_x = (kl.toe_pos[0] + fl.foot_pos[0] - front_x) / 2
    back_foot = kl.foot_pos + np.array([toe_x - kl.toe_pos[0], 0.0, 0.0])
    return KneelLayout(
        kneel=side,
        front=front,
        pelvis=np.array([toe_x + pelvis_x, 0.0, pelvis_z]),
        knee=np.array([toe_x + knee_x, kl.knee_pos[1], knee_z]),
        toe=np.array([toe_x, kl.toe_pos[1], kl.sole_radius]),
        back_foot=back_foot,
        front_foot=np.array([toe_x + front_x, fl.foot_pos[1], fl.foot_pos[2]]),
    )


def _foot(geo, solver, side, pos, weight=1.0) -> Target:
    leg, cfg = geo.leg(side), solver.cfg
    return Target(
        f"site:{leg.foot_site}",
        pos,
        leg.foot_rot,
        cfg.contact_cost,
        cfg.orientation_cost * weight,
        checked=True,
    )


def _pelvis(geo, solver, pos, cost=None) -> Target:
    cfg = solver.cfg
    body = f"body:{geo.root_body}"
    return Target(body, pos, geo.pelvis_rot, cost or cfg.pelvis_cost, cfg.pelvis_rot_cost)


def _step(geo, solver, cfg, n, swing, stance, start, end, pelvis_from, pelvis_to):
    """Targets of one step: ``swing`` foot ``start`` -> ``end``, pelvis swaying over ``stance``."""
    frames = []
    for t in range(n):
        s = (t + 1) / n
        foot = start + min_jerk(s) * (end - start)
        foot[2] += cfg.step_height * 64.0 * s**3 * (1.0 - s) ** 3
        pelvis = pelvis_from + min_jerk(s) * (pelvis_to - pelvis_from)
        pelvis[1] += cfg.sway * (stance[1] - pelvis[1]) * np.sin(np.pi * s)
        flat = 1.0 - 0.95 * np.sin(np.pi * s) ** 2
        frames.append(
            [
                _foot(geo, solver, swing, foot, flat),
                _foot(geo, solver, SIDES[1 - SIDES.index(swing)], stance),
                _pelvis(geo, solver, pelvis),
            ]
        )
    return frames


def kneel_clip(solver: IKSolver, cfg: KneelConfig, side: str, meta: dict) -> MotionClip:
    """Stand -> half-kneel on ``side`` -> hold -> back to the stand pose (reversed frames)."""
    geo, emb = solver.geo, solver.emb
    dt = emb.ctrl_dt
    lay = kneel_layout(geo, cfg, side)
    kl, fl = geo.leg(lay.kneel), geo.leg(lay.front)
    pelvis0 = geo.pelvis_pos.copy()
    step_z = pelvis0[2] - cfg.step_drop * geo.leg_length
    mid1 = np.array([(lay.back_foot[0] + fl.foot_pos[0]) / 2, 0.0, step_z])
    mid2 = np.array([(lay.back_foot[0] + lay.front_foot[0]) / 2, 0.0, step_z])
    n_step = _frames(cfg.step, dt)
    stand = [_foot(geo, solver, s, geo.leg(s).foot_pos) for s in SIDES]
    frames = [stand + [_pelvis(geo, solver, pelvis0)]]
    frames += _step(
        geo, solver, cfg, n_step, lay.kneel, fl.foot_pos, kl.foot_pos, lay.back_foot, pelvis0, mid1
    )
    frames += _step(
        geo, solver, cfg, n_step, lay.front, lay.back_foot, fl.foot_pos, lay.front_foot, mid1, mid2
    )
    contact = [(True, True)] + [(lay.kneel != "left", lay.kneel != "right")] * n_step
    contact += [(lay.front != "left", lay.front != "right")] * n_step
    solver.reset()
    qpos = [solver.solve(targets) for targets in frames]
    # Lowering: toes pinned where they landed, knee and pelvis along minimum-jerk paths.
    m, d = emb.mj_model, solver.configuration.data
    toes = {g: frame_position(m, d, f"geom:{g}").copy() for g in kl.toe_geoms}
    knee0 = frame_position(m, d, f"body:{kl.knee_body}").copy()
    n_lower = _frames(cfg.lower, dt)
    for t in range(n_lower):
        s = min_jerk((t + 1) / n_lower)
        targets = [_foot(geo, solver, lay.front, lay.front_foot)]
        targets += [
            Target(f"geom:{g}", p, cost=solver.cfg.contact_cost, checked=True)
            for g, p in toes.items()
        ]
        knee = knee0 + s * (lay.knee - knee0)
        targets.append(Target(f"body:{kl.knee_body}", knee, cost=solver.cfg.knee_cost))
        targets.append(_pelvis(geo, solver, mid2 + s * (lay.pelvis - mid2), solver.cfg.pelvis_cost))
        frames.append(targets)
        qpos.append(solver.solve(targets))
    contact += [(True, True)] * n_lower
    down = len(qpos)
    n_hold = _frames(cfg.hold_kneel, dt)
    qpos += [qpos[-1]] * n_hold
    frames += [frames[-1]] * n_hold
    contact += [(True, True)] * n_hold
    # Back up: the same frames in reverse, then the stand hold.
    qpos += qpos[down - 1 :: -1]
    frames += frames[down - 1 :: -1]
    contact += contact[down - 1 :: -1]
    n_hold0 = _frames(cfg.hold, dt)
    qpos = [qpos[0]] * (n_hold0 - 1) + qpos + [qpos[0]] * (n_hold0 - 1)
    frames = [frames[0]] * (n_hold0 - 1) + frames + [frames[0]] * (n_hold0 - 1)
    contact = [contact[0]] * (n_hold0 - 1) + contact + [contact[0]] * (n_hold0 - 1)
    names, pos = _record(frames)
    return build_clip(
        emb,
        name=f"kneel_{lay.kneel}",
        kind="kneel",
        qpos=np.stack(qpos),
        contact=np.array(contact, bool),
        meta={**meta, "kneel_side": lay.kneel, "knee_body": kl.knee_body},
        target_names=names,
        target_pos=pos,
    )
