"""Head-camera throughput: images/s of ``hexjax.sim.camera.render`` against batch size.

    python bench/bench_camera.py                         # batches 1, 64, 1024 (GPU)
    python bench/bench_camera.py --batch 4 --iters 3     # quick CPU check
    python bench/bench_camera.py --robot g1 --json camera.json

The default scene is the built-in ``compact`` humanoid (``hexjax.embodiment.builtin``) seen from
its own head camera, facing a table with four objects and a wall on a checkered floor (55
geoms). ``--robot primitive`` uses a capsule humanoid defined in this file instead (no robot
package needed); a real robot (``--robot g1``, meshes as boxes) renders without props. Each
episode gets its own random pose, so the batch does not render one image many times. Times cover
``render`` plus the uint8 conversion, not physics.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import tyro
from mujoco import mjx

from hexjax.sim.camera import CameraConfig, camera_id, render, to_uint8

PRIMITIVE = "primitive"


@dataclasses.dataclass(frozen=True)
class Args:
    batch: tuple[int, ...] = (1, 64, 1024)
    """Batch sizes to time (episodes rendered in one call)."""
    width: int = 96
    height: int = 96
    shadows: bool = False
    """Also cast a shadow ray per pixel."""
    robot: str = "compact"
    """A registered robot ('compact', 'tall', 'g1', ...; built-ins get a table scene) or
    'primitive', a capsule humanoid defined in this file that needs no robot package."""
    iters: int = 20
    """Timed calls per batch size, after one warm-up call that compiles."""
    seed: int = 0
    json: Path | None = None
    """Write the results table here as JSON."""


def add_table_scene(spec: mujoco.MjSpec) -> None:
    """A table with four objects in front of a robot at the origin facing +x, and a back wall.

    Render-only: none of these geoms collide, so any robot model stays MJX-compatible.
    """
    world = spec.worldbody
    geom = mujoco.mjtGeom
    box, sph = geom.mjGEOM_BOX, geom.mjGEOM_SPHERE
    off = {"contype": 0, "conaffinity": 0}
    table = [0.75, 0.6, 0.4, 1]
    world.add_geom(type=box, pos=[0.8, 0, 0.72], size=[0.35, 0.6, 0.03], rgba=table, **off)
    for x, y in ((0.5, 0.5), (0.5, -0.5), (1.1, 0.5), (1.1, -0.5)):
        world.add_geom(type=geom.mjGEOM_CYLINDER, pos=[x, y, 0.35], size=[0.03, 0.35, 0], **off)
    props = [
        (box, [0.7, 0.15, 0.8], [0.05, 0.05, 0.05], [1, 0, 0, 1]),
        (sph, [0.8, -0.2, 0.79], [0.04, 0, 0], [0, 0.8, 0, 1]),
        (geom.mjGEOM_CYLINDER, [0.9, 0.0, 0.81], [0.04, 0.06, 0], [0, 0, 1, 1]),
        (geom.mjGEOM_ELLIPSOID, [0.65, -0.35, 0.78], [0.06, 0.03, 0.03], [1, 1, 0, 1]),
    ]
    for kind, pos, size, rgba in props:
        body = world.add_body(pos=pos)
        body.add_freejoint()
        body.add_geom(type=kind, size=size, rgba=rgba, **off)
    world.add_geom(
        type=box, pos=[2.5, 0, 1.0], size=[0.05, 2.0, 1.0], rgba=[0.9, 0.9, 0.9, 1], **off
    )


def primitive_scene() -> tuple[mujoco.MjModel, str]:
    """A capsule humanoid with a head camera, a table and objects; no collisions (render only)."""
    spec = mujoco.MjSpec()
    spec.default.geom.contype = 0
    spec.default.geom.conaffinity = 0
    world = spec.worldbody
    geom = mujoco.mjtGeom
    cap, box, sph = geom.mjGEOM_CAPSULE, geom.mjGEOM_BOX, geom.mjGEOM_SPHERE
    world.add_geom(type=geom.mjGEOM_PLANE, size=[0, 0, 0.1], rgba=[0.8, 0.8, 0.75, 1])
    skin, shirt, pants = [0.9, 0.7, 0.6, 1], [0.2, 0.4, 0.8, 1], [0.3, 0.3, 0.3, 1]
    torso = world.add_body(name="torso", pos=[0, 0, 1.0])
    torso.add_freejoint()
    torso.add_geom(type=cap, fromto=[0, -0.08, 0.25, 0, 0.08, 0.25], size=[0.09, 0, 0], rgba=shirt)
    torso.add_geom(type=cap, fromto=[0, 0, 0, 0, 0, 0.2], size=[0.1, 0, 0], rgba=shirt)
    torso.add_geom(type=box, pos=[0, 0, -0.05], size=[0.08, 0.12, 0.06], rgba=pants)
    head = torso.add_body(name="head", pos=[0, 0, 0.45])
    head.add_joint(name="neck", axis=[0, 1, 0], range=[-0.6, 0.6])
    head.add_geom(type=sph, size=[0.1, 0, 0], rgba=skin)
    tilt = 0.6  # look down at the table
    head.add_camera(
        name="head", pos=[0.09, 0, 0], xyaxes=[0, -1, 0, np.sin(tilt), 0, np.cos(tilt)], fovy=75
    )
    for side, y in (("left", 0.2), ("right", -0.2)):
        arm = torso.add_body(name=f"{side}_arm", pos=[0, y, 0.25])
        arm.add_joint(name=f"{side}_shoulder", axis=[0, 1, 0], range=[-2, 1])
        arm.add_geom(type=cap, fromto=[0, 0, 0, 0.15, 0, -0.15], size=[0.04, 0, 0], rgba=shirt)
        fore = arm.add_body(name=f"{side}_forearm", pos=[0.15, 0, -0.15])
        fore.add_joint(name=f"{side}_elbow", axis=[0, 1, 0], range=[-2, 0])
        fore.add_geom(type=cap, fromto=[0, 0, 0, 0.25, 0, 0], size=[0.035, 0, 0], rgba=skin)
        fore.add_geom(type=sph, pos=[0.28, 0, 0], size=[0.045, 0, 0], rgba=skin)
        leg = torso.add_body(name=f"{side}_leg", pos=[0, y / 2, -0.1])
        leg.add_joint(name=f"{side}_hip", axis=[0, 1, 0], range=[-1, 1])
        leg.add_geom(type=cap, fromto=[0, 0, 0, 0, 0, -0.4], size=[0.06, 0, 0], rgba=pants)
        shin = leg.add_body(name=f"{side}_shin", pos=[0, 0, -0.4])
        shin.add_joint(name=f"{side}_knee", axis=[0, 1, 0], range=[0, 2])
        shin.add_geom(type=cap, fromto=[0, 0, 0, 0, 0, -0.4], size=[0.05, 0, 0], rgba=pants)
        shin.add_geom(type=box, pos=[0.05, 0, -0.45], size=[0.1, 0.05, 0.03], rgba=pants)
    add_table_scene(spec)
    return spec.compile(), "head"


def load_scene(robot: str) -> tuple[mujoco.MjModel, str]:
    """The compiled scene and the name of its head camera."""
    if robot == PRIMITIVE:
        return primitive_scene()
    # Imported only here: the primitive scene runs without the robot packages.
    from hexjax.embodiment import registry
    from hexjax.embodiment.builtin import BUILTINS

    body = registry.load(robot)
    if robot not in BUILTINS:  # a converted real robot: its model as compiled, no props
        return body.mj_model, body.camera
    spec = BUILTINS[robot].build_spec()
    add_table_scene(spec)
    return spec.compile(), body.camera


def random_poses(mj: mujoco.MjModel, m: mjx.Model, batch: int, seed: int) -> mjx.Data:
    """``batch`` forward-kinematics states with joints jittered around the first keyframe."""
    key = jax.random.PRNGKey(seed)
    noise = 0.2 * jax.random.normal(key, (batch, mj.nq))  # (B, nq)
    free = np.zeros(mj.nq, bool)  # keep free-joint positions and quaternions where they are
    for j in np.flatnonzero(mj.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        free[mj.jnt_qposadr[j] : mj.jnt_qposadr[j] + 7] = True
    home = mj.key_qpos[0] if mj.nkey else mj.qpos0
    qpos = jnp.asarray(home) + jnp.where(free, 0.0, noise)  # (B, nq)
    d0 = mjx.make_data(m)
    return jax.jit(jax.vmap(lambda q: mjx.forward(m, d0.replace(qpos=q))))(qpos)


def time_batch(m, mj, cam: int, cfg: CameraConfig, batch: int, args: Args) -> dict:
    datas = random_poses(mj, m, batch, args.seed)

    @jax.jit
    def images(d):
        frame = jax.vmap(lambda one: render(m, one, cam, cfg))(d)
        return to_uint8(frame.rgb), frame.depth  # (B, H, W, 3), (B, H, W)

    start = time.perf_counter()
    jax.block_until_ready(images(datas))
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(args.iters):
        out = images(datas)
    jax.block_until_ready(out)
    per_call = (time.perf_counter() - start) / args.iters
    return {
        "batch": batch,
        "ms_per_call": 1e3 * per_call,
        "images_per_s": batch / per_call,
        "compile_s": compile_s,
    }


def main(args: Args) -> list[dict]:
    mj, cam_name = load_scene(args.robot)
    m = mjx.put_model(mj)
    cfg = CameraConfig(width=args.width, height=args.height, shadows=args.shadows)
    cam = camera_id(mj, cam_name)
    device = jax.devices()[0].device_kind
    print(
        f"camera bench: robot={args.robot} geoms={mj.ngeom} {cfg.width}x{cfg.height} "
        f"shadows={cfg.shadows} device={device}"
    )
    print(f"{'batch':>7} {'ms/call':>10} {'images/s':>12} {'compile s':>10}")
    rows = []
    for batch in args.batch:
        row = time_batch(m, mj, cam, cfg, batch, args)
        rows.append(row)
        print(
            f"{row['batch']:>7} {row['ms_per_call']:>10.2f} {row['images_per_s']:>12.0f} "
            f"{row['compile_s']:>10.1f}"
        )
    if args.json is not None:
        meta = {"robot": args.robot, "ngeom": int(mj.ngeom), "device": device}
        meta |= {"width": cfg.width, "height": cfg.height, "shadows": cfg.shadows}
        args.json.write_text(json.dumps({**meta, "results": rows}, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
