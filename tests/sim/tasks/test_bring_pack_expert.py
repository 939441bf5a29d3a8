"""The bring-and-pack expert's arm goals on hand-built states: the squeeze (and lean) on a held
box, a dropped box left alone, an object kept by the hand that holds it, and the idle hand's
park."""

import types

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import grasp, registry
from hexjax.sim.tasks.experts import bring_pack as bpx
from hexjax.sim.tasks.experts import make
from hexjax.sim.tasks.experts.program import ExpertCarry, View

BOX, BLOCK = 0, 1  # grasp object indices: the box, then the objects in tidy_table.OBJECTS order


@pytest.fixture(scope="module")
def scene():
    env = registry.make_env("bring_pack", "compact")
    m = env.embodiment.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # the scene as built: box behind, block on the left (+y)
    expert = make(env)
    return env, expert, mjx.put_data(m, d)


def _view(env, d, holder):
    spec = env.grasp_spec
    info = types.SimpleNamespace(grasp=grasp.initial(spec).replace(holder=jnp.asarray(holder)))
    carry = ExpertCarry(
        jnp.zeros((), int), jnp.zeros(()), jnp.zeros(env.sys.nu), jnp.zeros(2), d.qpos[:2]
    )
    return View(d, info, carry, env, jnp.zeros(()))


def _goal(expert, step, view):
    return expert.steps[[s.name for s in expert.steps].index(step)].fn(view)


def _with_hands(env, d, hands):
    return d.replace(site_xpos=d.site_xpos.at[env.grasp_spec.hand_site].set(jnp.asarray(hands)))


def test_a_held_box_is_squeezed_through_the_turn_and_a_dropped_one_is_not_chased(scene):
    env, expert, d = scene
    hy = env.task.box_half[1]
    for step in ("turn_back", "settle", "box_over", "box_lower"):
        held = _goal(expert, step, _view(env, d, [2, -1, -1]))
        assert np.all(np.asarray(held.hand_on)), step
        gap = float(jnp.linalg.norm(held.hand[0] - held.hand[1]))
        np.testing.assert_allclose(gap, 2 * (hy - bpx.SQUEEZE), atol=1e-5, err_msg=step)
        np.testing.assert_allclose(float(held.lean), bpx.CARRY_LEAN, err_msg=step)
        dropped = _goal(expert, step, _view(env, d, [-1, -1, -1]))
        assert not np.any(np.asarray(dropped.hand_on)), step


def test_an_object_stays_with_the_hand_that_holds_it(scene):
    env, expert, d = scene
    block = np.asarray(d.xpos[env.task._body[BLOCK]])
    assert block[1] > 0.05  # on the robot's left
    free = _goal(expert, "block_above", _view(env, d, [-1, -1, -1]))
    assert bool(free.hand_on[0])  # the hand on its side goes for it
    # Held by the right hand (carried across the midline): the right hand keeps moving it.
    held = _goal(expert, "block_over", _view(env, d, [-1, 1, -1]))
    assert bool(held.hand_on[1])
    target = np.asarray(held.hand[1])
    box = np.asarray(d.xpos[env.task._body[BOX]])
    assert target[1] < box[1]  # the right-hand slot of the box


def test_the_idle_hand_is_raised_only_below_its_park_height(scene):
    env, expert, d = scene
    box_z = float(d.xpos[env.task._body[BOX]][2])
    hands = np.asarray(d.site_xpos[env.grasp_spec.hand_site]).copy()
    high, low = hands.copy(), hands.copy()
    high[1, 2] = box_z + bpx.PARK_DZ + 0.05
    low[1, 2] = box_z + bpx.PARK_DZ - 0.05
    # The block is on the left: the right hand waits.
    parked = _goal(expert, "block_above", _view(env, _with_hands(env, d, high), [-1, -1, -1]))
    assert not bool(parked.hand_on[1])  # left on its joint targets
    raised = _goal(expert, "block_above", _view(env, _with_hands(env, d, low), [-1, -1, -1]))
    assert bool(raised.hand_on[1])
    np.testing.assert_allclose(raised.hand[1, :2], low[1, :2], atol=1e-6)
    np.testing.assert_allclose(float(raised.hand[1, 2]), box_z + bpx.PARK_DZ + 0.02, atol=1e-6)
