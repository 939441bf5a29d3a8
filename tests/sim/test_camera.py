"""Head camera: known scenes render the expected geoms at the expected pixels and depths.

Expected values are analytic (a camera at height 0.5 looking along +x at a box face) or come from
C MuJoCo: ``mujoco.mj_ray`` per pixel and ``mjv_updateScene`` for geom colours.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.errors import ConfigError, UnknownNameError
from hexjax.sim.camera import CameraConfig, camera_id, geom_rgba, pixel_rays, render, to_uint8

# Camera "eye" at height 0.5 looks along +x (image right is -y); the box's front face is the plane
# x = 1.75, so every pixel that sees the box has depth 1.75. A visor on the camera's own body sits
# in front of the lens and must only show when ``exclude_camera_body`` is off.
SCENE = """
<mujoco>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset><mesh name="slab" vertex="-.3 -.2 -.1  .3 -.2 -.1  -.3 .2 -.1  .3 .2 -.1
                                     -.3 -.2 .1  .3 -.2 .1  -.3 .2 .1  .3 .2 .1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 .1" rgba=".8 .8 .8 1" contype="1" conaffinity="1"/>
    <body name="head" pos="0 0 .5">
      <camera name="eye" xyaxes="0 -1 0 0 0 1" fovy="60"/>
      <geom name="visor" type="box" pos=".1 0 0" size=".01 .01 .01" rgba="0 0 0 1"/>
    </body>
    <body name="box" pos="2 0 .5">
      <freejoint/>
      <geom name="box" type="box" size=".25 .25 .25" rgba="1 0 0 1" contype="1" conaffinity="1"/>
    </body>
    <geom name="ball" type="sphere" pos="2 .9 .4" size=".2" rgba="0 1 0 1"/>
    <camera name="above" pos="2 0 4" xyaxes="1 0 0 0 1 0" fovy="50"/>
    <geom name="cyl" type="cylinder" pos="1.5 -.8 .3" euler="30 20 0" size=".1 .2" rgba="0 0 1 1"/>
    <geom name="cap" type="capsule" pos="1.5 -.4 .9" euler="70 0 10" size=".08 .2" rgba="1 1 0 1"/>
    <geom name="ell" type="ellipsoid" pos="2.5 .5 1" euler="10 40 0" size=".3 .1 .2"
          rgba="1 0 1 1"/>
    <geom name="slab" type="mesh" mesh="slab" pos="2.4 -.6 .15" euler="0 0 25" rgba="0 1 1 1"/>
    <geom name="upright" type="cylinder" pos="1.5 .6 .2" size=".15 .2" rgba=".5 .2 0 1"/>
  </worldbody>
