"""MjModel -> viewer conversions: primitive sizes by hand, world poses against MuJoCo's own."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.errors import ConfigError
from hexjax.viewer import convert

_PRIMITIVES_XML = """
<mujoco>
  <asset>
    <material name="red" rgba="1 0 0 1"/>
    <mesh name="tet" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1"/>
    <body name="b" pos="0.3 -0.2 1.0" euler="10 20 30">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.2 0.3" pos="0.1 0 0" euler="0 0 45" group="2"/>
      <geom name="sphere" type="sphere" size="0.05" pos="0 0.2 0" group="2" material="red"/>
      <geom name="capsule" type="capsule" size="0.04 0.15" pos="0 0 0.2" euler="90 0 0"
            group="2" rgba="0 1 0 1"/>
      <geom name="cylinder" type="cylinder" size="0.03 0.1" group="2"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.1 0.05 0.02" group="2"/>
      <geom name="mesh" type="mesh" mesh="tet" pos="0 0 -0.3" group="2"/>
      <geom name="collision" type="sphere" size="0.2" group="3"/>
      <geom name="hidden" type="sphere" size="0.2" group="2" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(_PRIMITIVES_XML)


def _gid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_primitive_extents_match_geom_sizes(model):
    extents = {}
    for name in ("box", "sphere", "capsule", "cylinder", "ellipsoid"):
        vertices, faces = convert.geom_mesh(model, _gid(model, name))
        assert faces.max() < len(vertices) and faces.dtype == np.int32
        extents[name] = vertices.max(0) - vertices.min(0)
    np.testing.assert_allclose(extents["box"], [0.2, 0.4, 0.6], atol=1e-6)
    np.testing.assert_allclose(extents["sphere"], [0.1] * 3, atol=1e-3)
    # capsule: radius 0.04 around, half-length 0.15 plus the two caps along z
    np.testing.assert_allclose(extents["capsule"], [0.08, 0.08, 0.38], atol=2e-3)
    np.testing.assert_allclose(extents["cylinder"][2], 0.2, atol=1e-6)
    np.testing.assert_allclose(extents["ellipsoid"], [0.2, 0.1, 0.04], atol=1e-3)


def test_infinite_plane_and_mesh(model):
    vertices, faces = convert.geom_mesh(model, _gid(model, "floor"))
    assert faces.shape == (2, 3)
    np.testing.assert_allclose(np.abs(vertices[:, :2]).max(), convert.INFINITE_PLANE_HALF_SIZE)
    vertices, faces = convert.geom_mesh(model, _gid(model, "mesh"))
    assert vertices.shape == (4, 3) and faces.shape == (4, 3)  # the tetrahedron's hull


def test_colour_material_unless_geom_sets_its_own(model):
    np.testing.assert_allclose(convert.geom_rgba(model, _gid(model, "sphere")), [1, 0, 0, 1])
    np.testing.assert_allclose(convert.geom_rgba(model, _gid(model, "capsule")), [0, 1, 0, 1])


def test_drawn_geoms_skip_collision_and_hidden(model):
    drawn = {
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in convert.drawn_geoms(model)
    }
    assert drawn == {"floor", "box", "sphere", "capsule", "cylinder", "ellipsoid", "mesh"}
    assert convert.visual_group(model) == 2


def test_task_props_are_drawn_and_robot_colliders_are_not():
    from hexjax.sim.tasks import registry

    m = registry.make("pour", "compact").scene.embodiment.mj_model
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in convert.drawn_geoms(m)}
    assert {"table", "bottle", "cup_0", "cup_1", "cup_2"} <= names
    person = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "person")
    assert any(m.geom_bodyid[g] == person for g in convert.drawn_geoms(m))  # the mannequin
    robot = convert.robot_tree(m)
    assert not any(robot[m.geom_bodyid[g]] and m.geom_group[g] >= 3 for g in convert.drawn_geoms(m))
    assert robot[1] and not robot[person]


def test_world_vertices_match_mujoco_geom_poses(model):
    """The scene tree (body pose, then geom pose in it) puts every vertex where MuJoCo does."""
    data = mujoco.MjData(model)
    data.qpos[:3] = [0.5, 0.1, 0.9]
    data.qpos[3:7] = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    mujoco.mj_kinematics(model, data)
    pos, wxyz = convert.body_poses(model, data.qpos[None])
    for visual in convert.model_visuals(model):
        got = convert.world_vertices(visual, pos[0, visual.body], wxyz[0, visual.body])
        expected = (
            data.geom_xpos[visual.geom]
            + visual.vertices @ data.geom_xmat[visual.geom].reshape(3, 3).T
        )
        np.testing.assert_allclose(got, expected, atol=1e-5)


def test_mat_to_wxyz_inverts_mujoco(model):
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(
        convert.mat_to_wxyz(data.xmat.reshape(-1, 3, 3)), data.xquat, atol=1e-6
    )


def test_body_poses_refuse_wrong_qpos_size(model):
    with pytest.raises(ConfigError, match="needs 7"):
        convert.body_poses(model, np.zeros((2, 5)))


@pytest.mark.parametrize("name", ["compact", "wheeled", "g1"])
def test_registered_robots_convert_with_visual_meshes(name):
    """Built-ins draw their primitives, real robots their meshes, never the collision copies."""
    emb = embodiment.load(name)
    m = emb.mj_model
    visuals = convert.model_visuals(m)
    robot = [v for v in visuals if v.body > 0]
    assert robot, f"{name}: nothing to draw"
    assert all(m.geom_group[v.geom] == convert.visual_group(m) for v in robot)
    drawn_bodies = {v.body for v in robot}
    bodies_with_geoms = {int(b) for b in m.geom_bodyid[m.geom_group == convert.visual_group(m)]}
    assert drawn_bodies == bodies_with_geoms - {0}
    if emb.source != "builtin":
        assert all(m.geom_type[v.geom] == mujoco.mjtGeom.mjGEOM_MESH for v in robot)
    assert len(set(convert.body_names(m))) == m.nbody


def test_state_qpos_inverts_part_state(compact, episode_from_qpos, waving_qpos):
    qpos = waving_qpos(compact, 3)
    qpos[:, :3] += [1.0, 2.0, 0.0]  # a base offset the state does not carry
    episode = episode_from_qpos(compact, qpos)
    got = convert.state_qpos(compact, episode.state, base_qpos=qpos)
    np.testing.assert_allclose(got, qpos, atol=1e-6)
    at_stand = convert.state_qpos(compact, episode.state)
    adr = compact.qpos_adr(compact.joint_names)
    np.testing.assert_allclose(at_stand[:, adr], qpos[:, adr], atol=1e-6)
    np.testing.assert_allclose(at_stand[:, :7], np.tile(compact.default_qpos[:7], (3, 1)))
