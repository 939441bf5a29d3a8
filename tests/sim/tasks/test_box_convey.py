"""Box convey: the four latched stages on hand-built features and carries, the table draw, the
scene per robot (C MuJoCo only). The expert episode is in test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from hexjax.sim.tasks import box_convey, registry


@struct.dataclass
class _Data:
    qpos: jax.Array
    mocap_pos: jax.Array


@pytest.fixture(scope="module")
def task():
    return registry.make("box_convey", "compact")


def _init(task, seed=0):
    m = task.scene.embodiment.mj_model
    d = _Data(
        qpos=jnp.asarray(task.scene.embodiment.default_qpos, jnp.float32),
        mocap_pos=jnp.asarray(m.body_pos[m.body_mocapid >= 0], jnp.float32),
    )
    return task.init(jax.random.PRNGKey(seed), d)


def _feats(box, held=True, torso_xy=(0.0, 0.0), yaw=0.0, speed=0.0, box_speed=0.0):
    return box_convey.Features(
        box=jnp.asarray(box, jnp.float32), box_speed=jnp.asarray(box_speed),
        held=jnp.asarray(held), torso_xy=jnp.asarray(torso_xy, jnp.float32),
        yaw=jnp.asarray(yaw), speed=jnp.asarray(speed), t=jnp.asarray(3.0),
    )  # fmt: skip


def _episode(task, carry):
    """One feature per stage, in order: lifted, turned, stopped over the table, put down."""
    hz = task.layout()["box_half"][2]
    start = jnp.asarray(task.layout()["box"])
    table = carry.table
    carried = table.at[2].add(hz + 0.05).at[0].add(0.08)
    return [
        _feats(start.at[2].add(0.06)),
        _feats(start.at[2].add(0.3), yaw=np.pi),
        _feats(carried, torso_xy=carried[:2] + jnp.array([0.3, 0.0]), yaw=np.pi, speed=0.02),
        _feats(carried.at[2].set(table[2] + hz), held=False, yaw=np.pi),
    ]


def test_stages_latch_in_order_and_succeed(task):
    _, carry = _init(task)
    for k, feats in enumerate(_episode(task, carry)):
        assert int(task.stage(feats, carry)) == k
        assert not bool(task.success(feats, carry))
        carry = task.update(carry, feats)
        assert list(np.asarray(carry.stage_done)) == [i <= k for i in range(4)]
    assert bool(task.success(feats, carry))
    assert int(task.stage(feats, carry)) == task.stages.index("done")
    # Latched: dropping the box afterwards changes nothing.
    carry = task.update(carry, _feats(jnp.zeros(3), held=False))
    assert bool(task.success(feats, carry))


def test_a_stage_does_not_count_before_the_previous_one(task):
    _, carry = _init(task)
    lifted, turned, stopped, placed = _episode(task, carry)
    low = carry.stand_top + task.layout()["box_half"][2]  # held but not lifted off the stand
    for feats in (turned, stopped):
        unlifted = feats.replace(box=feats.box.at[2].set(low))
        assert not bool(jnp.any(task.update(carry, unlifted).stage_done))
    assert not bool(jnp.any(task.update(carry, placed).stage_done))  # never grasped
    # Several stages may complete in one step, in order: lifted while already facing the table.
    assert list(np.asarray(task.update(carry, turned).stage_done)) == [True, True, False, False]


def test_each_stage_condition_has_a_failing_case(task):
    _, carry = _init(task)
    lifted, turned, stopped, placed = _episode(task, carry)
    hz = task.layout()["box_half"][2]
    cond = lambda f: np.asarray(task.conditions(f, carry))  # noqa: E731
    on_stand = lifted.replace(box=lifted.box.at[2].set(carry.stand_top + hz))
    assert cond(lifted)[0] and not cond(on_stand)[0]
    assert not cond(lifted.replace(held=jnp.asarray(False)))[0]
    assert cond(turned)[1] and not cond(turned.replace(yaw=jnp.asarray(0.0)))[1]
    assert not cond(turned.replace(yaw=jnp.asarray(np.pi - 0.6)))[1]
    assert cond(stopped)[2] and not cond(stopped.replace(speed=jnp.asarray(0.4)))[2]
    beside = stopped.box.at[1].add(0.5)
    assert not cond(stopped.replace(box=beside))[2]
    assert cond(placed)[3]
    assert not cond(placed.replace(held=jnp.asarray(True)))[3]
    assert not cond(placed.replace(box_speed=jnp.asarray(0.3)))[3]  # still falling
    assert not cond(placed.replace(box=placed.box.at[2].set(hz)))[3]  # on the floor
    assert not cond(placed.replace(box=placed.box.at[1].add(0.5)))[3]


@pytest.mark.parametrize("variant,lo,hi,side", [("default", 1.2, 1.7, 0.3), ("far", 1.8, 2.4, 0.5)])
def test_table_drawn_behind_within_range(variant, lo, hi, side):
    task = registry.make("box_convey", "compact", variant)
    xs, ys = [], []
    for seed in range(6):
        d, carry = _init(task, seed)
        xs.append(-float(carry.table[0]))
        ys.append(float(carry.table[1]))
        mocap = np.asarray(d.mocap_pos[task._table])
        np.testing.assert_allclose(mocap[:2], np.asarray(carry.table[:2]))
        assert bool(jnp.all(carry.stage_done == 0))
    assert lo <= min(xs) and max(xs) <= hi and max(np.abs(ys)) <= side
    assert np.std(xs) > 0.05  # drawn, not fixed


def test_box_and_heights_scale_with_the_robot(task):
    tall = registry.make("box_convey", "tall")
    small, big = task.layout(), tall.layout()
    assert big["box_half"][1] > small["box_half"][1]
    assert big["top"] > small["top"]
    assert tall.two_hand_objects == {"box": big["box_half"][1]}
    # Out of reach standing: the box's side is farther from the shoulder than the arm is long.
    for t, lay in ((task, small), (tall, big)):
        side = lay["box"] - np.array([0.0, lay["box_half"][1], 0.0])
        assert np.linalg.norm(side - t.facts.shoulder[1]) > t.facts.arm_length[1]
