"""MJX: jitted reset/step and scripted-expert episodes (one compile per task, shared).

The default suite runs the mirror-pose expert with the in-graph camera on (tiny images); the pour
expert and make_data are slow-marked (one more MJX compile each, about two minutes here).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexjax.sim import camera
from hexjax.sim.tasks import experts, registry
from hexjax.sim.tasks.base import TaskConfig

N_ENVS = 2
IMAGE = camera.CameraConfig(width=12, height=8)


@functools.cache
def _episode(task: str, robot: str, cam: bool):
    env = registry.make_env(task, robot, TaskConfig(camera=IMAGE if cam else None))
    expert = experts.make(env)
    final, records = jax.jit(lambda k: experts.rollout(env, expert, k, N_ENVS))(
        jax.random.PRNGKey(0)
    )
    return env, jax.device_get(final), jax.device_get(records)


def _check_episode(task, robot, cam):
    env, final, rec = _episode(task, robot, cam)
    assert np.all(np.isfinite(rec["qpos"])), "physics went non-finite"
    assert not np.any(np.asarray(final.done)), "the robot fell or physics failed"
    assert np.all(np.asarray(final.info["task"].success)), "the expert failed an episode"
    # Success is latched and comes at the end of the stages.
    assert np.all(rec["success"][-1]) and not np.any(rec["success"][0])
    stages = rec["stage"]
    assert stages[0].max() == 0
    assert set(np.unique(stages)) == set(range(len(env.task.stages)))
    return env, rec


def test_mirror_pose_expert_episode_with_camera():
    env, rec = _check_episode("mirror_pose", "compact", cam=True)
    assert rec["image"].shape == (env.episode_steps, N_ENVS, 8, 12, 3)
    assert rec["image"].dtype == np.uint8
    assert rec["image"].std() > 5  # a scene, not a blank frame


@pytest.mark.slow
def test_pour_expert_episode():
    _check_episode("pour", "compact", cam=False)


@pytest.mark.slow
def test_brax_step_interface_and_no_nan():
    env = registry.make_env("pour", "wheeled")
    state = jax.jit(env.reset)(jax.random.PRNGKey(1))
    step = jax.jit(env.step)
    for _ in range(3):
        state = step(state, jnp.zeros(env.action_size))
    assert np.all(np.isfinite(np.asarray(state.obs)))
    assert state.obs.shape == (env.observation_size,)
    assert float(state.done) == 0.0


@pytest.mark.slow
def test_make_data_writes_readable_episodes(tmp_path):
    from hexjax import data, make_data

    cfg = make_data.MakeDataConfig(
        task="mirror_pose", robot="compact", episodes=3, batch=2, out=tmp_path,
        image_size=(8, 12), episode_s=1.0,
    )  # fmt: skip
    summary = make_data.run(cfg)
    files = sorted(tmp_path.glob("*.mcap"))
    assert summary["episodes"] == 3 and len(files) == 3
    ep = data.read_episode(files[0])
    assert ep.task == "mirror_pose" and ep.embodiment == "compact"
    assert ep.image.shape == (50, 8, 12, 3)
    assert ep.qpos is not None and ep.qpos.shape[0] == 50
    from hexjax.errors import ConfigError

    with pytest.raises(ConfigError, match="--overwrite"):
        make_data.run(cfg)
    make_data.run(dataclasses.replace(cfg, episodes=1, overwrite=True))
    assert [p.name for p in tmp_path.glob("*.mcap")] == ["mirror_pose_compact_00000.mcap"]


@pytest.mark.parametrize("robot", ["compact", "wheeled"])
def test_mirror_pose_postures_point_along_every_gesture(robot):
    """The solved postures point within a few degrees of each gesture, inside the joint limits
    (the G1-like arms reach straight up only with a bent elbow), and the expert's arm forward
    kinematics agree with MuJoCo's at them but not at the stand pose."""
    import mujoco

    from hexjax.sim.tasks import mirror_pose
    from hexjax.sim.tasks.experts import mirror_pose as expert
    from hexjax.sim.tasks.experts.ik import ArmIK

    env = registry.make_env("mirror_pose", robot)
    emb, m = env.embodiment, env.embodiment.mj_model
    postures = expert.solve_postures(env)  # (G, 2, J)
    ik = ArmIK(emb)
    lo, hi = m.jnt_range[ik.joint].transpose(2, 0, 1)
    d = mujoco.MjData(m)
    for g in range(len(mirror_pose.GESTURES)):
        d.qpos[:] = emb.default_qpos
        for arm in (0, 1):
            d.qpos[ik.qpos_adr[arm]] = postures[g, arm]
        mujoco.mj_kinematics(m, d)
        arm_dir = d.site_xpos[ik.site] - d.xanchor[ik.joint[:, 0]]
        arm_dir /= np.linalg.norm(arm_dir, axis=-1, keepdims=True)
        assert mirror_pose.matches(jnp.asarray(arm_dir), g, 5.0)
        assert not mirror_pose.matches(jnp.asarray(arm_dir), (g + 1) % 3, 25.0)
        assert np.all(postures[g] >= lo) and np.all(postures[g] <= hi)
        stand = mujoco.MjData(m)
        stand.qpos[:] = emb.default_qpos
        mujoco.mj_kinematics(m, stand)
        for arm in (0, 1):
            chain = expert.ArmChain.of(m, ik, arm)
            hand, quat = chain.forward(stand, jnp.asarray(postures[g, arm]))
            np.testing.assert_allclose(hand, d.site_xpos[ik.site[arm]], atol=1e-5)
            assert abs(abs(float(np.dot(quat, d.xquat[ik.body[arm]]))) - 1.0) < 1e-5
            assert np.linalg.norm(stand.site_xpos[ik.site[arm]] - hand) > 0.1


