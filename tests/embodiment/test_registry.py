import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax import embodiment
from hexjax.embodiment import CANONICAL_PARTS, registry
from hexjax.errors import RobotModelError, UnknownNameError

REAL = ["g1", "h1", "h1_2"]


def test_names_lists_builtins_and_real_robots():
    names = embodiment.names()
    assert {"compact", "tall", "wheeled", *REAL} <= set(names)
    assert len(names) == len(set(names))


def test_unknown_robot_lists_valid_names():
    with pytest.raises(UnknownNameError) as err:
        embodiment.load("r2d2")
    message = str(err.value)
    assert "r2d2" in message
    for name in embodiment.names():
        assert name in message


def test_missing_models_folder_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXJAX_ROBOTS", str(tmp_path / "nowhere"))
    monkeypatch.setitem(__import__("sys").modules, "mujoco_menagerie", None)  # not installed
    with pytest.raises(RobotModelError) as err:
        registry.find_model_file("g1")
    assert "HEXJAX_ROBOTS" in str(err.value)
    assert "unitree/g1/g1_29dof.xml" in str(err.value)


def test_malformed_xml_gives_a_clear_error(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body name='pelvis'><geom type='box'</worldbody>")
    with pytest.raises(RobotModelError) as err:
        embodiment.load("g1", path=bad)
    assert "broken.xml" in str(err.value)
    assert "could not parse" in str(err.value)


def test_explicit_path_that_does_not_exist(tmp_path):
    with pytest.raises(RobotModelError, match="no model for 'h1'"):
        embodiment.load("h1", path=tmp_path / "h1.xml")


@pytest.mark.parametrize("name", REAL)
def test_real_robot_is_mjx_ready(name):
    emb = embodiment.load(name)
    m = emb.mj_model
    mjx.put_model(m)  # H1 as shipped fails here (cylinder-mesh collisions)
    # Only the foot spheres (4 per sole) and one sphere per knee collide, only with the floor.
    assert all(m.geom_contype == 0) and all(m.geom_conaffinity == 0)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert m.npair == 10
    pairs = np.stack([m.pair_geom1, m.pair_geom2], axis=1)  # MuJoCo may order either way
    assert all((pairs == floor).sum(axis=1) == 1)
    bodies = [m.body(m.geom_bodyid[g]).name for g in pairs[pairs != floor]]
    assert sorted(bodies.count(b) for b in set(bodies)) == [1, 1, 4, 4]  # two feet, two knees
    knees = {m.body(m.geom_bodyid[m.geom(f"{s}_knee").id]).name for s in ("left", "right")}
    assert knees == {b for b in bodies if bodies.count(b) == 1} and all("knee" in k for k in knees)
    # PD position actuators named as their joints, one per joint of the parts.
    assert m.nu == len(emb.joint_names)
    assert all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE)
    assert set(emb.parts) == set(CANONICAL_PARTS)
    assert emb.sim_dt == pytest.approx(0.002) and emb.ctrl_dt == pytest.approx(0.02)


def test_h1_as_shipped_does_not_load_in_mjx():
    """The conversion is what makes H1 MJX-ready: the original model must fail."""
    path = registry.find_model_file("h1")
    spec = mujoco.MjSpec.from_file(str(path))
    floor = spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    floor.name = "floor"
    with pytest.raises(NotImplementedError):
        mjx.put_model(spec.compile())


def test_g1_has_the_expected_dofs():
    emb = embodiment.load("g1")
    assert emb.mj_model.nq == 36 and emb.mj_model.nv == 35 and emb.mj_model.nu == 29
    assert emb.action_dims["left_arm"] == 7 and emb.action_dims["left_leg"] == 6
    assert emb.action_dims["waist"] == 3
    assert emb.state_dims["left_hand"] == 0 and emb.state_dims["head"] == 0
    assert emb.state_dims["others"] == 6  # gravity + gyro


@pytest.mark.parametrize("name", REAL)
def test_real_robot_holds_its_stand_pose_in_c_mujoco(name):
    # The MJX smoke test runs every robot only with -m slow; this keeps each one's stand covered.
    m = embodiment.load(name).mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    pelvis = m.body("pelvis").id
    height0, xy0 = d.xpos[pelvis, 2], d.xpos[pelvis, :2].copy()
    for _ in range(round(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
        assert d.xpos[pelvis, 2] > 0.9 * height0, f"{name} sagged or fell at t={d.time:.2f} s"
    assert d.xmat[pelvis][8] > 0.99, "the pelvis stays upright"
    assert np.linalg.norm(d.xpos[pelvis, :2] - xy0) < 0.05, "and does not walk off"
    soles = {m.geom(d.contact[i].geom[k]).name for i in range(d.ncon) for k in (0, 1)}
    assert not any("knee" in g for g in soles), "only the soles touch the floor"
