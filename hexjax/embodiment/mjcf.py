"""MjSpec editing shared by every embodiment: the edits that make a model MJX-ready.

Each function takes a spec (and names), edits it in place and returns nothing: the real-robot
converter and the tests compose them. No function here holds a robot-specific number; those live
in the robot descriptions (`hexjax.embodiment.real`, `hexjax.embodiment.builtin`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from hexjax.errors import RobotModelError

SIM_DT = 0.002  # 500 Hz physics, as MuJoCo Playground's humanoids
CTRL_DT = 0.02  # 50 Hz control: HEX's G1 deployment publishes actions at 50 Hz
FLOOR = "floor"


def set_mjx_options(spec: mujoco.MjSpec, sim_dt: float = SIM_DT) -> None:
    """Solver settings that keep MJX fast and stable for humanoids on flat ground."""
    opt = spec.option
    opt.timestep = sim_dt
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = 4
    opt.ls_iterations = 8
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def disable_all_collisions(spec: mujoco.MjSpec) -> None:
    """Turn every geom into a visual: collisions then happen only through explicit pairs."""
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0


def delete_collision_duplicates(spec: mujoco.MjSpec, classname: str = "collision") -> None:
    """Remove geoms of a 'collision' default class that duplicate a visual mesh (as in H1)."""
    for geom in list(spec.geoms):
        if geom.classname is not None and geom.classname.name == classname:
            spec.delete(geom)


def add_floor(spec: mujoco.MjSpec, friction: float = 0.8) -> None:
    """A checkered ground plane named `floor` and a directional light, unless present."""
    if any(g.name == FLOOR for g in spec.geoms):
        floor = next(g for g in spec.geoms if g.name == FLOOR)
    else:
        floor = spec.worldbody.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE)
    floor.size = [0.0, 0.0, 0.05]
    floor.rgba = [0.42, 0.45, 0.5, 1.0]
    floor.friction = [friction, 0.005, 0.0001]
    floor.contype = 0
    floor.conaffinity = 0
    if not spec.lights:
        spec.worldbody.add_light(
            name="sun",
            pos=[0, 0, 3],
            dir=[0.3, 0.2, -1],
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        )


def body_mesh_points(model: mujoco.MjModel, bid: int) -> np.ndarray | None:
    """The mesh vertices of body ``bid`` in its own frame, (N, 3); None if it has no mesh."""
    points = []
    for gid in np.flatnonzero(model.geom_bodyid == bid):
        if model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = model.geom_dataid[gid]
            start, count = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            verts = model.mesh_vert[start : start + count]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[gid])
            points.append(verts @ rot.reshape(3, 3).T + model.geom_pos[gid])
    return np.concatenate(points) if points else None


def add_foot_spheres(
    spec: mujoco.MjSpec,
    model: mujoco.MjModel,
    foot_body: str,
    prefix: str,
    radius: float = 0.012,
    sole_band: float = 0.015,
) -> list[str]:
    """Four sphere colliders at the corners of a foot's sole, measured from its mesh.

    ``model`` is the compiled original (with meshes); the sole is the set of mesh vertices, in the
    foot body's frame, within ``sole_band`` of the lowest one. Returns the new geom names.
    """
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot_body)
    if bid < 0:
        raise RobotModelError(f"foot body {foot_body!r} not found in the robot model")
    pts = body_mesh_points(model, bid)  # (N, 3) in the foot body frame
    if pts is None:
        raise RobotModelError(f"foot body {foot_body!r} has no mesh to measure its sole from")
    z_min = pts[:, 2].min()
    sole = pts[pts[:, 2] < z_min + sole_band]
    # Centres just inside the sole's outline: the contact point is below the centre, so the
    # support polygon is the outline itself, even for narrow feet such as H1's (3 cm).
    inset = 0.25 * radius
    (x0, y0), (x1, y1) = sole[:, :2].min(0) + inset, sole[:, :2].max(0) - inset
    body = spec.body(foot_body)
    names = []
    for i, (x, y) in enumerate([(x1, y1), (x1, y0), (x0, y1), (x0, y0)]):
        name = f"{prefix}_{i}"
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0, 0],
            pos=[x, y, z_min + radius],
            rgba=[0.2, 0.2, 0.2, 1.0],
            group=3,
            contype=0,
            conaffinity=0,
            mass=0.0,
        )
        names.append(name)
    return names


def add_knee_sphere(
    spec: mujoco.MjSpec, knee_body: str, name: str, radius: float, pos=(0.0, 0.0, 0.0)
) -> str:
    """A massless sphere collider ``name`` at ``pos`` (the knee joint's anchor) in the knee body.

    The half-kneel rests a knee on the floor, so a legged robot carries one per knee (paired with
    the floor like the sole spheres); the reference kneel (``hexjax.wbc.motions``) lowers the
    knee until this sphere touches the floor. Returns ``name``.
    """
    body = spec.body(knee_body)
    if body is None:
        raise RobotModelError(f"knee body {knee_body!r} not found in the robot model")
    body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=list(pos),
        rgba=[0.2, 0.2, 0.2, 1.0], group=3, contype=0, conaffinity=0, mass=0.0,
    )  # fmt: skip
    return name


def knee_radius(model: mujoco.MjModel, knee_joint: int, band: float = 0.04) -> float:
    """How far the kneecap reaches in front of joint ``knee_joint``: the largest forward (x)
    extent of its body's mesh vertices within ``band`` of the joint's height (body frame)."""
    bid, joint = model.jnt_bodyid[knee_joint], model.jnt_pos[knee_joint]
    name = model.body(bid).name
    pts = body_mesh_points(model, bid)
    if pts is None:
        raise RobotModelError(f"knee body {name!r} has no mesh to measure the knee from")
    near = pts[np.abs(pts[:, 2] - joint[2]) < band]
    if near.size == 0:
        raise RobotModelError(f"knee body {name!r}: no mesh vertex near the knee joint")
    return float(near[:, 0].max() - joint[0])


def add_floor_pairs(spec: mujoco.MjSpec, geoms: Sequence[str], condim: int = 3) -> None:
    """Explicit contact pairs between each named geom and the floor: the only contacts."""
    for geom in geoms:
        spec.add_pair(name=f"{geom}_floor", geomname1=geom, geomname2=FLOOR, condim=condim)


def replace_actuators_with_pd(
    spec: mujoco.MjSpec,
    joints: Sequence[str],
    gains: Mapping[str, tuple[float, float]],
    force_limits: Mapping[str, float],
) -> None:
    """One PD position actuator per joint, named as the joint, with torque limits.

    ``gains`` maps joint name -> (kp, kd); the control range is the joint range, so that a policy
    output in [-1, 1] can be mapped affinely onto it.
    """
    for act in list(spec.actuators):
        spec.delete(act)
    for name in joints:
        joint = spec.joint(name)
        if joint is None:
            raise RobotModelError(f"joint {name!r} not found while adding actuators")
        kp, kd = gains[name]
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kd)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = list(joint.range)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-force_limits[name], force_limits[name]]


def add_imu_sensors(spec: mujoco.MjSpec, site: str = "imu") -> None:
    """Gyro, orientation and accelerometer on the IMU site, named imu_gyro/imu_quat/imu_acc."""
    existing = {s.name for s in spec.sensors}
    kinds = {
        "imu_gyro": mujoco.mjtSensor.mjSENS_GYRO,
        "imu_quat": mujoco.mjtSensor.mjSENS_FRAMEQUAT,
        "imu_acc": mujoco.mjtSensor.mjSENS_ACCELEROMETER,
    }
    for name, kind in kinds.items():
        if name in existing:
            spec.delete(next(s for s in spec.sensors if s.name == name))
        sensor = spec.add_sensor(name=name, type=kind, objname=site)
        sensor.objtype = mujoco.mjtObj.mjOBJ_SITE


def standing_base_height(
    model: mujoco.MjModel, qpos: np.ndarray, contact_geoms: Sequence[str]
) -> float:
    """Base height that puts the lowest contact sphere exactly on the floor for ``qpos``."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    lowest = min(
        data.geom_xpos[gid, 2] - model.geom_size[gid, 0]
        for gid in (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in contact_geoms)
    )
    return float(qpos[2] - lowest)


