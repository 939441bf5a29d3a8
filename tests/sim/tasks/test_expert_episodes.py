"""Every task of the suite solved by its scripted expert in MJX (compact, 2 envs, one jitted
rollout each). Slow: each task compiles its own program (several minutes on a 2-core CPU).

Mirror pose and pour have their expert tests in ``test_experts.py`` (with the camera on).
"""

import jax
import numpy as np
import pytest

from hexjax.sim.tasks import experts, registry

N_ENVS = 2


def _wrong_container(info):
    return not np.any(np.asarray(info.carry.wrong))


def _no_violation(info):
    return not np.any(np.asarray(info.carry.violated))


def _every_stage_latched(info):
    return bool(np.all(np.asarray(info.carry.stage_done)))


# What each task must also show beyond success (its own latches, on the final task info).
EXTRA = {
    "human_assistant": None,
    "walk_stop": _no_violation,  # never closer than the safety distance to the crosser
    "kneel_pick": None,
    "tidy_table": _wrong_container,  # nothing released in the wrong container
    "bring_pack": None,
    "box_convey": _every_stage_latched,  # the four reported stages, each latched
}


@pytest.mark.slow
@pytest.mark.parametrize("task", list(EXTRA))
def test_expert_solves_the_task(task):
    env = registry.make_env(task, "compact")
    expert = experts.make(env)
    run = jax.jit(lambda k: experts.rollout(env, expert, k, N_ENVS))
    final, rec = jax.device_get(run(jax.random.PRNGKey(0)))
    info = final.info["task"]
    assert np.all(np.isfinite(rec["qpos"])), "physics went non-finite"
    assert not np.any(np.asarray(final.done)), "the robot fell or physics failed"
    assert np.all(np.asarray(info.success)), "the expert failed an episode"
    # success is latched and comes last; every stage is visited in order from the first
    assert np.all(rec["success"][-1]) and not np.any(rec["success"][0])
    assert rec["stage"][0].max() == 0
    assert set(np.unique(rec["stage"])) == set(range(len(env.task.stages)))
    if EXTRA[task] is not None:
        assert EXTRA[task](info), f"{task}: {EXTRA[task].__name__} failed"
