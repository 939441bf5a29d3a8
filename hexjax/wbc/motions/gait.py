"""Walking: a periodic gait planned from a command (vx, vy, yaw_rate), then solved by IK.

The plan, in the frame of the cycle's start (x forward, under the stand pelvis):

- A *base* moves at the commanded body-frame velocity: ``base(t) = exp(t * (vx, vy, w))`` on SE(2),
  so its mean velocity is the command exactly. Over one period it moves by ``root_delta``.
- Each foot stands still for ``(1 + double_support) / 2`` of the cycle and swings for the rest:
  the left foot swings first, the right half a cycle later, with two double-support phases.
- A foot is placed at its stand offset from the base pose at the *middle* of its stance, so the
  base passes over it halfway through (a symmetric, Raibert-style placement). Consecutive
  placements of one foot are one ``root_delta`` apart, which makes the cycle close on itself.
- A swing moves the foot horizontally along a minimum-jerk profile and lifts it by
  ``swing_height * 64 s^3 (1 - s)^3`` (peak at mid-swing; zero velocity and acceleration at lift
  off and touch down). The sole is held parallel to the floor near the ground; at mid-swing that
  target weighs only ``swing_flatness``, so that ankles with little roll range (or none) need not
  twist the whole leg to keep an airborne foot level.
- The pelvis follows the base with a lateral sway towards the stance foot (a cosine peaking at
  mid-swing), is lowered by ``pelvis_drop`` and, where long strides need it, by as much more as
  keeps every hip-ankle distance within ``max_extension`` of the leg length, for the whole clip.

Sole orientation targets weigh rotations about the foot's own axes
(``LegGeometry.orientation_weights``). A leg without an ankle roll joint (h1, tall; found from the
joint axes, not the robot's name) can roll its sole only by leaning the whole leg, and the legs
must lean whenever the feet's lateral distance differs from the hips' (sideways steps in double
support, wider placements, the pelvis sway), so on such a leg the roll about the sole's forward
axis is left free and the sole rolls with the leg (about 3 degrees walking forward, 9 at 0.3 m/s
sideways on tall). A rolled sole tips one edge down; ``_solve_frame`` raises that foot's target by
the dip and solves the frame again, so the foot rests on its low edge rather than in the floor
(a few mm). The raised targets are the clip's checked targets. Legs with an ankle roll keep all
three axes weighted and are never raised.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from hexjax.errors import ConfigError
from hexjax.wbc.motions.clip import MotionClip
from hexjax.wbc.motions.geometry import SIDES, RobotGeometry, min_jerk, rot_z
from hexjax.wbc.motions.ik import IKSolver, Target
from hexjax.wbc.motions.kinematics import build_clip


@dataclass(frozen=True)
class GaitConfig:
    """The walking gait and the command grid the walk library covers."""

    period: float = 0.8  # s per cycle (two steps); every walk clip has period / dt frames
    double_support: float = 0.2  # fraction of the cycle with both feet down (two equal phases)
    swing_height: float = 0.08  # m, peak sole height above the floor
    sway: float = 0.2  # lateral pelvis sway amplitude, as a fraction of the feet's half-distance
    pelvis_drop: float = 0.02  # pelvis lowered by this fraction of the leg length while walking
    max_extension: float = 0.97  # largest hip-ankle distance, as a fraction of the leg's reach
    widen: float = 0.4  # feet placed wider for sideways and turning steps (see _widening)
    swing_flatness: float = 0.05  # weight of keeping a swinging sole flat, at mid-swing
    vx: tuple[float, ...] = (-0.5, -0.25, 0.0, 0.5, 1.0)  # m/s forward
    vy: tuple[float, ...] = (-0.3, 0.0, 0.3)  # m/s to the left
    yaw_rate: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)  # rad/s counter-clockwise

    def __post_init__(self):
        if not 0.0 <= self.double_support < 1.0:
            raise ConfigError(f"double_support={self.double_support} must be in [0, 1)")
        if self.period <= 0 or self.swing_height <= 0:
            raise ConfigError("period and swing_height must be positive")
        if not (self.vx and self.vy and self.yaw_rate):
            raise ConfigError("the command grid needs at least one value of vx, vy and yaw_rate")

    def commands(self) -> np.ndarray:
        """(K, 3) every (vx, vy, yaw_rate) of the grid."""
        return np.array(list(itertools.product(self.vx, self.vy, self.yaw_rate)), float)

    @property
    def swing(self) -> float:
        """Fraction of the cycle each foot is in the air."""
        return (1.0 - self.double_support) / 2.0


def base_pose(command, t: np.ndarray) -> np.ndarray:
    """(..., 3) planar pose (x, y, yaw) after time ``t`` at a constant body-frame velocity."""
    vx, vy, w = command
    t = np.asarray(t, float)
    yaw = w * t
    if abs(w) < 1e-9:
        return np.stack([vx * t, vy * t, yaw], axis=-1)
    s, c = np.sin(yaw), np.cos(yaw)
    return np.stack([(vx * s + vy * (c - 1.0)) / w, (vx * (1.0 - c) + vy * s) / w, yaw], axis=-1)


def _place(base: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of a point at planar ``offset`` from a base pose."""
    return np.array([*(base[:2] + rot_z(base[2])[:2, :2] @ offset[:2]), base[2]])


