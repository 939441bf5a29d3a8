"""The built-in robots: contract, realistic sizes, joint semantics, passive standing (C MuJoCo)."""

import functools

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.embodiment import builtin
from hexjax.embodiment.parts import JOINT_PARTS, MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM
from hexjax.errors import RobotModelError

NAMES = ("compact", "tall", "wheeled")
LEGGED = ("compact", "tall")
# name -> ((mass range, kg), (standing height range, m)), from the Unitree G1 / H1 specs.
REALISTIC = {
    "compact": ((30.0, 40.0), (1.25, 1.40)),
    "tall": ((42.0, 55.0), (1.70, 1.90)),
    "wheeled": ((55.0, 100.0), (1.35, 1.80)),
}
REQUIRED_SITES = ("left_hand", "right_hand", "torso", "imu", "head_camera")
FREE, SLIDE, HINGE = (
    mujoco.mjtJoint.mjJNT_FREE,
    mujoco.mjtJoint.mjJNT_SLIDE,
    mujoco.mjtJoint.mjJNT_HINGE,
)


@functools.cache
def _model(name: str) -> mujoco.MjModel:
    return builtin.BUILTINS[name].build_spec().compile()


def _stand(name: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = _model(name)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    return m, d


def _geom_z_extent(m, d) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest world z of every non-plane geom (from its local bounding box)."""
    keep = m.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
    up = d.geom_xmat.reshape(-1, 3, 3)[:, 2, :]  # world z row of each geom frame
    centre = d.geom_xpos[:, 2] + np.einsum("gi,gi->g", up, m.geom_aabb[:, :3])
    half = np.einsum("gi,gi->g", np.abs(up), m.geom_aabb[:, 3:])
    return (centre - half)[keep], (centre + half)[keep]


def _joints(module) -> list[str]:
    return [j for part in module.PARTS.values() for j in part]


def _qpos(m, d, joint: str) -> float:
    return float(d.qpos[m.joint(joint).qposadr[0]])


def _posed(name: str, **angles: float) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The stand keyframe with some joints overridden (positions only, no stepping)."""
    m, d = _stand(name)
    for joint, value in angles.items():
        d.qpos[m.joint(joint).qposadr[0]] = value
    mujoco.mj_forward(m, d)
    return m, d


def test_builtins_are_the_three_robots_with_their_constants():
    assert tuple(builtin.BUILTINS) == NAMES == builtin.NAMES
    for module in builtin.BUILTINS.values():
        assert isinstance(module.DESCRIPTION, str) and "\n" not in module.DESCRIPTION
        assert module.CTRL_DT == 0.02


@pytest.mark.parametrize("name", NAMES)
def test_options_suit_mjx_and_put_model_succeeds(name):
    m = _model(name)
    assert m.opt.timestep == 0.002
    assert round(builtin.BUILTINS[name].CTRL_DT / m.opt.timestep) == 10
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert 1 <= m.opt.iterations <= 8 and 1 <= m.opt.ls_iterations <= 8
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    floor = m.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and floor.matid[0] >= 0
    assert m.nlight >= 1
    mx = mjx.put_model(m)
    # Tracing a step (no compilation) catches models that MJX accepts but cannot simulate, such as
    # touch sensors in a model without contact candidates.
    jax.eval_shape(mjx.step, mx, mjx.make_data(mx))


@pytest.mark.parametrize("name", NAMES)
def test_parts_name_real_joints_within_the_padded_widths(name):
    module = builtin.BUILTINS[name]
    m = _model(name)
    assert set(module.PARTS) <= set(JOINT_PARTS)
    joints = _joints(module)
    assert len(joints) == len(set(joints)), "a joint is in two parts"
    for part, names in module.PARTS.items():
        assert 0 < len(names) <= min(MAX_PART_STATE_DIM // 2, MAX_PART_ACTION_DIM), part
        for joint in names:
            assert joint.endswith("_joint")
            assert m.joint(joint).type[0] in (int(HINGE), int(SLIDE))
    assert not set(module.BASE_JOINTS) & set(joints)
    # Every joint is actuated: in a part, in the base, or the legged robot's free joint.
    free = ["floating_base"] if name in LEGGED else []
    all_joints = {m.joint(j).name for j in range(m.njnt)}
    assert all_joints == set(joints) | set(module.BASE_JOINTS) | set(free)


def test_robots_differ_like_the_hex_embodiments():
    parts = {name: builtin.BUILTINS[name].PARTS for name in NAMES}
    counts = {name: {p: len(j) for p, j in parts[name].items()} for name in NAMES}
    assert counts["compact"] == {
        "left_arm": 7, "right_arm": 7, "left_hand": 2, "right_hand": 2,
        "left_leg": 6, "right_leg": 6, "head": 2, "waist": 3,
    }  # fmt: skip
    assert counts["tall"] == {
        "left_arm": 4,
        "right_arm": 4,
        "left_leg": 5,
        "right_leg": 5,
        "waist": 1,
    }
    assert counts["wheeled"] == {
        "left_arm": 7, "right_arm": 7, "left_hand": 2, "right_hand": 2, "head": 2, "waist": 2,
    }  # fmt: skip
    assert builtin.BUILTINS["wheeled"].BASE_JOINTS == ("base_x", "base_y", "base_yaw")
    assert builtin.BUILTINS["compact"].BASE_JOINTS == builtin.BUILTINS["tall"].BASE_JOINTS == ()
    assert builtin.BUILTINS["tall"].TACTILE == ()


@pytest.mark.parametrize("name", NAMES)
def test_sites_sensors_and_camera_exist(name):
    module = builtin.BUILTINS[name]
    m = _model(name)
    roles = REQUIRED_SITES + (("left_foot", "right_foot") if name in LEGGED else ())
    assert set(roles) <= set(module.SITES)
    for site in module.SITES.values():
        m.site(site)  # raises KeyError if missing
    imu_site = m.site(module.SITES["imu"]).id
    imu_body = "pelvis" if name in LEGGED else "torso_link"
    assert m.body(m.site_bodyid[imu_site]).name == imu_body
    for sensor, kind in (
        ("imu_gyro", mujoco.mjtSensor.mjSENS_GYRO),
        ("imu_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT),
        ("imu_acc", mujoco.mjtSensor.mjSENS_ACCELEROMETER),
    ):
        assert m.sensor(sensor).type[0] == kind and m.sensor(sensor).objid[0] == imu_site
    has_hands = "left_hand" in module.PARTS
    assert len(module.TACTILE) == (4 if has_hands else 0)
    for touch in module.TACTILE:
        sensor = m.sensor(touch)
        assert sensor.type[0] == mujoco.mjtSensor.mjSENS_TOUCH
        side = touch.split("_")[0]
        finger_body = m.body(m.site_bodyid[sensor.objid[0]]).name
        assert finger_body.startswith(f"{side}_hand_")
    camera = m.camera("head_camera")
    assert 70.0 <= camera.fovy[0] <= 90.0
    head_body = m.body(camera.bodyid[0]).name
    assert head_body == "head_link"
    assert m.site_bodyid[m.site("head_camera").id] == camera.bodyid[0]


@pytest.mark.parametrize("name", NAMES)
def test_body_regions_have_distinct_colours(name):
    m = _model(name)
    regions = ["torso_link", "left_elbow_link", "head_link"]
    regions += ["left_knee_link"] if name in LEGGED else ["base_link"]
    regions += ["left_hand_thumb_link"] if name != "tall" else []
    colours = {tuple(m.geom_rgba[m.body_geomadr[m.body(b).id]]) for b in regions}
    assert len(colours) == len(regions)
    assert np.all(m.geom_rgba[:, 3] > 0), "every geom is visible to a camera"


def test_a_stand_target_outside_its_joint_range_is_refused():
    from hexjax.embodiment.builtin import _scene

    spec = builtin.BUILTINS["tall"].build_spec()
    with pytest.raises(RobotModelError, match="left_knee_joint.*outside its range"):
        _scene.add_stand_key(spec, {"left_knee_joint": 3.0}, "floating_base", ["left_foot_0"])


@pytest.mark.parametrize("name", NAMES)
def test_one_servo_per_joint_named_as_the_joint(name):
    module = builtin.BUILTINS[name]
    m = _model(name)
    assert m.nu == len(_joints(module)) + len(module.BASE_JOINTS)
    for joint in _joints(module):
        act = m.actuator(joint)
        jid = m.joint(joint).id
        assert act.trnid[0] == jid
        kp, kv = act.gainprm[0], -act.biasprm[2]
        assert kp > 0 and act.biasprm[1] == -kp and kv > 0, f"{joint}: not a PD position servo"
        assert act.ctrllimited[0] and act.forcelimited[0]
        np.testing.assert_array_equal(act.ctrlrange, m.jnt_range[jid])
        lo, hi = act.forcerange
        assert lo == -hi and hi > 0
        assert m.jnt_limited[jid] and m.dof_armature[m.jnt_dofadr[jid]] > 0
    max_speed = {"base_x": 1.5, "base_y": 1.5, "base_yaw": 2.0}  # m/s, m/s, rad/s
    for joint in module.BASE_JOINTS:
        act = m.actuator(joint)
        assert act.biasprm[1] == 0 and act.biasprm[2] == -act.gainprm[0] < 0, "velocity servo"
        assert 0.5 <= act.ctrlrange[1] == -act.ctrlrange[0] <= max_speed[joint]


@pytest.mark.parametrize("name", NAMES)
def test_mass_and_height_are_realistic(name):
    (mass_lo, mass_hi), (height_lo, height_hi) = REALISTIC[name]
    m, d = _stand(name)
    assert mass_lo <= m.body_subtreemass[0] <= mass_hi
    _, high = _geom_z_extent(m, d)
    assert height_lo <= high.max() <= height_hi
    # Every moving body has mass, and a valid inertia (MuJoCo would refuse to compile otherwise).
    assert np.all(m.body_mass[1:] > 0)


@pytest.mark.parametrize("name", NAMES)
def test_stand_keyframe_rests_on_the_floor_inside_joint_limits(name):
    module = builtin.BUILTINS[name]
    m, d = _stand(name)
    low, _ = _geom_z_extent(m, d)
    assert abs(low.min()) < 1e-3, "the lowest point of the robot must touch z = 0"
    for joint in _joints(module):
        lo, hi = m.joint(joint).range
        assert lo <= _qpos(m, d, joint) <= hi, joint
        assert d.ctrl[m.actuator(joint).id] == pytest.approx(_qpos(m, d, joint))
    for joint in module.BASE_JOINTS:
        assert d.ctrl[m.actuator(joint).id] == 0.0
    if name in LEGGED:
        for side in ("left", "right"):
            assert abs(d.site(module.SITES[f"{side}_foot"]).xpos[2]) < 1e-3
            assert _qpos(m, d, f"{side}_knee_joint") > 0.1, "knees slightly bent"
            foot = m.site_bodyid[m.site(f"{side}_foot").id]
            assert d.xmat[foot][8] > 0.999, "feet flat on the floor"
    else:
        assert abs(d.site(module.SITES["base"]).xpos[2]) < 1e-3


@pytest.mark.parametrize("name", NAMES)
def test_only_soles_and_knees_touch_only_the_floor(name):
    m = _model(name)
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    floor = m.geom("floor").id
    expected = {f"{side}_foot_{i}" for side in ("left", "right") for i in range(4)}
    expected |= {"left_knee", "right_knee"}  # the half-kneel rests on a knee
    pairs = {frozenset((int(a), int(b))) for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)}
    assert all(floor in pair for pair in pairs)
    soles = {m.geom(g).name for pair in pairs for g in pair if g != floor}
    assert soles == (expected if name in LEGGED else {"base_bottom"})


@pytest.mark.parametrize("name", NAMES)
def test_pd_servos_hold_the_stand_pose_for_two_seconds(name):
    module = builtin.BUILTINS[name]
    m, d = _stand(name)
    root = m.body("pelvis" if name in LEGGED else "torso_link").id
    height0, xy0 = d.xpos[root, 2], d.xpos[root, :2].copy()
    joints = m.key("stand").qpos.copy()
    for _ in range(round(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
        assert d.xpos[root, 2] > 0.8 * height0, f"{name} fell at t={d.time:.2f} s"
    assert d.xmat[root][8] > 0.99, "the root stays upright"
    assert np.linalg.norm(d.xpos[root, :2] - xy0) < 0.05, "and does not walk off"
    adr = [m.joint(j).qposadr[0] for j in _joints(module)]
    assert np.abs(d.qpos[adr] - joints[adr]).max() < 0.15
    if name in LEGGED:
        contacts = {m.geom(d.contact[i].geom[k]).name for i in range(d.ncon) for k in (0, 1)}
        assert contacts <= {"floor"} | {
            f"{s}_foot_{i}" for s in ("left", "right") for i in range(4)
        }
        assert d.ncon == 8, "both feet flat: all eight sole spheres in contact"
    else:
        assert d.ncon == 0, "the chassis never reaches the floor"


@pytest.mark.parametrize("name", LEGGED)
def test_legs_bend_the_human_way(name):
    m, d = _posed(name)
    foot0 = d.site("left_foot").xpos.copy()
    knee = m.body("left_knee_link").id
    m, d = _posed(name, left_knee_joint=1.0)
    assert d.site("left_foot").xpos[0] < d.xpos[knee, 0] - 0.1, "knee flexion moves the foot back"
    m, d = _posed(name, left_hip_pitch_joint=-1.0)
    assert d.site("left_foot").xpos[0] > foot0[0] + 0.2, "negative hip pitch swings the leg forward"
    m, d = _posed(name, left_hip_roll_joint=0.3)
    assert d.site("left_foot").xpos[1] > foot0[1] + 0.05, "positive left hip roll abducts"
    m, d = _posed(name, right_hip_roll_joint=-0.3)
    assert d.site("right_foot").xpos[1] < -foot0[1] - 0.05, "mirrored on the right"
    assert m.joint("left_hip_roll_joint").range[1] == -m.joint("right_hip_roll_joint").range[0]


@pytest.mark.parametrize("name", NAMES)
def test_arms_and_head_move_the_human_way(name):
    m, d = _posed(name, left_shoulder_pitch_joint=0.0, left_elbow_joint=0.0)
    elbow = m.body("left_elbow_link").id
    assert d.site("left_hand").xpos[0] > d.xpos[elbow, 0] + 0.1, "elbow 0: forearm points forward"
    m, d = _posed(name, left_shoulder_pitch_joint=0.0, left_elbow_joint=1.5)
    assert d.site("left_hand").xpos[2] < d.xpos[elbow, 2] - 0.1, "elbow pi/2: arm hangs straight"
    hand_low = d.site("left_hand").xpos.copy()
    m, d = _posed(name, left_shoulder_pitch_joint=-1.5, left_elbow_joint=1.5)
    assert d.site("left_hand").xpos[0] > hand_low[0] + 0.2, "negative shoulder pitch raises forward"
    m, d = _posed(name, left_shoulder_roll_joint=1.0, left_elbow_joint=1.5)
    assert d.site("left_hand").xpos[1] > hand_low[1] + 0.1, "positive left shoulder roll abducts"
    camera = d.cam("head_camera").xmat.reshape(3, 3)
    np.testing.assert_allclose(-camera[:, 2], [1, 0, 0], atol=1e-6)  # looks forward (-z axis)
    np.testing.assert_allclose(camera[:, 1], [0, 0, 1], atol=1e-6)  # image up is world up
    if "head" in builtin.BUILTINS[name].PARTS:
        m, d = _posed(name, head_pitch_joint=0.5, head_yaw_joint=0.5)
        view = -d.cam("head_camera").xmat.reshape(3, 3)[:, 2]
        assert view[2] < -0.3 and view[1] > 0.2, "pitch > 0 looks down, yaw > 0 looks left"


@pytest.mark.parametrize("name", ("compact", "wheeled"))
def test_grippers_close_and_their_pads_feel_it(name):
    """Positive finger angles close the hand; with a finger-finger pair the pads read force."""
    spec = builtin.BUILTINS[name].build_spec()
    spec.add_pair(geomname1="left_hand_thumb", geomname2="left_hand_index", condim=3)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    tips = [m.geom(f"left_hand_{f}").id for f in ("thumb", "index")]
    gap0 = np.linalg.norm(np.subtract(*d.geom_xpos[tips]))
    assert np.all(d.sensor("left_hand_touch_0").data == 0)
    for finger in ("thumb", "index"):
        d.ctrl[m.actuator(f"left_hand_{finger}_0_joint").id] = 0.5
    for _ in range(250):
        mujoco.mj_step(m, d)
    assert np.linalg.norm(np.subtract(*d.geom_xpos[tips])) < gap0
    for i in (0, 1):
        assert d.sensor(f"left_hand_touch_{i}").data[0] > 0.5, "pad i feels the other finger"
        assert d.sensor(f"right_hand_touch_{i}").data[0] == 0.0


def test_wheeled_base_follows_velocity_commands_and_clamps_them():
    m, d = _stand("wheeled")
    d.ctrl[m.actuator("base_x").id] = 0.8
    d.ctrl[m.actuator("base_yaw").id] = 3.0  # beyond the 1.5 rad/s limit: clamped
    for _ in range(500):
        mujoco.mj_step(m, d)
    assert d.qvel[m.joint("base_x").dofadr[0]] == pytest.approx(0.8, rel=0.05)
    assert d.qvel[m.joint("base_yaw").dofadr[0]] == pytest.approx(1.5, rel=0.05)
    assert abs(d.site("base").xpos[2]) < 1e-9, "the base stays on the floor"


def test_mjx_holds_compact_standing_for_half_a_second():
    m, d = _stand("compact")
    mx, dx = mjx.put_model(m), mjx.put_data(m, d)
    height0 = float(d.qpos[2])
    steps = round(0.5 / m.opt.timestep)

    @jax.jit
    def rollout(dx):
        def step(dx, _):
            dx = mjx.step(mx, dx)
            return dx, dx.qpos[2]

        return jax.lax.scan(step, dx, None, length=steps)

    dx, heights = rollout(dx)
    heights = np.asarray(heights)
    for _ in range(steps):
        mujoco.mj_step(m, d)
    assert np.all(heights > 0.95 * height0)
    assert abs(heights[-1] - d.qpos[2]) < 0.01, "MJX and C MuJoCo agree on the stand"
