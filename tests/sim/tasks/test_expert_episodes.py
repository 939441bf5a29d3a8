"""Every task of the suite solved by its scripted expert in MJX (compact, 2 envs, one jitted
rollout each; box_convey also on h1_2, on the released G1 controllers and, with far tables, on
the released compact ones). Slow: each task compiles its own program (several minutes on a
2-core CPU).

Mirror pose and pour have their expert tests in ``test_experts.py`` (with the camera on).
"""

from pathlib import Path

import jax
import numpy as np
import pytest

from hexjax.sim.tasks import experts, registry
from hexjax.sim.tasks.base import TaskConfig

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


CKPTS = Path(__file__).resolve().parents[3] / "ckpts"


@pytest.mark.slow
@pytest.mark.parametrize(
    "robot, controllers, variant",
    [
        ("h1_2", None, "default"),
        ("g1", CKPTS / "g1", "default"),
        ("compact", CKPTS / "compact", "far"),
    ],
    ids=["h1_2-kinematic", "g1-released-controllers", "compact-released-controllers-far"],
)
def test_box_convey_on_other_legs(robot, controllers, variant):
    """The box convey's failures seen off compact's kinematic base: on h1_2's kinematic base the
    hands let the box go as the robot rose; on the released G1 controllers the squat before the
    put-down took the box off the table's edge; the released compact controllers, which turn and
    walk slower than any other legs, never reached a far table in a 15 s episode (0 of 4; it is 21
    s now)."""
    env = registry.make_env(
        "box_convey", robot, TaskConfig(variant=variant), controllers=controllers
    )
    run = jax.jit(lambda k: experts.rollout(env, experts.make(env), k, N_ENVS))
    final, _ = jax.device_get(run(jax.random.PRNGKey(0)))
    assert not np.any(np.asarray(final.done)), "the robot fell or physics failed"
    assert _every_stage_latched(final.info["task"])


@pytest.mark.slow
def test_bring_pack_on_the_released_compact_controllers():
    """The packing expert on the trained compact legs: under the expert's turn (the base held at
    its start) the compact walk turned clockwise at a third of its anticlockwise rate, and a turn
    back the short (clockwise) way with the box ran out of time and ended in a fall as the box
    was set down (0 of 128 solved)."""
    env = registry.make_env("bring_pack", "compact", controllers=CKPTS / "compact")
    run = jax.jit(lambda k: experts.rollout(env, experts.make(env), k, N_ENVS))
    final, _ = jax.device_get(run(jax.random.PRNGKey(0)))
    assert not np.any(np.asarray(final.done)), "the robot fell or physics failed"
    assert np.all(np.asarray(final.info["task"].success)), "the expert failed an episode"