def centre_com_over_feet(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    contact_geoms: Sequence[str],
    ankle_joints: Sequence[str],
    iterations: int = 4,
) -> np.ndarray:
    """Lean the whole body about the ankles until the centre of mass is over the soles' centre.

    A PD-held standing pose is only statically stable if its centre of mass projects inside the
    support polygon with margin; keyframes written with joint angles alone often put it near the
    heel. Pitching the floating base by ``a`` and the ankles by ``-a`` keeps the soles flat and
    moves the centre of mass forward or back; ``a`` is found by Newton steps on its x offset.
    """
    data = mujoco.MjData(model)
    gids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in contact_geoms]
    adrs = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
        for j in ankle_joints
    ]

    def offset(angle: float) -> float:
        q = lean(angle)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return float(data.subtree_com[0, 0] - data.geom_xpos[gids, 0].mean())

    def lean(angle: float) -> np.ndarray:
        q = qpos.copy()
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 1.0, 0.0]), angle)
        mujoco.mju_mulQuat(q[3:7], quat, qpos[3:7])
        q[adrs] -= angle
        return q

    angle, eps = 0.0, 1e-3
    for _ in range(iterations):
        f = offset(angle)
        slope = (offset(angle + eps) - f) / eps
        if abs(slope) < 1e-9:
            break
        angle -= f / slope
    return lean(angle)
