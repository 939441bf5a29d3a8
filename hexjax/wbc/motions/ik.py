"""Per-frame whole-body inverse kinematics with mink, warm-started along a motion.

Every frame of a reference motion is a set of ``Target``s (feet, pelvis, knees, toes: named
frames of the model) plus a posture that holds the joints no target decides (arms, head, waist).
``IKSolver.solve`` iterates mink's differential IK QP from the previous frame's solution until
the step is negligible, under the joint limits (``mink.ConfigurationLimit``).

Positions use ``WorldPointTask``, whose cost is per *world* axis (mink's ``FrameTask`` weighs the
frame's local axes, which is wrong for "this toe at floor height" on a pitched foot); orientations
use ``FrameTask`` with a zero position cost. Its error is the body twist
``log(T_frame^-1 T_target)``, so an orientation cost given per axis weighs rotations about the
*frame's own* x, y, z axes (a foot site's x is its forward axis: a zero there frees its roll).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import qpsolvers

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.wbc.motions.geometry import RobotGeometry, measure


@dataclass(frozen=True)
class IKConfig:
    """Costs and stopping rule of the per-frame IK (costs are relative weights, unitless)."""

    solver: str = "daqp"  # a qpsolvers backend; daqp ships with mink
    damping: float = 1e-4  # Levenberg-Marquardt damping on every dof
    max_iters: int = 30  # per frame, warm-started from the previous frame
    first_iters: int = 300  # for a motion's first frame, started from the stand pose
    step_tol: float = 1e-5  # stop when the largest joint step is below this (rad or m)
    contact_cost: float = 20.0  # feet, toes: these must be met (checked to < 1 cm)
    orientation_cost: float = 20.0  # feet flat on the floor
    pelvis_rot_cost: float = 2.0  # pelvis upright and heading (yields to flat feet)
    pelvis_cost: float = 2.0  # pelvis position: the plan, met where the legs allow
    com_cost: float = 5.0  # whole-body centre of mass over the support (postures)
    knee_cost: float = 5.0  # the kneeling knee's path
    upper_posture_cost: float = 1.0  # arms, waist, head, hands held at their posture
    leg_posture_cost: float = 0.02  # weak pull of the legs towards the posture (picks a branch)
    limit_margin: float = 1e-3  # rad kept from each joint limit

    def __post_init__(self):
        if self.solver not in qpsolvers.available_solvers:
            raise ConfigError(
                f"QP solver {self.solver!r} is not installed; available: "
                f"{qpsolvers.available_solvers} (pip install daqp)"
            )


@dataclass(frozen=True, eq=False)
class Target:
    """A world-frame target for one named frame (``"site:left_foot"``, ``"body:pelvis"``).

    ``pos`` entries that are NaN are free (no cost on that world axis); ``rot`` None leaves the
    orientation free. ``rot_cost`` is one weight or one per local axis of the frame (see the module
    docstring). ``checked`` targets are recorded in the clip and must be met to < 1 cm.
    """

    frame: str
    pos: np.ndarray | None = None  # (3,)
    rot: np.ndarray | None = None  # (3, 3)
    cost: float = 1.0
    rot_cost: float | np.ndarray = 1.0  # scalar or (3,) about the frame's local axes
    checked: bool = False


class WorldPointTask(mink.Task):
    """Drive a frame's origin to a world position with a per-world-axis cost (3-dim error)."""

    k = 3

    def __init__(self, frame_type: str, frame_name: str):
        super().__init__(cost=np.zeros(3), gain=1.0, lm_damping=0.0)
        self.frame_type, self.frame_name = frame_type, frame_name
        self.target = np.zeros(3)

    def set(self, pos: np.ndarray, cost: float) -> None:
        free = np.isnan(pos)
        self.target = np.where(free, 0.0, pos)
        self.cost = np.where(free, 0.0, cost)

    def _id(self, configuration: mink.Configuration) -> int:
        return configuration._resolve_frame_id(self.frame_name, self.frame_type)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        pos = getattr(configuration.data, mink.FRAME_TO_POS_ATTR[self.frame_type])
        return pos[self._id(configuration)] - self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        jacp = np.zeros((3, configuration.nv))
        jac_func = mink.FRAME_TO_JAC_FUNC[self.frame_type]
        jac_func(configuration.model, configuration.data, jacp, None, self._id(configuration))
        return jacp


