"""Trained whole-body controllers under a task env: the legs and balance of the hierarchy.

``TaskEnv(task, config, lower=WholeBodyController.from_checkpoints(...))`` replaces the
kinematic base (``hexjax.sim.tasks.locomotion``) with the real low level: every control step the
high-level action's lower-body command (mode, heading-frame velocity, torso height) and its arm
and waist targets become the controller's ``Command``; the controller's skill policy (stand, walk
or kneel, switched inside jit) returns targets for every actuator, and the hands and head keep
the high-level targets, which the controller never drives. Physics stays the task env's, so
pushes, latency, grasps and the camera work as with the kinematic base.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import mujoco
import numpy as np
from jaxtyping import Array, Float
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.sim.tasks.locomotion import LegCommand
from hexjax.wbc.controller import ControllerState, WholeBodyController
from hexjax.wbc.skills.command import Command, upper_joint_names


@dataclass(frozen=True, eq=False)
class ControllerLegs:
    """The adapter between a task env's ``TaskAction`` and a ``WholeBodyController``."""

    controller: WholeBodyController
    emb: Embodiment  # the task scene's embodiment (the robot plus props)

    def __post_init__(self):
        robot = self.controller.physics.embodiment
        if robot.name != self.emb.name:
            raise ConfigError(
                f"the controller was trained on {robot.name!r} but the task runs {self.emb.name!r}"
                "; load the skill checkpoints of that robot"
            )
        if robot.mj_model.nu != self.emb.mj_model.nu:
            raise ConfigError(
                f"controller model has {robot.mj_model.nu} actuators, the task scene "
                f"{self.emb.mj_model.nu}; a task scene must not add actuators"
            )
        _check_robot_first(robot.mj_model, self.emb.mj_model)
        set_ = object.__setattr__
        set_(self, "upper_act", self.emb.actuator_ids(upper_joint_names(self.emb)))
        direct = self.controller.physics.direct_names  # hands and head, the high level's
        set_(self, "direct_act", self.emb.actuator_ids(direct) if direct else np.zeros(0, int))

    def command(self, cmd: LegCommand, targets: Float[Array, " nu"]) -> Command:
        return Command(
            mode=cmd.mode, velocity=cmd.velocity, height=cmd.height, upper=targets[self.upper_act]
        )

    def init(self, key: jax.Array, cmd: LegCommand, targets: Float[Array, " nu"]):
        return self.controller.init(self.command(cmd, targets), key)

    def apply(
        self, state: ControllerState, d: mjx.Data, cmd: LegCommand, targets: Float[Array, " nu"]
    ) -> tuple[Float[Array, " nu"], ControllerState]:
        """Targets for every actuator: the controller's, with hands and head from ``targets``."""
        command = self.command(cmd, targets)
        direct = targets[self.direct_act]
        ctrl, state = self.controller.act(state, d, command, direct=direct)
        return ctrl.at[self.direct_act].set(direct), state


def _check_robot_first(robot: mujoco.MjModel, scene: mujoco.MjModel) -> None:
    """The controller's skill envs index the robot's own model; in the task scene every joint
    coordinate, body, site, sensor and actuator of the robot must sit where it does there (the
    props come after the robot)."""
    kinds = (
        ("joint", mujoco.mjtObj.mjOBJ_JOINT, robot.njnt),
        ("body", mujoco.mjtObj.mjOBJ_BODY, robot.nbody),
        ("site", mujoco.mjtObj.mjOBJ_SITE, robot.nsite),
        ("sensor", mujoco.mjtObj.mjOBJ_SENSOR, robot.nsensor),
        ("actuator", mujoco.mjtObj.mjOBJ_ACTUATOR, robot.nu),
    )
    for kind, obj, count in kinds:
        for i in range(count):
            name = mujoco.mj_id2name(robot, obj, i)
            j = mujoco.mj_name2id(scene, obj, name) if name else i  # unnamed: by index
            same = j == i
            if same and kind == "joint":
                same = (robot.jnt_qposadr[i], robot.jnt_dofadr[i]) == (
                    scene.jnt_qposadr[j],
                    scene.jnt_dofadr[j],
                )
            if same and kind == "sensor":
                same = robot.sensor_adr[i] == scene.sensor_adr[j]
            if not same:
                raise ConfigError(
                    f"the task scene moves the robot's {kind} {name!r} (index {i} in the robot, "
                    f"{j} in the scene); compose scenes with the robot first, props after"
                )


__all__ = ["ControllerLegs"]
