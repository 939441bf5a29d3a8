"""The scene around a built-in robot: MJX-suited options, floor, light, foot pairs, `stand` key."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from hexjax.embodiment.builtin._parts import VISUAL_GROUP
from hexjax.errors import RobotModelError

SIM_DT = 0.002  # 500 Hz physics; CTRL_DT = 0.02 gives 10 physics steps per control step
FLOOR_RGBA = (0.46, 0.48, 0.50, 1.0)
# Rubber sole on a hard floor: sliding, torsional and rolling friction of the contact pairs.
FOOT_FRICTION = (0.8, 0.8, 0.005, 0.0001, 0.0001)


def new_scene(model_name: str) -> mujoco.MjSpec:
    """A spec holding the floor, a light and options chosen for MJX.

    implicitfast integrates the servo damping implicitly (stable at 500 Hz with stiff gains),
    the pyramidal cone and few solver iterations keep an MJX step cheap, and Euler damping is
    off because it is not needed by implicit integration and costs an extra factorisation.
    """
    spec = mujoco.MjSpec()
    spec.modelname = model_name
    spec.compiler.degree = False
    # Inertia comes from the visual geoms only; collision spheres (group 3) carry no mass.
    spec.compiler.inertiagrouprange = (0, VISUAL_GROUP)
    spec.option.timestep = SIM_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = 5
    spec.option.ls_iterations = 8
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    spec.add_material(name="floor", rgba=FLOOR_RGBA, reflectance=0.05)
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=(0.0, 0.0, 0.05),
        material="floor",
        rgba=FLOOR_RGBA,
        contype=0,
        conaffinity=0,
    )
    spec.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=(0.0, 0.0, 4.0),
        dir=(0.2, 0.3, -1.0),
        diffuse=(0.8, 0.8, 0.8),
        castshadow=False,
    )
    return spec


def add_floor_pairs(spec: mujoco.MjSpec, geoms: Sequence[str]) -> None:
    """Lets exactly these geoms touch the floor (everything else has contype = conaffinity = 0)."""
    for geom in geoms:
        spec.add_pair(
            name=f"{geom}_floor",
            geomname1=geom,
            geomname2="floor",
            condim=3,
            friction=FOOT_FRICTION,
        )


def add_stand_key(
    spec: mujoco.MjSpec,
    targets: Mapping[str, float],
    floating_base: str | None,
    sole_geoms: Sequence[str],
) -> None:
    """Adds the `stand` keyframe: `targets` as joint angles and as the servo setpoints.

    For a floating base, the base height is computed, not tuned: the robot is posed at z = 0, the
    lowest sole sphere is found, and the base is raised so that it touches z = 0.
    """
    model = spec.compile()
    data = mujoco.MjData(model)
    for joint, value in targets.items():
        lo, hi = model.joint(joint).range
        if not lo <= value <= hi:
            raise RobotModelError(
                f"stand target {value} of {joint!r} is outside its range [{lo}, {hi}]; "
                "fix the robot's stand pose"
            )
        data.qpos[model.joint(joint).qposadr[0]] = value
    if floating_base is not None:
        adr = model.joint(floating_base).qposadr[0]
        data.qpos[adr : adr + 7] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        mujoco.mj_kinematics(model, data)
        ids = [model.geom(name).id for name in sole_geoms]
        lowest = np.min(data.geom_xpos[ids, 2] - model.geom_size[ids, 0])
        data.qpos[adr + 2] = -lowest
    # Position servos hold their joint's stand angle; velocity servos (a wheeled base) hold still.
    ctrl = np.zeros(model.nu)
    for i in range(model.nu):
        is_position_servo = model.actuator_biasprm[i, 1] < 0.0  # bias = -kp * q
        if is_position_servo:
            ctrl[i] = data.qpos[model.jnt_qposadr[model.actuator_trnid[i, 0]]]
    spec.add_key(name="stand", qpos=data.qpos.copy(), ctrl=ctrl)
