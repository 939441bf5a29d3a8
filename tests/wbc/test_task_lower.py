"""A whole-body controller under a task env (``hexjax.sim.tasks.lower``): the legs of the
hierarchy. Controllers here hold constant policies (no trained checkpoint is needed to check the
wiring); the physics run is slow-marked (two MJX programs compile)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_skills import _controller

from hexjax.errors import ConfigError
from hexjax.sim.tasks import locomotion, registry
from hexjax.sim.tasks.base import TaskAction, TaskConfig
from hexjax.sim.tasks.lower import ControllerLegs
from hexjax.wbc.controller import WholeBodyController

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