def frame_position(model: mujoco.MjModel, data: mujoco.MjData, frame: str) -> np.ndarray:
    """World position of ``"site:name"``, ``"body:name"`` or ``"geom:name"`` (after kinematics)."""
    kind, name = frame.split(":", 1)
    if kind == "site":
        return data.site(name).xpos
    if kind == "body":
        return data.body(name).xpos
    if kind == "geom":
        return data.geom(name).xpos
    raise ConfigError(f"frame {frame!r}: the kind must be site, body or geom")


class IKSolver:
    """mink IK for one robot, keeping its configuration between frames (the warm start)."""

    def __init__(self, emb: Embodiment, cfg: IKConfig):
        self.emb, self.cfg = emb, cfg
        self.geo: RobotGeometry = measure(emb)
        model = emb.mj_model
        self.configuration = mink.Configuration(model, emb.default_qpos)
        limit = mink.ConfigurationLimit(model, min_distance_from_limits=cfg.limit_margin)
        for leg in self.geo.legs.values():  # keep the knees off their straight singularity
            adr = model.joint(leg.knee_joint).qposadr[0]
            limit.lower[adr] = max(limit.lower[adr], leg.knee_bound[0])
            limit.upper[adr] = min(limit.upper[adr], leg.knee_bound[1])
        self.limits = [limit]
        cost = np.full(model.nv, cfg.leg_posture_cost)
        cost[self.geo.upper_dofs] = cfg.upper_posture_cost
        self.posture = mink.PostureTask(model, cost=cost)
        self.com = mink.ComTask(cost=np.zeros(3))
        self._points: dict[str, WorldPointTask] = {}
        self._frames: dict[str, mink.FrameTask] = {}
        self._first = True

    def reset(self, q: np.ndarray | None = None) -> None:
        """Restart from ``q`` (default: the stand pose); the next solve gets ``first_iters``."""
        self.configuration.update(self.emb.default_qpos if q is None else q)
        self._first = True

    def _tasks(self, targets: Sequence[Target], posture: np.ndarray, com_xy) -> list:
        tasks: list = []
        for t in targets:
            kind, name = t.frame.split(":", 1)
            if t.pos is not None:
                if t.frame not in self._points:
                    self._points[t.frame] = WorldPointTask(kind, name)
                self._points[t.frame].set(np.asarray(t.pos, float), t.cost)
                tasks.append(self._points[t.frame])
            if t.rot is not None:
                if t.frame not in self._frames:
                    self._frames[t.frame] = mink.FrameTask(name, kind, 0.0, 1.0)
                task = self._frames[t.frame]
                task.set_orientation_cost(t.rot_cost)
                task.set_target(
                    mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(t.rot), np.zeros(3))
                )
                tasks.append(task)
        self.posture.set_target(posture)
        tasks.append(self.posture)
        if com_xy is not None:
            self.com.set_cost(np.array([self.cfg.com_cost, self.cfg.com_cost, 0.0]))
            self.com.set_target(np.array([com_xy[0], com_xy[1], 0.0]))
            tasks.append(self.com)
        return tasks

    def solve(
        self,
        targets: Sequence[Target],
        posture: np.ndarray | None = None,
        com_xy: np.ndarray | None = None,
    ) -> np.ndarray:
        """(nq,) the configuration that best meets ``targets``, from the previous solution.

        Args:
            targets: frame targets of this frame.
            posture: (nq,) joint targets for the posture task (default: the stand pose).
            com_xy: (2,) world x-y of the centre of mass, or None for no CoM task.
        """
        cfg = self.cfg
        posture = self.geo.stand_q if posture is None else posture
        tasks = self._tasks(targets, posture, com_xy)
        iters = cfg.first_iters if self._first else cfg.max_iters
        self._first = False
        for _ in range(iters):
            v = mink.solve_ik(
                self.configuration,
                tasks,
                1.0,
                cfg.solver,
                damping=cfg.damping,
                limits=self.limits,
            )
            self.configuration.integrate_inplace(v, 1.0)
            if np.max(np.abs(v)) < cfg.step_tol:
                break
        return self.configuration.q.copy()