</mujoco>
"""
N = 33  # odd: the centre pixel's ray is the optical axis
CFG = CameraConfig(width=N, height=N)
C = N // 2  # centre row and column
BOX_FACE_X = 1.75
render_jit = jax.jit(render, static_argnums=(2, 3))


@dataclasses.dataclass
class Scene:
    mj: mujoco.MjModel
    m: mjx.Model
    d: mjx.Data

    def gid(self, name: str) -> int:
        return mujoco.mj_name2id(self.mj, mujoco.mjtObj.mjOBJ_GEOM, name)

    def data(self, box_pos) -> mjx.Data:
        md = mujoco.MjData(self.mj)
        md.qpos[:3] = box_pos
        mujoco.mj_forward(self.mj, md)
        return mjx.put_data(self.mj, md)


@pytest.fixture(scope="module")
def scene() -> Scene:
    mj = mujoco.MjModel.from_xml_string(SCENE)
    sc = Scene(mj, mjx.put_model(mj), None)
    sc.d = sc.data((2.0, 0.0, 0.5))
    return sc


@pytest.fixture(scope="module")
def eye(scene):
    return render_jit(scene.m, scene.d, camera_id(scene.mj, "eye"), CFG)


def _finite(frame) -> None:
    assert np.isfinite(np.asarray(frame.rgb)).all() and np.isfinite(np.asarray(frame.depth)).all()


def test_centre_pixel_sees_the_box_at_its_analytic_depth(scene, eye):
    _finite(eye)
    ids, depth, rgb = np.asarray(eye.geom_id), np.asarray(eye.depth), np.asarray(eye.rgb)
    box = scene.gid("box")
    for i, j in [(C, C), (C - 1, C), (C + 1, C), (C, C - 1), (C, C + 1)]:
        assert ids[i, j] == box
        assert rgb[i, j, 0] > rgb[i, j, 1] + 0.2 and rgb[i, j, 0] > rgb[i, j, 2] + 0.2
    # Only the front face is visible from the box's mid-height, so all its pixels share one depth.
    np.testing.assert_allclose(depth[ids == box], BOX_FACE_X, rtol=1e-3)
    # Half-height 0.25 at distance 1.75 with tan(30 deg) per half image: ~4.4 rows each side.
    rows = np.flatnonzero((ids == box).any(axis=1))
    half_rows = 0.25 / (BOX_FACE_X * math.tan(math.radians(30))) * N / 2
    assert abs(len(rows) - 2 * half_rows) <= 2


def test_floor_below_and_background_above_the_horizon(scene, eye):
    ids, depth, rgb = np.asarray(eye.geom_id), np.asarray(eye.depth), np.asarray(eye.rgb)
    assert (ids[-1] == scene.gid("floor")).all()
    # A level camera sees the floor at a z-depth that depends on the row only.
    ndc_y = 1.0 - 2.0 * (N - 0.5) / N
    expected = 0.5 / (-ndc_y * math.tan(math.radians(30)))
    np.testing.assert_allclose(depth[-1], expected, rtol=1e-4)
    assert (ids[0] == -1).all()
    np.testing.assert_allclose(rgb[0], np.broadcast_to(CFG.background, (N, 3)), atol=1e-6)
    np.testing.assert_array_equal(depth[0], CFG.far)


def test_sphere_appears_in_the_left_half(scene, eye):
    cols = np.flatnonzero((np.asarray(eye.geom_id) == scene.gid("ball")).any(axis=0))
    assert cols.size > 0 and cols.max() < C  # +y is to the camera's left


def test_floor_shading_is_lambert_plus_ambient_with_a_checker(scene, eye):
    floor = np.asarray(eye.geom_id) == scene.gid("floor")
    to_light = -np.asarray(CFG.light_dir) / np.linalg.norm(CFG.light_dir)
    lit = 0.8 * (CFG.ambient + (1 - CFG.ambient) * to_light[2])
    red = np.asarray(eye.rgb)[..., 0][floor]
    light, dark = np.isclose(red, lit, atol=1e-5), np.isclose(red, lit * 0.75, atol=1e-5)
    assert (light | dark).all() and light.any() and dark.any()


def test_camera_body_is_excluded_unless_asked(scene, eye):
    cam = camera_id(scene.mj, "eye")
    assert not (np.asarray(eye.geom_id) == scene.gid("visor")).any()
    cfg = dataclasses.replace(CFG, exclude_camera_body=False)
    with_own_body = render_jit(scene.m, scene.d, cam, cfg)
    assert np.asarray(with_own_body.geom_id)[C, C] == scene.gid("visor")
    np.testing.assert_allclose(np.asarray(with_own_body.depth)[C, C], 0.09, rtol=1e-3)


@pytest.mark.parametrize("cam_name", ["eye", "above"])
def test_matches_mujoco_mj_ray_pixel_by_pixel(scene, cam_name):
    """The oracle: C MuJoCo's ray caster sees the same geom at the same distance at every pixel."""
    cam = camera_id(scene.mj, cam_name)
    frame = render_jit(scene.m, scene.d, cam, CFG)
    _finite(frame)
    origin, dirs = (np.asarray(x, np.float64) for x in pixel_rays(scene.m, scene.d, cam, CFG))
    md = mujoco.MjData(scene.mj)
    md.qpos[:3] = (2.0, 0.0, 0.5)
    mujoco.mj_forward(scene.mj, md)
    forward = -md.cam_xmat[cam].reshape(3, 3)[:, 2]
    body, hit = int(scene.mj.cam_bodyid[cam]), np.zeros(1, np.int32)
    ids, depth = np.asarray(frame.geom_id), np.asarray(frame.depth)
    seen = set()
    for i in range(N):
        for j in range(N):
            dist = mujoco.mj_ray(scene.mj, md, origin, dirs[i, j], None, 1, body or -1, hit)
            assert ids[i, j] == hit[0], (i, j)
            if hit[0] >= 0:
                seen.add(int(hit[0]))
                np.testing.assert_allclose(depth[i, j], dist * dirs[i, j] @ forward, rtol=1e-4)
    every_type = ("floor", "box", "ball", "cyl", "cap", "ell", "slab", "upright")
    assert seen == {scene.gid(name) for name in every_type}  # each geom type was compared


