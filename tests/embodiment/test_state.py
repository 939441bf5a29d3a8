"""Canonical state packing: per-part round trips, absent-part masks, batch == single."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.embodiment import MAX_PART_ACTION_DIM, PART_INDEX, state

ROBOTS = ["compact", "wheeled", "g1", "h1"]


def _random_data(emb, seed):
    m = emb.mj_model
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    for j in range(m.njnt):
        if m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-1.0, 1.0)
            d.qpos[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
    d.qvel[:] = rng.normal(size=m.nv)
    mujoco.mj_forward(m, d)
    return d


@pytest.mark.parametrize("name", ROBOTS)
def test_joint_parts_round_trip(name):
    emb = embodiment.load(name)
    lay = state.layout(emb)
    d = _random_data(emb, 0)
    ps = state.read_data(lay, d)
    m = emb.mj_model
    for part, joints in emb.parts.items():
        if part == "others":
            continue
        row = np.asarray(ps.values[PART_INDEX[part]])
        n = len(joints)
        for k, joint in enumerate(joints):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
            assert row[k] == pytest.approx(d.qpos[m.jnt_qposadr[jid]], abs=1e-6)
            assert row[n + k] == pytest.approx(d.qvel[m.jnt_dofadr[jid]], abs=1e-6)
        assert np.asarray(ps.mask[PART_INDEX[part]]).sum() == 2 * n
        assert bool(ps.present[PART_INDEX[part]]) == (n > 0)


@pytest.mark.parametrize("name", ROBOTS)
def test_absent_parts_are_masked_not_zero_filled(name):
    emb = embodiment.load(name)
    ps = state.read_data(state.layout(emb), _random_data(emb, 1))
    for part, dim in emb.state_dims.items():
        i = PART_INDEX[part]
        assert bool(ps.present[i]) == (dim > 0)
        assert int(np.asarray(ps.mask[i]).sum()) == dim
        assert np.all(np.asarray(ps.values[i])[~np.asarray(ps.mask[i])] == 0)


def test_others_reads_gravity_gyro_and_tactile():
    emb = embodiment.load("compact")
    m = emb.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    d.qvel[3:6] = [0.3, -0.2, 0.1]  # body-frame angular velocity of the free joint
    mujoco.mj_forward(m, d)
    others = np.asarray(state.read_data(state.layout(emb), d).values[PART_INDEX["others"]])
    imu = d.site_xmat[emb.site_id("imu")].reshape(3, 3)
    np.testing.assert_allclose(others[:3], imu.T @ np.array([0, 0, -1.0]), atol=1e-6)
    np.testing.assert_allclose(others[3:6], d.sensordata[emb.sensor_adr("imu_gyro")], atol=1e-6)
    assert emb.state_dims["others"] == 6 + len(emb.tactile) and len(emb.tactile) > 0


def test_wheeled_base_velocity_is_in_the_base_frame():
    emb = embodiment.load("wheeled")
    m = emb.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    yaw, dof = emb.qpos_adr(["base_yaw"])[0], emb.dof_adr(list(emb.base_joints))
    d.qpos[yaw] = np.pi / 2
    d.qvel[dof] = [0.0, 1.0, 0.5]  # world +y while facing +y: forward in the base frame
    mujoco.mj_forward(m, d)
    others = np.asarray(state.read_data(state.layout(emb), d).values[PART_INDEX["others"]])
    np.testing.assert_allclose(others[6:9], [1.0, 0.0, 0.5], atol=1e-6)


@pytest.mark.parametrize("name", ROBOTS)
def test_actions_round_trip_through_ctrl(name):
    emb = embodiment.load(name)
    lay = state.layout(emb)
    nu = emb.mj_model.nu
    ctrl = jnp.asarray(np.random.default_rng(2).normal(size=nu), jnp.float32)
    actions = state.ctrl_to_actions(lay, ctrl)
    assert actions.shape == (9, MAX_PART_ACTION_DIM)
    np.testing.assert_array_equal(state.actions_to_ctrl(lay, actions), ctrl)
    mask = state.action_mask(lay)
    assert mask.sum() == nu
    assert np.all(np.asarray(actions)[~mask] == 0)
    for part, dim in emb.action_dims.items():
        assert mask[PART_INDEX[part]].sum() == dim


def test_batch_and_single_agree():
    emb = embodiment.load("g1")
    lay = state.layout(emb)
    datas = [_random_data(emb, s) for s in range(3)]
    stack = lambda f: jnp.stack([jnp.asarray(f(d)) for d in datas])  # noqa: E731
    args = (
        stack(lambda d: d.qpos),
        stack(lambda d: d.qvel),
        stack(lambda d: d.site_xmat.reshape(-1, 3, 3)),
        stack(lambda d: d.sensordata),
    )
    batched = state.read_state(lay, *args)
    vmapped = jax.vmap(lambda *a: state.read_state(lay, *a))(*args)
    assert batched.values.shape == (3, 9, 32) and batched.present.shape == (3, 9)
    for i, d in enumerate(datas):
        single = state.read_data(lay, d)
        np.testing.assert_allclose(batched.values[i], single.values, atol=1e-6)
        np.testing.assert_allclose(vmapped.values[i], single.values, atol=1e-6)
        np.testing.assert_array_equal(batched.mask[i], single.mask)