@dataclass(frozen=True, eq=False)
class WalkPlan:
    """Planned targets of one gait cycle (T frames)."""

    command: np.ndarray  # (3,)
    phase: np.ndarray  # (T,)
    foot_pos: np.ndarray  # (T, 2, 3) left, right sole centres
    foot_rot: np.ndarray  # (T, 2, 3, 3)
    pelvis_pos: np.ndarray  # (T, 3)
    pelvis_rot: np.ndarray  # (T, 3, 3)
    contact: np.ndarray  # (T, 2) bool
    flat: np.ndarray  # (T, 2) weight of the sole-parallel-to-floor target (1 near the floor)
    root_delta: np.ndarray  # (3,) base motion over one cycle


def plan_walk(geo: RobotGeometry, cfg: GaitConfig, command, dt: float) -> WalkPlan:
    """Feet and pelvis targets of one gait cycle for ``command`` (see the module docstring)."""
    command = np.asarray(command, float)
    n = int(round(cfg.period / dt))
    phase = np.arange(n) / n
    swing = cfg.swing
    base = base_pose(command, phase * cfg.period)  # (T, 3)
    foot_pos, foot_rot = np.zeros((n, 2, 3)), np.zeros((n, 2, 3, 3))
    contact = np.ones((n, 2), bool)
    flat = np.ones((n, 2))
    for i, side in enumerate(SIDES):
        leg = geo.leg(side)
        lift = 0.5 * i  # phase at which this foot lifts off
        mid_stance = lift + (1.0 + swing) / 2.0  # phase of the middle of the following stance
        offset = leg.foot_pos - geo.pelvis_pos
        offset[1] += np.sign(offset[1]) * _widening(geo, cfg, command)
        land = _place(base_pose(command, mid_stance * cfg.period), offset)
        prev = _place(base_pose(command, (mid_stance - 1.0) * cfg.period), offset)
        for t, p in enumerate(phase):
            local = (p - lift) % 1.0  # time since lift-off, in cycles
            if local < swing:
                s = local / swing
                xy_yaw = prev + min_jerk(s) * (land - prev)  # swings start at lift >= 0
                height = cfg.swing_height * 64.0 * s**3 * (1.0 - s) ** 3
                contact[t, i] = False
                flat[t, i] = 1.0 - (1.0 - cfg.swing_flatness) * np.sin(np.pi * s) ** 2
            else:
                xy_yaw, height = (land if p >= lift + swing else prev), 0.0
            foot_pos[t, i] = (*xy_yaw[:2], leg.foot_pos[2] + height)
            foot_rot[t, i] = rot_z(xy_yaw[2]) @ leg.foot_rot
    half_width = np.mean([abs(geo.leg(s).foot_pos[1] - geo.pelvis_pos[1]) for s in SIDES])
    sway = -cfg.sway * half_width * np.cos(2 * np.pi * (phase - swing / 2))  # (T,)
    pelvis_pos = np.zeros((n, 3))
    pelvis_rot = np.zeros((n, 3, 3))
    for t in range(n):
        pelvis_pos[t] = (*_place(base[t], np.array([0.0, sway[t]]))[:2], 0.0)
        pelvis_rot[t] = rot_z(base[t, 2]) @ geo.pelvis_rot
    pelvis_pos[:, 2] = _walk_height(geo, cfg, foot_pos, foot_rot, pelvis_pos, pelvis_rot)
    return WalkPlan(
        command=command,
        phase=phase,
        foot_pos=foot_pos,
        foot_rot=foot_rot,
        pelvis_pos=pelvis_pos,
        pelvis_rot=pelvis_rot,
        contact=contact,
        flat=flat,
        root_delta=base_pose(command, cfg.period),
    )