def test_vmap_over_a_batch_matches_single_renders(scene):
    cam = camera_id(scene.mj, "eye")
    xs = (1.8, 2.0, 2.3)
    datas = [scene.data((x, 0.1 * k, 0.5)) for k, x in enumerate(xs)]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *datas)
    frames = jax.jit(jax.vmap(render, in_axes=(None, 0, None, None)), static_argnums=(2, 3))(
        scene.m, batch, cam, CFG
    )
    assert frames.rgb.shape == (3, N, N, 3) and frames.depth.shape == (3, N, N)
    for k, d in enumerate(datas):
        single = render_jit(scene.m, d, cam, CFG)
        np.testing.assert_array_equal(np.asarray(frames.geom_id[k]), np.asarray(single.geom_id))
        np.testing.assert_allclose(np.asarray(frames.rgb[k]), np.asarray(single.rgb), atol=1e-4)
        np.testing.assert_allclose(np.asarray(frames.depth[k, C, C]), xs[k] - 0.25, rtol=1e-3)
    for a, b in [(0, 1), (1, 2), (0, 2)]:
        assert not np.array_equal(np.asarray(frames.rgb[a]), np.asarray(frames.rgb[b]))


def test_invisible_and_filtered_geoms_are_not_rendered(scene):
    cam, box = camera_id(scene.mj, "eye"), scene.gid("box")
    clear = scene.m.replace(geom_rgba=scene.m.geom_rgba.at[box, 3].set(0.0))
    ids = np.asarray(render_jit(clear, scene.d, cam, CFG).geom_id)
    assert not (ids == box).any() and ids[C, C] == -1  # the sky behind it
    scene.mj.geom_group[box] = 3
    try:
        ids = np.asarray(render_jit(mjx.put_model(scene.mj), scene.d, cam, CFG).geom_id)
    finally:
        scene.mj.geom_group[box] = 0
    assert not (ids == box).any() and (ids == scene.gid("ball")).any()


def test_shadows_only_darken(scene, eye):
    cam = camera_id(scene.mj, "eye")
    shaded = render_jit(scene.m, scene.d, cam, dataclasses.replace(CFG, shadows=True))
    _finite(shaded)
    plain, dark = np.asarray(eye.rgb).sum(-1), np.asarray(shaded.rgb).sum(-1)
    assert (dark <= plain + 1e-6).all() and (dark < plain - 0.05).any()