def _view(env, data=None, t_phase=0.0):
    """A program ``View`` of ``data`` (default: the model's initial state) in a phase's
    ``t_phase``-th second, with no task info."""
    from mujoco import mjx

    from hexjax.sim.tasks.experts.program import ExpertCarry, View

    data = mjx.make_data(env.sys) if data is None else data
    carry = ExpertCarry(
        jnp.zeros((), int), jnp.asarray(t_phase), jnp.zeros(env.sys.nu), jnp.zeros(2), jnp.zeros(2)
    )
    return View(data, None, carry, env, jnp.zeros(()))


def test_a_goal_walks_while_its_base_moves_and_keeps_a_named_mode():
    from hexjax.sim.tasks.locomotion import MODES

    stand, walk, kneel = (MODES.index(m) for m in ("stand", "walk", "kneel"))
    view = _view(registry.make_env("walk_stop", "compact"))
    assert int(view.goal().mode) == stand
    assert int(view.goal(velocity=[0.3, 0.0, 0.0]).mode) == walk
    assert int(view.goal(velocity=[0.0, 0.0, 0.5]).mode) == walk  # turning in place
    assert int(view.goal(velocity=[0.03, 0.0, 0.0]).mode) == stand  # below WALK_SPEED
    assert int(view.goal(velocity=[0.3, 0.0, 0.0], mode=kneel).mode) == kneel


def test_settle_waits_for_its_time_and_for_the_base_to_stop():
    from mujoco import mjx

    from hexjax.sim.tasks.experts.program import settle
    from hexjax.sim.tasks.locomotion import MODES

    env = registry.make_env("walk_stop", "compact")
    d = mjx.make_data(env.sys)

    def view(t_phase, vxy):
        qvel = d.qvel.at[:2].set(jnp.asarray(vxy))  # the floating root's world x, y velocity
        return _view(env, d.replace(qvel=qvel), t_phase)

    step = settle(0.4, speed=0.05)
    assert not bool(step(view(0.2, [0.0, 0.0])).done)  # too early
    assert not bool(step(view(0.6, [0.04, 0.04])).done)  # 0.057 m/s: still moving
    assert bool(step(view(0.6, [0.03, -0.03])).done)
    assert int(step(view(0.6, [0.0, 0.0])).mode) == MODES.index("stand")
    timed = settle(0.4, speed=None, mode=MODES.index("walk"))  # steps in place: time only
    assert bool(timed(view(0.6, [0.3, 0.0])).done) and not bool(timed(view(0.2, [0.0, 0.0])).done)
    assert int(timed(view(0.6, [0.0, 0.0])).mode) == MODES.index("walk")


def test_kneel_pick_goes_down_with_the_fingers_at_the_stand_pose_and_opens_them_to_reach():
    env = registry.make_env("kneel_pick", "compact")
    expert = experts.make(env)
    names = [s.name for s in expert.steps]
    spec = env.grasp_spec
    stand = np.asarray(env._default_ctrl)[spec.finger_act]
    assert np.all(stand > spec.finger_lo)  # the stand pose is not the open hand

    def fingers(step: str):
        view = _view(env)
        goal = expert.steps[names.index(step)].fn(view)
        return np.asarray(expert._targets(view, goal, jnp.zeros(env.sys.nu)))[spec.finger_act]

    np.testing.assert_allclose(fingers("kneel"), stand, atol=1e-6)
    np.testing.assert_allclose(fingers("pregrasp_0")[1], spec.finger_lo[1])  # right hand open
