"""Standing postures, the squat and the half-kneel transition, planned as targets and solved by IK.

- *Stand posture* (height, pitch, waist_yaw): from the stand pose, a minimum-jerk ramp lowers the
  pelvis, pitches it forward and turns the waist, then holds; the feet stay flat where they are
  and the centre of mass stays over the stand pose's (the pelvis moves back as the torso leans).
- *Squat*: stand -> squat (pelvis lowered by ``depth`` leg lengths, pitched forward) -> stand,
  the same way.
- *Half-kneel* (kneeling on ``side``): the kneeling foot steps back, the other foot steps forward,
  then the pelvis lowers while the kneeling foot pivots on its toes and the knee comes down onto
  the floor (its sphere collider touching it); hold; then the same frames in reverse, back to the
  stand pose.
  The final layout is computed from the leg lengths: the kneeling thigh vertical, its shin and
  foot rotated rigidly about the knee until the toes touch the floor, the front shin vertical
  under a knee ``front_reach`` thigh lengths ahead of the hip; both steps are equally long.
  These clips feed AMP, which rewards style, so the transitions favour smoothness (minimum-jerk
  profiles, warm-started IK) over exact contact timing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexjax.wbc.motions.clip import MotionClip
from hexjax.wbc.motions.geometry import SIDES, RobotGeometry, min_jerk, rot_y
from hexjax.wbc.motions.ik import IKSolver, Target
from hexjax.wbc.motions.kinematics import build_clip


@dataclass(frozen=True)
class StandConfig:
    """The standing-posture library: a grid plus ``n_random`` postures drawn from the seed."""

    # pelvis height change, in leg lengths; the deepest is the box-convey squat (0.33 of the hip
    # height, 0.38 leg lengths on compact and g1)
    heights: tuple[float, ...] = (0.0, -0.13, -0.26, -0.39)
    pitches: tuple[float, ...] = (0.0, 0.25, 0.5)  # rad, pelvis pitched forward
    waist_yaws: tuple[float, ...] = (-0.5, 0.0, 0.5)  # rad, waist yaw (if the robot has one)
    n_random: int = 5  # extra postures drawn uniformly within the grid's ranges
    ramp: float = 1.0  # s from the stand pose to the posture
    hold: float = 0.6  # s held at the posture


@dataclass(frozen=True)
class SquatConfig:
    depth: float = 0.35  # pelvis lowered by this many leg lengths
    pitch: float = 0.35  # rad, pelvis pitched forward at the bottom
    hold: float = 0.5  # s at the start, bottom and end
    move: float = 1.6  # s down (and up)


@dataclass(frozen=True)
class KneelConfig:
    sides: tuple[str, ...] = ("left", "right")  # which knee goes down; one clip per side
    # Knee centre above the floor, in leg lengths, for a model whose knee has no floor collider;
    # with one (every built-in legged robot), the knee rests on it: its centre one radius up.
    knee_height: float = 0.07
    front_reach: float = 0.8  # front knee ahead of the hip, in thigh lengths
    step_drop: float = 0.06  # pelvis lowered while stepping, in leg lengths
    step_height: float = 0.06  # m, peak sole height of the two steps
    sway: float = 0.3  # pelvis shift towards the stance foot while stepping (of its offset)
    hold: float = 0.4  # s of stand at the start and the end
    step: float = 0.7  # s per step
    lower: float = 1.2  # s to go down (and up)
    hold_kneel: float = 1.0  # s held in the half-kneel


def _frames(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt)))


def _feet(geo: RobotGeometry, solver: IKSolver, pos=None) -> list[Target]:
    """Both soles flat, at ``pos`` (side -> (3,)) or where they stand."""
    cfg = solver.cfg
    return [
        Target(
            f"site:{geo.leg(s).foot_site}",
            geo.leg(s).foot_pos if pos is None else pos[s],
            geo.leg(s).foot_rot,
            cost=cfg.contact_cost,
            rot_cost=cfg.orientation_cost,
            checked=True,
        )
        for s in SIDES
    ]


def _posture_targets(geo, solver, height: float, pitch: float) -> list[Target]:
    pelvis = np.array([np.nan, np.nan, geo.pelvis_pos[2] + height])
    rot = rot_y(pitch) @ geo.pelvis_rot
    body = f"body:{geo.root_body}"
    cfg = solver.cfg
    return [*_feet(geo, solver), Target(body, pelvis, rot, cfg.pelvis_cost, cfg.pelvis_rot_cost)]


def _waist(geo: RobotGeometry, solver: IKSolver, yaw: float) -> np.ndarray:
    q = geo.stand_q.copy()
    if geo.waist_yaw is not None:
        q[solver.emb.mj_model.joint(geo.waist_yaw).qposadr[0]] += yaw
    return q


def _record(targets_per_frame: list[list[Target]]):
    """(names, (T, G, 3)) of the checked targets, NaN where a frame has no such target."""
    names: list[str] = []
    for targets in targets_per_frame:
        names += [t.frame for t in targets if t.checked and t.frame not in names]
    pos = np.full((len(targets_per_frame), len(names), 3), np.nan)
    for i, targets in enumerate(targets_per_frame):
        for t in targets:
            if t.checked:
                pos[i, names.index(t.frame)] = t.pos
    return tuple(names), pos


def stand_clip(solver: IKSolver, cfg: StandConfig, posture, meta: dict) -> MotionClip:
    """Stand pose -> posture (height in m, pitch, waist yaw) -> hold."""
    geo, emb = solver.geo, solver.emb
    height, pitch, yaw = posture
    ramp, n = _frames(cfg.ramp, emb.ctrl_dt), _frames(cfg.ramp + cfg.hold, emb.ctrl_dt)
    solver.reset()
    frames, qpos = [], []
    for t in range(n):
        s = float(min_jerk(t / ramp))
        targets = _posture_targets(geo, solver, s * height, s * pitch)
        qpos.append(solver.solve(targets, _waist(geo, solver, s * yaw), com_xy=geo.com[:2]))
        frames.append(targets)
    names, pos = _record(frames)
    return build_clip(
        emb,
        name=f"stand_h{height:+.3f}_p{pitch:+.2f}_y{yaw:+.2f}",
        kind="stand",
        qpos=np.stack(qpos),
        contact=np.ones((n, 2), bool),
        meta=meta,
        target_names=names,
        target_pos=pos,
        posture=posture,
    )


def squat_clip(solver: IKSolver, cfg: SquatConfig, meta: dict) -> MotionClip:
    """Stand -> squat -> stand, with holds at the start, bottom and end."""
    geo, emb = solver.geo, solver.emb
    hold, move = _frames(cfg.hold, emb.ctrl_dt), _frames(cfg.move, emb.ctrl_dt)
    s = np.concatenate([np.zeros(hold), min_jerk(np.arange(1, move + 1) / move), np.ones(hold)])
    s = np.concatenate([s, s[::-1][hold:]])  # back up, then the final hold
    solver.reset()
    frames, qpos = [], []
    for value in s:
        targets = _posture_targets(
            geo, solver, -value * cfg.depth * geo.leg_length, value * cfg.pitch
        )
        qpos.append(solver.solve(targets, com_xy=geo.com[:2]))
        frames.append(targets)
    names, pos = _record(frames)
    return build_clip(
        emb,
        name="squat",
        kind="squat",
        qpos=np.stack(qpos),
        contact=np.ones((len(s), 2), bool),
        meta=meta,
        target_names=names,
        target_pos=pos,
    )
