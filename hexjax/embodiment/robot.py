"""The ``Embodiment``: one robot, MJX-ready, described by its canonical body parts."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np

from hexjax.embodiment.parts import (
    CANONICAL_PARTS,
    JOINT_PARTS,
    MAX_PART_ACTION_DIM,
    MAX_PART_STATE_DIM,
)
from hexjax.errors import RobotModelError

# Sites every embodiment has; legged ones also have `left_foot` and `right_foot`.
REQUIRED_SITES = ("left_hand", "right_hand", "torso", "imu", "head_camera")
FOOT_SITES = ("left_foot", "right_foot")
IMU_SIGNALS = 6  # projected gravity (3) + gyro (3), in the `others` slot
BASE_SIGNALS = 3  # planar base velocity (vx, vy, yaw rate) of wheeled robots, in `others`


@dataclass(frozen=True, eq=False)
class Embodiment:
    """A robot as hexjax sees it. Holds names; ids are resolved from ``mj_model`` on demand.

    Attributes:
        name: registry name, e.g. ``"g1"``.
        source: ``"builtin"`` or the MJCF file the model was converted from.
        mj_model: the compiled MJX-ready model (feet-only contacts, PD actuators, stand keyframe).
        parts: canonical part -> ordered joint names; every canonical part is a key, an empty
            tuple marks an absent part (``others`` never has joints).
        base_joints: planar base joints of a wheeled robot (their velocities go to ``others``).
        sites: role -> site name (hands, feet, torso, imu, head_camera).
        tactile: touch sensor names (read into ``others``).
        camera: the head camera's name.
        sim_dt / ctrl_dt: physics and control periods in seconds.
    """

    name: str
    source: str
    description: str
    mj_model: mujoco.MjModel
    parts: Mapping[str, tuple[str, ...]]
    sites: Mapping[str, str]
    base_joints: tuple[str, ...] = ()
    tactile: tuple[str, ...] = ()
    camera: str = "head_camera"
    ctrl_dt: float = 0.02

    def __post_init__(self):
        parts = {p: tuple(self.parts.get(p, ())) for p in CANONICAL_PARTS}
        unknown = set(self.parts) - set(CANONICAL_PARTS)
        if unknown:
            raise RobotModelError(
                f"{self.name}: unknown parts {sorted(unknown)}; "
                f"canonical parts are {CANONICAL_PARTS}"
            )
        object.__setattr__(self, "parts", parts)
        self._validate()

    # --- derived facts -------------------------------------------------------------------------
    @property
    def sim_dt(self) -> float:
        return float(self.mj_model.opt.timestep)

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))

    @property
    def legged(self) -> bool:
        return bool(self.parts["left_leg"]) and bool(self.parts["right_leg"])

    @property
    def floating_base(self) -> bool:
        return self.mj_model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE

    @cached_property
    def state_dims(self) -> dict[str, int]:
        """Per canonical part: state values (joint positions + velocities; sensors in others)."""
        dims = {p: 2 * len(self.parts[p]) for p in JOINT_PARTS}
        dims["others"] = IMU_SIGNALS + BASE_SIGNALS * bool(self.base_joints) + len(self.tactile)
        return dims

    @cached_property
    def action_dims(self) -> dict[str, int]:
        """Per canonical part: actions (joint position targets; base velocity in others)."""
        dims = {p: len(self.parts[p]) for p in JOINT_PARTS}
        dims["others"] = len(self.base_joints)
        return dims

    @cached_property
    def present(self) -> np.ndarray:
        """(P,) bool: which canonical parts this robot has."""
        return np.array([self.state_dims[p] > 0 for p in CANONICAL_PARTS])

    @cached_property
    def default_qpos(self) -> np.ndarray:
        return self.mj_model.key("stand").qpos.copy()

    @cached_property
    def default_ctrl(self) -> np.ndarray:
        return self.mj_model.key("stand").ctrl.copy()

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j for p in JOINT_PARTS for j in self.parts[p])

    def id(self, kind: mujoco.mjtObj, name: str) -> int:
        """Id of a named object, with an error that lists what exists."""
        i = mujoco.mj_name2id(self.mj_model, kind, name)
        if i < 0:
            raise RobotModelError(f"{self.name}: no {kind.name[6:].lower()} named {name!r}")
        return i

    def site_id(self, role: str) -> int:
        if role not in self.sites:
            raise RobotModelError(f"{self.name}: no site role {role!r}; has {sorted(self.sites)}")
        return self.id(mujoco.mjtObj.mjOBJ_SITE, self.sites[role])

    def qpos_adr(self, joints) -> np.ndarray:
        m = self.mj_model
        return np.array(
            [m.jnt_qposadr[self.id(mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints], dtype=np.int32
        )

    def dof_adr(self, joints) -> np.ndarray:
        m = self.mj_model
        return np.array(
            [m.jnt_dofadr[self.id(mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints], dtype=np.int32
        )

    def actuator_ids(self, joints) -> np.ndarray:
        """Actuator driving each joint (actuators are named as their joints)."""
        return np.array([self.id(mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in joints], dtype=np.int32)

    def sensor_adr(self, name: str) -> slice:
        sid = self.id(mujoco.mjtObj.mjOBJ_SENSOR, name)
        adr, dim = self.mj_model.sensor_adr[sid], self.mj_model.sensor_dim[sid]
        return slice(int(adr), int(adr + dim))

    # --- validation ----------------------------------------------------------------------------
    def _validate(self) -> None:
        m = self.mj_model
        for role in REQUIRED_SITES + (FOOT_SITES if self.legged else ()):
            if role not in self.sites:
                raise RobotModelError(f"{self.name}: missing site role {role!r}")
            self.id(mujoco.mjtObj.mjOBJ_SITE, self.sites[role])
        self.id(mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "stand") < 0:
            raise RobotModelError(f"{self.name}: the model needs a keyframe named 'stand'")
        for joint in self.joint_names + self.base_joints:
            self.id(mujoco.mjtObj.mjOBJ_ACTUATOR, joint)
        for name in ("imu_gyro", *self.tactile):
            self.id(mujoco.mjtObj.mjOBJ_SENSOR, name)
        for part in CANONICAL_PARTS:
            if self.state_dims[part] > MAX_PART_STATE_DIM:
                raise RobotModelError(
                    f"{self.name}: part {part} needs {self.state_dims[part]} state values, more "
                    f"than MAX_PART_STATE_DIM={MAX_PART_STATE_DIM} in hexjax/embodiment/parts.py"
                )
            if self.action_dims[part] > MAX_PART_ACTION_DIM:
                raise RobotModelError(
                    f"{self.name}: part {part} needs {self.action_dims[part]} actions, more "
                    f"than MAX_PART_ACTION_DIM={MAX_PART_ACTION_DIM} in hexjax/embodiment/parts.py"
                )
        if self.n_substeps < 1 or abs(self.n_substeps * self.sim_dt - self.ctrl_dt) > 1e-9:
            raise RobotModelError(
                f"{self.name}: ctrl_dt={self.ctrl_dt} must be a multiple of sim_dt={self.sim_dt}"
            )