def test_geom_colours_follow_mujoco_material_rule():
    xml = """<mujoco><asset><material name="blue" rgba="0 0 1 1"/></asset><worldbody>
      <geom size=".1" material="blue"/><geom size=".1" material="blue" rgba="1 0 0 1"/>
      <geom size=".1" rgba=".2 .3 .4 1"/></worldbody></mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    md = mujoco.MjData(mj)
    mujoco.mj_forward(mj, md)
    scn = mujoco.MjvScene(mj, maxgeom=10)
    opt, cam = mujoco.MjvOption(), mujoco.MjvCamera()
    mujoco.mjv_updateScene(mj, md, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
    expected = np.array([scn.geoms[i].rgba for i in range(scn.ngeom)])
    np.testing.assert_allclose(np.asarray(geom_rgba(mjx.put_model(mj))), expected, atol=1e-6)


def test_names_configs_and_dtypes_are_checked(scene):
    with pytest.raises(UnknownNameError, match="above, eye"):
        camera_id(scene.mj, "head_cam")
    with pytest.raises(ConfigError, match="near < far"):
        CameraConfig(near=2.0, far=1.0)
    with pytest.raises(ConfigError, match="width and height"):
        CameraConfig(width=0)
    with pytest.raises(ConfigError, match="geom_groups"):
        CameraConfig(geom_groups=(6,))
    with pytest.raises(ConfigError, match="camera_id"):
        render(scene.m, scene.d, 5, CFG)
    img = to_uint8(jnp.array([[[0.0, 0.5, 1.0]]]))
    assert img.dtype == jnp.uint8 and img.tolist() == [[[0, 128, 255]]]


def test_unitree_mesh_robot_renders_as_boxes():
    """A real robot with mesh visuals: every hit is finite and lands on the robot or the floor."""
    path = Path(__file__).resolve().parents[3] / "shared/robots/unitree/g1/scene_29dof.xml"
    if not path.exists():
        pytest.skip(f"no local Unitree models at {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    spec.worldbody.add_camera(name="front", pos=[2.0, 0, 0.8], xyaxes=[0, 1, 0, 0, 0, 1], fovy=60)
    mj = spec.compile()
    mj.geom_contype[:] = 0  # MJX lacks mesh-cylinder collisions; rendering needs none
    mj.geom_conaffinity[:] = 0
    md = mujoco.MjData(mj)
    mujoco.mj_forward(mj, md)
    frame = render_jit(mjx.put_model(mj), mjx.put_data(mj, md), camera_id(mj, "front"), CFG)
    _finite(frame)
    ids = np.asarray(frame.geom_id)
    meshes = ids[ids >= 0][mj.geom_type[ids[ids >= 0]] == mujoco.mjtGeom.mjGEOM_MESH]
    assert meshes.size > 20  # the robot fills a good part of the image
    assert ids[C, C] >= 0 and mj.geom_bodyid[ids[C, C]] != 0  # the torso is in the centre


# Runs in a subprocess: MuJoCo picks its OpenGL backend (MUJOCO_GL) once, at import.
GL_SCRIPT = """
import sys, numpy as np, mujoco
mj = mujoco.MjModel.from_xml_string(sys.stdin.read())
md = mujoco.MjData(mj)
md.qpos[:3] = (2.0, 0.0, 0.5)
mujoco.mj_forward(mj, md)
renderer, out = mujoco.Renderer(mj, 33, 33), {}
for cam in ("eye", "above"):
    renderer.enable_depth_rendering()
    renderer.update_scene(md, camera=cam)
    out[cam + "_depth"] = renderer.render().copy()
    renderer.disable_depth_rendering()
    renderer.enable_segmentation_rendering()
    renderer.update_scene(md, camera=cam)
    out[cam + "_seg"] = renderer.render()[..., 0].copy()
    renderer.disable_segmentation_rendering()
np.savez(sys.argv[1], **out)
"""


def test_matches_opengl_rendering_when_a_context_exists(scene, tmp_path):
    """Second oracle: ``mujoco.Renderer`` (OpenGL) segmentation and depth at the same camera."""
    out = tmp_path / "gl.npz"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, "-c", GL_SCRIPT, str(out)],
        input=SCENE,
        text=True,
        env=env,
        capture_output=True,
        timeout=120,
    )
    if proc.returncode != 0:  # no GPU/EGL/OSMesa here: nothing to compare against
        pytest.skip(f"no OpenGL context for mujoco.Renderer: {proc.stderr.strip()[-300:]}")
    gl = np.load(out)
    own_body = dataclasses.replace(CFG, exclude_camera_body=False)  # OpenGL draws every body
    for cam, cfg in (("eye", own_body), ("above", CFG)):
        frame = render_jit(scene.m, scene.d, camera_id(scene.mj, cam), cfg)
        ids, depth = np.asarray(frame.geom_id), np.asarray(frame.depth)
        same = ids == gl[cam + "_seg"]
        assert same.mean() >= 0.99, cam  # rasterised silhouettes may differ by an edge pixel
        hit = same & (ids >= 0)
        # OpenGL depth comes from a quantised depth buffer, hence the looser tolerance.
        np.testing.assert_allclose(depth[hit], gl[cam + "_depth"][hit], rtol=1e-2)
