"""The hierarchical rollout (VLA -> actions -> task env with camera) on the CPU, tiny sizes."""

import jax
import numpy as np
import pytest
import tiny_vla

from hexjax import rollout
from hexjax.errors import ConfigError
from hexjax.sim.tasks import registry
from hexjax.sim.tasks.base import TaskConfig
from hexjax.vla.program import baked_bytes


def test_blend_ramps_arm_and_hand_targets_only():
    env = registry.make_env("mirror_pose", "compact")
    w = np.asarray(rollout.blend_weights(env, 4, 2))
    arm = env.embodiment.actuator_ids(env.embodiment.parts["left_arm"])
    head = env.embodiment.actuator_ids(env.embodiment.parts["head"])
    np.testing.assert_allclose(w[:, arm[0]], [0.5, 1.0, 1.0, 1.0])
    assert np.all(w[:, head] == 1.0)
    assert np.all(np.asarray(rollout.blend_weights(env, 3, 0)) == 1.0)


def test_bad_pairings_are_refused():
    vla = tiny_vla.vla()
    with pytest.raises(ConfigError, match="TaskConfig"):
        vla.check(registry.make_env("mirror_pose", "compact"))  # no camera
    with pytest.raises(ConfigError, match="trained on compact, not 'tall'.*--robot compact"):
        vla.check(registry.make_env("mirror_pose", "tall", TaskConfig(camera=vla.camera())))
    with pytest.raises(ConfigError, match="replan_every"):
        rollout.RolloutConfig(replan_every=0)


def test_jit_rollout_passes_the_parameters_to_the_program():
    vla = tiny_vla.vla(replan_every=1)
    env = registry.make_env("walk_stop", "compact", TaskConfig(camera=vla.camera()))
    key = jax.random.key(0)
    run = rollout.jit_rollout(env, vla, n_envs=1, steps=1)
    traced = run.func.trace(*run.args, key)  # (partial of the jitted program, params bound)
    leaves = {id(x) for x in jax.tree.leaves(vla.params)}
    assert not any(id(c) in leaves for c in traced.jaxpr.consts)
    # what a jitted closure over the policy would have compiled in
    closure = jax.jit(lambda k: rollout.rollout(env, vla, k, n_envs=1, steps=1)).trace(key)
    weights = sum(x.nbytes for x in jax.tree.leaves(vla.params))
    assert baked_bytes(closure) - baked_bytes(traced) >= weights


@pytest.mark.slow
def test_rollout_runs_policy_physics_and_camera_in_one_jit():
    vla = tiny_vla.vla(replan_every=3, blend_steps=2)
    env = registry.make_env("mirror_pose", "compact", TaskConfig(camera=vla.camera()))
    run = rollout.jit_rollout(env, vla, n_envs=2, steps=5, record=True)
    final, trace = run(jax.random.key(1))
    trace = jax.device_get(trace)
    assert trace["stage"].shape == (5, 2) and trace["image"].shape == (5, 2, 32, 32, 3)
    assert np.all(np.isfinite(trace["qpos"]))
    # the policy drives the arms: executed targets leave the stand pose
    arm = env.embodiment.actuator_ids(env.embodiment.parts["left_arm"])
    executed = trace["action"][:, :, 0, : len(arm)]  # (T, B, J) left-arm targets
    stand = env.embodiment.default_ctrl[arm]
    assert np.abs(executed - stand).max() > 1e-3
    # the history cache filled one slot per chunk; same key, same episode
    _, again = run(jax.random.key(1))
    np.testing.assert_array_equal(jax.device_get(again)["qpos"], trace["qpos"])
    result = rollout.outcomes(final, trace)
    assert result["success"].shape == result["fell"].shape == result["reached"].shape == (2,)
    assert np.array_equal(result["reached"], trace["stage"].max(axis=0))
