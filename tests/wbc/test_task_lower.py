"""A whole-body controller under a task env (``hexjax.sim.tasks.lower``): the legs of the
hierarchy. Controllers here hold constant policies (no trained checkpoint is needed to check the
wiring); the physics run is slow-marked (two MJX programs compile)."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from test_skills import _controller

from hexjax import embodiment
from hexjax.errors import ConfigError
from hexjax.sim.tasks import locomotion, registry
from hexjax.sim.tasks.base import TaskAction, TaskConfig
from hexjax.sim.tasks.experts.program import base_tolerance
from hexjax.sim.tasks.lower import ControllerLegs, _check_robot_first
from hexjax.vla.program import dot_precisions
from hexjax.wbc.controller import WholeBodyController
from hexjax.wbc.skills.command import make_command

FREE_LEGS = TaskConfig(kinematic_base=False)


def test_the_kinematic_base_and_a_controller_exclude_each_other():
    controller, _ = _controller()
    with pytest.raises(ConfigError, match="kinematic_base=False"):
        registry.make_env("mirror_pose", "compact", TaskConfig(), lower=controller)


def test_a_controller_of_another_robot_is_refused():
    controller, _ = _controller()  # compact
    scene = registry.make("mirror_pose", "tall").scene.embodiment
    with pytest.raises(ConfigError, match="compact"):
        ControllerLegs(controller, scene)


def test_a_task_refuses_a_controller_without_a_skill_it_uses():
    full, _ = _controller()
    stand = WholeBodyController({"stand": full.envs[0]}, {"stand": full.policies[0]})
    with pytest.raises(ConfigError, match="no walk.*--skill walk"):
        registry.make_env("walk_stop", "compact", FREE_LEGS, lower=stand)
    env = registry.make_env("mirror_pose", "compact", FREE_LEGS, lower=stand)  # stands only
    assert env.lower.controller.modes == ("stand",)


def test_experts_end_base_moves_looser_on_trained_controllers():
    """A walking robot sways as it steps: on a controller the experts' base tolerances are the
    stepping ones, on the kinematic base the rigid ones (the envs are built, not compiled)."""
    controller, _ = _controller()
    stepping = registry.make_env("human_assistant", "compact", FREE_LEGS, lower=controller)
    rigid = registry.make_env("human_assistant", "compact")
    assert base_tolerance(stepping, 0.03, 0.06) == 0.06
    assert base_tolerance(rigid, 0.03, 0.06) == 0.03


def test_a_task_step_on_a_controller_runs_every_product_at_highest_precision():
    """The controller's observations and policies run inside the task env's step, and its
    physics through the stand env's: all of it float32 on a TF32 GPU too (traced only)."""
    controller, _ = _controller()
    env = registry.make_env("mirror_pose", "compact", FREE_LEGS, lower=controller)
    state = jax.eval_shape(env.reset, jax.random.key(0))
    act = TaskAction(jnp.zeros(env.sys.nu), env.stand_command)
    counts = dot_precisions(jax.make_jaxpr(env.step_targets)(state, act).jaxpr)
    assert counts["HIGHEST"] > 0 and set(counts) == {"HIGHEST"}, counts


def _frame(m, qpos, qvel):
    """The fields a skill observation reads, from C MuJoCo (no MJX compile)."""
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    fields = ("qpos", "qvel", "site_xpos", "sensordata", "subtree_com")
    return SimpleNamespace(
        **{f: jnp.asarray(getattr(d, f)) for f in fields},
        site_xmat=jnp.asarray(d.site_xmat).reshape(-1, 3, 3),
    )


def test_the_skill_observation_reads_the_robot_alike_in_a_task_scene():
    """A task scene appends its props' coordinates to the robot's; the skill observation of a
    robot in the scene must equal that of the robot alone in the same state."""
    controller, emb = _controller()
    skill = controller.envs[0]
    scene = registry.make("pour", "compact").scene.embodiment.mj_model  # props with joints
    robot = emb.mj_model
    assert scene.nq > robot.nq
    rng = np.random.default_rng(0)
    qpos = scene.qpos0.copy()
    qpos[: robot.nq] = emb.default_qpos + rng.uniform(-0.1, 0.1, robot.nq)
    qpos[3:7] /= np.linalg.norm(qpos[3:7])  # a tilted root
    qvel = rng.normal(size=scene.nv)  # the props move too
    info = controller.init(make_command(emb, "stand"), jax.random.key(0)).info
    np.testing.assert_allclose(
        np.asarray(skill._observation(_frame(scene, qpos, qvel), info)),
        np.asarray(skill._observation(_frame(robot, qpos[: robot.nq], qvel[: robot.nv]), info)),
        atol=1e-5,
    )


def test_a_scene_that_moves_the_robots_coordinates_is_refused():
    robot = registry.make("pour", "compact").scene.embodiment.mj_model  # the scene as "robot"
    with pytest.raises(ConfigError, match="robot first"):
        _check_robot_first(robot, embodiment.load("compact").mj_model)


def test_controllers_from_a_folder_without_skills_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="holds no skill folder"):
        registry.make_env("mirror_pose", "compact", controllers=tmp_path)


@pytest.mark.slow
def test_controller_drives_legs_and_arms_high_level_drives_hands_and_head():
    controller, emb = _controller()
    env = registry.make_env("mirror_pose", "compact", FREE_LEGS, lower=controller)
    state = jax.jit(env.reset)(jax.random.key(0))
    targets = env._default_ctrl + 0.05  # every joint 0.05 rad off its stand target
    walk = locomotion.command(1, jnp.array([0.3, 0.0, 0.0]), env._stand_height)
    act = TaskAction(targets, walk)
    step = jax.jit(env.step_targets)
    lower = env.lower
    expected, _ = jax.jit(lower.apply)(
        state.info["task"].lower, state.pipeline_state, walk, targets
    )
    state = step(state, act)
    applied = np.asarray(state.info["task"].ctrl)
    lo, hi = env._ctrl_lo, env._ctrl_hi
    np.testing.assert_allclose(applied, np.clip(np.asarray(expected), lo, hi), atol=1e-5)
    hands_head = lower.direct_act
    np.testing.assert_allclose(applied[hands_head], np.clip(targets, lo, hi)[hands_head], atol=1e-6)
    legs = emb.actuator_ids(emb.parts["left_leg"])
    assert np.abs(applied[legs] - np.asarray(targets)[legs]).max() > 1e-3  # not the high level's
    assert int(state.info["task"].lower.active) == 1  # the walk skill is driving
    for _ in range(3):
        state = step(state, act)
    assert np.isfinite(np.asarray(state.pipeline_state.qpos)).all()
    assert int(state.info["task"].lower.info.step) == 4