def _widening(geo: RobotGeometry, cfg: GaitConfig, command) -> float:
    """How much wider than in the stand pose each foot is placed (m).

    With mid-stance placement the feet come ``|vy| P / 2`` closer than in the stand pose in one of
    the double supports, and a foot landing turned by ``|w| P / 2`` sweeps its toe or heel
    towards the other foot by about ``foot_length sin(|w| P / 2)``; ``widen`` of that is added.
    """
    length = geo.leg("left").foot_length
    lost = abs(command[1]) * cfg.period / 2 + length * np.sin(abs(command[2]) * cfg.period / 2)
    return cfg.widen * lost


def _walk_height(geo, cfg, foot_pos, foot_rot, pelvis_pos, pelvis_rot) -> np.ndarray:
    """Pelvis height: dropped by ``pelvis_drop`` and low enough for every hip-ankle reach."""
    height = geo.pelvis_pos[2] - cfg.pelvis_drop * geo.leg_length
    for i, side in enumerate(SIDES):
        leg = geo.leg(side)
        reach = cfg.max_extension * leg.reach
        hip_in_pelvis = geo.pelvis_rot.T @ (leg.hip_pos - geo.pelvis_pos)
        ankle = foot_pos[:, i] + np.einsum("tij,j->ti", foot_rot[:, i], leg.ankle_in_foot())
        hip = pelvis_pos + np.einsum("tij,j->ti", pelvis_rot, hip_in_pelvis)  # at pelvis z = 0
        horizontal2 = np.sum((ankle[:, :2] - hip[:, :2]) ** 2, axis=1)
        if np.any(horizontal2 >= reach**2):
            raise ConfigError(
                f"{geo.robot}: a planned step puts a foot {np.sqrt(horizontal2.max()):.2f} m from "
                f"its hip, beyond the leg's reach {reach:.2f} m; lower the command range or the "
                "gait period"
            )
        top = ankle[:, 2] + np.sqrt(reach**2 - horizontal2) - hip[:, 2]
        height = min(height, float(top.min()))
    return np.full(len(foot_pos), height)


def walk_targets(
    plan: WalkPlan, t: int, geo: RobotGeometry, solver: IKSolver, lift=(0.0, 0.0)
) -> list[Target]:
    """Frame ``t``'s targets: both soles (raised by ``lift``, m), then the pelvis."""
    cfg = solver.cfg
    targets = [
        Target(
            f"site:{geo.leg(side).foot_site}",
            plan.foot_pos[t, i] + np.array([0.0, 0.0, lift[i]]),
            plan.foot_rot[t, i],
            cost=cfg.contact_cost,
            rot_cost=cfg.orientation_cost * plan.flat[t, i] * geo.leg(side).orientation_weights(),
            checked=True,
        )
        for i, side in enumerate(SIDES)
    ]
    targets.append(
        Target(
            f"body:{geo.root_body}",
            plan.pelvis_pos[t],
            plan.pelvis_rot[t],
            cost=cfg.pelvis_cost,
            rot_cost=cfg.pelvis_rot_cost,
        )
    )
    return targets


