"""Bring-and-pack task: the box-on-table and packed predicates in the box's own frame, stages and
the placed latch on hand-built features, the episode draw (no MJX compile: the scene compiles in
C MuJoCo). The expert episode is in test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import bring_pack as bp
from hexjax.sim.tasks import registry


@pytest.fixture(scope="module")
def task():
    return registry.make("bring_pack", "compact")


def _yaw(a):
    c, s = np.cos(a), np.sin(a)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _feats(task, box=None, rot=None, pos=None, box_held=False, held=(False, False), speed=0.0):
    box = jnp.asarray(task._lay["spot"] if box is None else box)
    floor = box[2] - bp.BOX_HZ + 2 * bp.WALL
    if pos is None:  # both objects on the box floor, left and right of its centre
        pos = jnp.stack([box.at[1].add(s * 0.05).at[2].set(floor + bp.HALF_HEIGHT[i])
                         for i, s in enumerate((1.0, -1.0))])  # fmt: skip
    return bp.Features(
        box=box, box_rot=jnp.eye(3) if rot is None else rot, box_speed=jnp.asarray(speed),
        box_held=jnp.asarray(box_held), pos=jnp.asarray(pos), speed=jnp.full(2, speed),
        held=jnp.asarray(held),
    )  # fmt: skip


def _carry(placed=False):
    return bp.Carry(placed=jnp.asarray(placed))


def test_packed_box_on_the_table_succeeds(task):
    feats = _feats(task)
    assert bool(task.box_on_table(feats))
    carry = task.update(_carry(), feats)
    assert bool(carry.placed) and bool(task.success(feats, carry))
    assert int(task.stage(feats, carry)) == 3


def test_box_not_on_the_work_table_fails(task):
    lay = task._lay
    cases = {
        "on the side table": _feats(task, box=lay["box"]),
        "held": _feats(task, box_held=True),
        "floating": _feats(task, box=lay["spot"] + np.array([0.0, 0.0, 0.05])),
        "tipped": _feats(task, rot=jnp.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])),
        "sliding": _feats(task, speed=0.2),
    }
    for why, feats in cases.items():
        assert not bool(task.box_on_table(feats)), why
        assert not bool(task.success(feats, task.update(_carry(), feats))), why


def test_containment_follows_the_box_frame(task):
    """A point 0.1 m along world x of the box centre is outside the box (inner half length
    0.074 m) but inside once the box has turned a quarter (inner half width over 0.1 m)."""
    box = jnp.asarray(task._lay["spot"])
    floor = box[2] - bp.BOX_HZ + 2 * bp.WALL + 0.03
    pos = jnp.stack([box + jnp.array([0.1, 0.0, 0.0]), box]).at[:, 2].set(floor)
    assert list(np.asarray(task.packed(_feats(task, pos=pos)))) == [False, True]
    turned = _feats(task, pos=pos, rot=_yaw(np.pi / 2))
    assert list(np.asarray(task.packed(turned))) == [True, True]
    assert bool(task.success(turned, _carry(True)))


def test_objects_outside_held_or_moving_are_not_packed(task):
    lay = task._lay
    on_table = np.c_[lay["objects"], np.full(2, lay["top"] + 0.02)]
    assert not np.any(np.asarray(task.packed(_feats(task, pos=on_table))))
    assert list(np.asarray(task.packed(_feats(task, held=(True, False))))) == [False, True]
    above = _feats(task).pos.at[0, 2].add(0.1)  # over the box, above its rim
    assert list(np.asarray(task.packed(_feats(task, pos=above)))) == [False, True]
    feats = _feats(task, held=(False, True))
    assert not bool(task.success(feats, _carry(True)))


def test_stages_fetch_carry_pack_done(task):
    lay = task._lay
    start = _feats(task, box=lay["box"])
    assert int(task.stage(start, task.update(_carry(), start))) == 0
    carried = _feats(task, box=lay["spot"] + np.array([0.0, 0.0, 0.07]), box_held=True)
    assert int(task.stage(carried, task.update(_carry(), carried))) == 1
    set_down = _feats(task, pos=np.c_[lay["objects"], np.full(2, lay["top"] + 0.02)])
    carry = task.update(_carry(), set_down)
    assert bool(carry.placed) and int(task.stage(set_down, carry)) == 2
    one_in = set_down.replace(pos=set_down.pos.at[0].set(_feats(task).pos[0]), speed=jnp.zeros(2))
    carry = task.update(carry, one_in)
    assert int(task.stage(one_in, carry)) == 2  # the latch holds while packing
    assert int(task.stage(_feats(task), task.update(carry, _feats(task)))) == 3


def test_draw_puts_the_box_behind_and_one_object_on_each_side(task):
    m = task.scene.embodiment.mj_model
    d0 = mujoco.MjData(m)
    d0.qpos[:] = task.scene.embodiment.default_qpos
    d0 = mjx.put_data(m, d0)
    lefts = set()
    for seed in range(6):
        d, carry = task.init(jax.random.PRNGKey(seed), d0)
        box = np.asarray(d.qpos[task._qpos[0] : task._qpos[0] + 3])
        assert box[0] < -0.15 and abs(box[1]) < 0.05  # behind the robot
        ys = np.array([float(d.qpos[a + 1]) for a in task._qpos[1:]])
        assert ys.max() > task.box_half[1] > -task.box_half[1] > ys.min()
        assert not bool(carry.placed)
        lefts.add(int(np.argmax(ys)))
    assert lefts == {0, 1}  # either object may be the left one


def test_box_is_a_two_hand_object_as_wide_as_the_shoulders(task):
    assert set(task.two_hand_objects) == {"box"}
    assert task.two_hand_objects["box"] > float(task.facts.shoulder[0, 1])
