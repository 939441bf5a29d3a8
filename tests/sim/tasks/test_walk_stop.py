"""Walk-and-stop task: the crosser's motion, predicates on hand-built features, the episode draws,
the variants (C MuJoCo scenes only). The expert episode is in test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import registry
from hexjax.sim.tasks import walk_stop as ws


@pytest.fixture(scope="module")
def task():
    return registry.make("walk_stop", "compact")


def _carry(kind=0, side=1.0, **kw):
    base = dict(
        goal=jnp.array([4.0, 0.0]), kind=jnp.asarray(kind, jnp.int32), line_x=jnp.asarray(2.5),
        side=jnp.asarray(side), speed=jnp.asarray(0.8), cross_t=jnp.asarray(4.0),
        last_xy=jnp.zeros(2), walked=jnp.zeros((), bool), stopped=jnp.zeros((), bool),
        reached=jnp.zeros((), bool), violated=jnp.zeros((), bool),
    )  # fmt: skip
    base.update({k: jnp.asarray(v) for k, v in kw.items()})
    return ws.Carry(**base)


def _feats(carry, x, speed, t):
    robot = jnp.array([x, 0.0])
    return ws.Features(
        robot=robot, speed=jnp.asarray(speed), crosser=ws.crosser_xy(carry, jnp.asarray(t)),
        t=jnp.asarray(t),
    )  # fmt: skip


def test_crosser_waits_crosses_and_leaves():
    for side in (1.0, -1.0):
        carry = _carry(side=side, cross_t=6.0)
        before, on_path, after = (ws.crosser_xy(carry, jnp.asarray(t)) for t in (0.0, 6.0, 20.0))
        np.testing.assert_allclose(before, [2.5, -side * ws.FAR])
        np.testing.assert_allclose(on_path, [2.5, 0.0])
        np.testing.assert_allclose(after, [2.5, side * ws.FAR])
        half = ws.crosser_xy(carry, jnp.asarray(6.5))  # 0.8 m/s for 0.5 s
        np.testing.assert_allclose(half[1], side * 0.4, atol=1e-6)


def _run(task, carry, plan):
    """Feed (x, speed, t) triples through update; returns the carry and the stages seen."""
    stages = []
    for x, speed, t in plan:
        feats = _feats(carry, x, speed, t)
        carry = task.update(carry, feats)
        stages.append(int(task.stage(feats, carry)))
    return carry, feats, stages


def test_stopping_for_the_crosser_then_reaching_the_goal_succeeds(task):
    plan = [(0.5, 0.7, 1.0), (1.3, 0.0, 3.0), (1.3, 0.0, 4.0), (1.3, 0.0, 5.5), (2.5, 0.7, 7.0),
            (3.9, 0.5, 9.0)]  # fmt: skip
    carry, feats, stages = _run(task, _carry(), plan)
    assert stages == [0, 1, 1, 2, 2, 3]
    assert bool(task.success(feats, carry)) and not bool(carry.violated)


def test_walking_into_the_crosser_fails_even_at_the_goal(task):
    plan = [(0.5, 0.7, 1.0), (2.5, 0.7, 4.1), (3.9, 0.7, 6.0)]  # at the line as it crosses
    carry, feats, stages = _run(task, _carry(), plan)
    assert bool(carry.violated) and bool(carry.reached)
    assert not bool(task.success(feats, carry))
    assert 1 not in stages  # it never stopped


def test_clearance_depends_on_the_crosser(task):
    # 0.85 m from the crosser's centre: clear of a person (0.3 + 0.5), too close to a cart.
    for kind, bad in ((0, False), (1, True)):
        carry = _carry(kind=kind)
        feats = ws.Features(
            robot=jnp.array([2.5 - 0.85, 0.0]), speed=jnp.zeros(()),
            crosser=jnp.array([2.5, 0.0]), t=jnp.asarray(4.0),
        )  # fmt: skip
        assert bool(task.update(carry, feats).violated) == bad


def test_not_reaching_the_goal_fails(task):
    carry, feats, _ = _run(task, _carry(), [(0.5, 0.7, 1.0), (3.5, 0.7, 9.0)])
    assert not bool(carry.violated) and not bool(task.success(feats, carry))


def test_standing_before_walking_is_not_a_stop(task):
    carry, _, stages = _run(task, _carry(), [(0.0, 0.0, 0.0), (0.0, 0.0, 3.5)])
    assert stages == [0, 0] and not bool(carry.stopped)


def test_episode_draws_force_a_stop(task):
    """A robot walking at the nominal speed reaches its stop line before the crosser passes."""
    d = mjx.make_data(task.scene.embodiment.mj_model)
    p = task.params
    kinds = set()
    for seed in range(8):
        d2, carry = task.init(jax.random.PRNGKey(seed), d)
        goal_x = float(carry.goal[0])
        assert p.goal_distance[0] <= goal_x <= p.goal_distance[1]
        assert p.cross_line[0] <= float(carry.line_x) <= goal_x - p.cross_line[1]
        stop_x = float(carry.line_x - ws.danger_radius(carry, p.clearance))
        t_stop = (stop_x - float(task._start_xy[0])) / p.nominal_speed
        at_stop = ws.Features(
            robot=jnp.array([stop_x, 0.0]), speed=jnp.zeros(()),
            crosser=ws.crosser_xy(carry, jnp.asarray(t_stop)), t=jnp.asarray(t_stop),
        )  # fmt: skip
        assert not bool(ws.passed(at_stop, carry, p.clearance))
        np.testing.assert_allclose(d2.mocap_pos[task._goal, :2], carry.goal, atol=1e-6)
        active = np.asarray(d2.mocap_pos[task._crossers[int(carry.kind)]])
        assert abs(active[0] - float(carry.line_x)) < 1e-6
        kinds.add(int(carry.kind))
    assert kinds == {0, 1}


@pytest.mark.parametrize("variant,kind", [("person", 0), ("cart", 1)])
def test_one_kind_variants_draw_only_that_kind(variant, kind):
    t = registry.make("walk_stop", "compact", variant)
    d = mjx.make_data(t.scene.embodiment.mj_model)
    for seed in range(4):
        assert int(t.init(jax.random.PRNGKey(seed), d)[1].kind) == kind