FLOOR_PASSES = 4  # re-solves that may raise a rolled foot (each one nearly closes the dip)
FLOOR_SLACK = 1e-4  # m a rolled sole may stay below the floor (a tenth of the check's tolerance)


def _sole_dips(solver: IKSolver) -> np.ndarray:
    """(2,) how far each roll-free foot's lowest sole point is below the floor now (m, >= 0)."""
    m, d = solver.emb.mj_model, solver.configuration.data
    dips = np.zeros(2)
    for i, side in enumerate(SIDES):
        leg = solver.geo.leg(side)
        if leg.ankle_roll is None:
            ids = [m.geom(g).id for g in leg.sole_geoms]
            dips[i] = max(0.0, -float(np.min(d.geom_xpos[ids, 2] - m.geom_size[ids, 0])))
    return dips


def _solve_frame(
    solver: IKSolver, plan: WalkPlan, t: int, shift=None
) -> tuple[np.ndarray, np.ndarray]:
    """(nq,) and the (2, 3) sole targets met: a roll-free sole rolls about its forward axis and
    tips one edge down, so its target is raised by the dip and the frame solved again."""
    lift = np.zeros(2)
    for attempt in range(FLOOR_PASSES + 1):
        targets = walk_targets(plan, t, solver.geo, solver, lift)
        if shift is not None:
            targets = _shifted(targets, shift, inverse=True)
        q = solver.solve(targets)
        dips = _sole_dips(solver)
        if dips.max() < FLOOR_SLACK or attempt == FLOOR_PASSES:
            return q, np.stack([targets[i].pos for i in range(2)])
        lift += dips


def walk_clip(solver: IKSolver, cfg: GaitConfig, command, meta: dict) -> MotionClip:
    """One gait cycle for ``command``, solved frame by frame (a warm-up pass makes it cyclic)."""
    geo, emb = solver.geo, solver.emb
    plan = plan_walk(geo, cfg, command, emb.ctrl_dt)
    n = len(plan.phase)
    solver.reset()
    warmup = max(1, n // 4)  # solve the cycle's last quarter first, so frame 0 is warm-started
    for t in range(n - warmup, n):
        _solve_frame(solver, plan, t, shift=plan.root_delta)
    frames = [_solve_frame(solver, plan, t) for t in range(n)]
    qpos = np.stack([q for q, _ in frames])
    target_pos = np.stack([feet for _, feet in frames])  # (T, 2, 3) the plan, rolled feet raised
    names = tuple(f"site:{geo.leg(s).foot_site}" for s in SIDES)
    vx, vy, w = plan.command
    return build_clip(
        emb,
        name=f"walk_vx{vx:+.2f}_vy{vy:+.2f}_yaw{w:+.2f}",
        kind="walk",
        qpos=qpos,
        contact=plan.contact,
        meta=meta,
        target_names=names,
        target_pos=target_pos,
        cyclic=True,
        command=plan.command,
        root_delta=plan.root_delta,
    )


def _shifted(targets: list[Target], delta, inverse: bool) -> list[Target]:
    """Targets moved by the planar motion ``delta`` (undone when ``inverse``)."""
    dx, dy, dyaw = delta
    turn = rot_z(-dyaw if inverse else dyaw)
    out = []
    for t in targets:
        if inverse:
            pos = turn @ (t.pos - np.array([dx, dy, 0.0]))
        else:
            pos = turn @ t.pos + np.array([dx, dy, 0.0])
        out.append(Target(t.frame, pos, turn @ t.rot, t.cost, t.rot_cost, t.checked))
    return out
