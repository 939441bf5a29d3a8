"""Tidy-table task: containment, sorting predicates and latches on hand-built features, the
episode draw (no MJX compile: the scene compiles in C MuJoCo). The expert episode is in
test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import registry
from hexjax.sim.tasks import tidy_table as tt


@pytest.fixture(scope="module")
def task():
    return registry.make("tidy_table", "compact")


def _feats(task, pos=None, speed=0.0, held=(False,) * tt.N_ITEMS):
    box = jnp.asarray(task._lay["box"])
    bin_ = jnp.asarray(task._lay["bin"])
    if pos is None:  # every item in its own container, resting on the floor
        pos = [box + jnp.array([-0.035 + 0.07 * i, 0.0, tt.WALL + tt.HALF_HEIGHT[i]])
               for i in range(tt.N_OBJECTS)]  # fmt: skip
        pos += [bin_ + jnp.array([-0.025 + 0.05 * k, 0.0, tt.WALL + tt.HALF_HEIGHT[i]])
                for k, i in enumerate(range(tt.N_OBJECTS, tt.N_ITEMS))]  # fmt: skip
        pos = jnp.stack(pos)
    return tt.Features(
        pos=jnp.asarray(pos), speed=jnp.full(tt.N_ITEMS, speed), held=jnp.asarray(held),
        box=box, bin=bin_,
    )  # fmt: skip


def _clean():
    return tt.Carry(wrong=jnp.zeros((), bool))


def test_in_container_uses_the_container_frame():
    pos = jnp.array([[0.1, 0.0, 0.05], [0.0, 0.1, 0.05], [0.0, 0.0, 0.2], [0.0, 0.0, -0.01]])
    inner, eye = jnp.array([0.07, 0.12]), jnp.eye(3)
    assert list(np.asarray(tt.in_container(pos, jnp.zeros(3), eye, inner, 0.0, 0.1))) == [
        False, True, False, False,
    ]  # fmt: skip
    quarter = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # yaw 90 deg
    assert list(np.asarray(tt.in_container(pos, jnp.zeros(3), quarter, inner, 0.0, 0.1))) == [
        True, False, False, False,
    ]  # fmt: skip


def test_everything_sorted_succeeds(task):
    feats = _feats(task)
    carry = task.update(_clean(), feats)
    assert bool(task.success(feats, carry)) and not bool(carry.wrong)
    assert int(task.stage(feats, carry)) == 2


def test_items_on_the_table_held_or_moving_do_not_count(task):
    start = jnp.asarray(np.c_[task._lay["slots"][: tt.N_ITEMS], np.full(tt.N_ITEMS, 0.8)])
    on_table = _feats(task, pos=start)
    assert not bool(task.success(on_table, _clean()))
    assert int(task.stage(on_table, _clean())) == 0
    held = _feats(task, held=(True,) + (False,) * (tt.N_ITEMS - 1))
    assert not bool(task.success(held, task.update(_clean(), held)))
    moving = _feats(task, speed=0.3)
    assert not bool(task.success(moving, _clean()))


def test_objects_done_scraps_not_is_the_scraps_stage(task):
    done = _feats(task)
    pos = done.pos.at[tt.N_OBJECTS :, :2].set(jnp.asarray(task._lay["slots"][4:6]))
    feats = _feats(task, pos=pos)
    assert int(task.stage(feats, _clean())) == 1
    assert not bool(task.success(feats, _clean()))


def test_an_item_in_the_wrong_container_is_a_latched_failure(task):
    good = _feats(task)
    swapped = good.pos.at[0].set(good.pos[tt.N_OBJECTS]).at[tt.N_OBJECTS].set(good.pos[0])
    wrong = _feats(task, pos=swapped)  # the block in the bin, a scrap in the box
    carry = task.update(_clean(), wrong)
    assert bool(carry.wrong)
    carry = task.update(carry, good)  # put right afterwards: still failed
    assert bool(carry.wrong) and not bool(task.success(good, carry))
    carried = _feats(
        task, pos=swapped, held=tuple(i in (0, tt.N_OBJECTS) for i in range(tt.N_ITEMS))
    )
    assert not bool(task.update(_clean(), carried).wrong)  # passing over it while held is fine


def _data(task):
    m = task.scene.embodiment.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = task.scene.embodiment.default_qpos
    return mjx.put_data(m, d)


def test_draws_keep_items_apart_on_the_table_and_out_of_the_containers(task):
    d0 = _data(task)
    radius = np.array([np.hypot(*s[:2]) if k == "box" else s[0] for _, k, s, _, _ in tt.ITEMS])
    seen = set()
    for seed in range(6):
        d, carry = task.init(jax.random.PRNGKey(seed), d0)
        xy = np.stack([np.asarray(d.qpos[a : a + 2]) for a in task._qpos])  # (I, 2)
        gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - radius[:, None] - radius[None]
        assert np.all(gap[~np.eye(tt.N_ITEMS, dtype=bool)] > 0), "items overlap"
        feats = _feats(task, pos=np.c_[xy, np.full(tt.N_ITEMS, 0.8)])
        feats = feats.replace(box=d.mocap_pos[task._box], bin=d.mocap_pos[task._bin])
        in_box, in_bin = task.placed(feats)
        assert not np.any(in_box | in_bin)
        assert not bool(carry.wrong)
        seen.add(tuple(np.round(xy[0], 1)))
    assert len(seen) > 1  # the block does not always start in the same slot


def test_shuffled_variant_swaps_the_containers():
    plain = registry.make("tidy_table", "compact")._lay
    shuffled = registry.make("tidy_table", "compact", "shuffled")._lay
    assert plain["box"][1] > 0 > plain["bin"][1]
    np.testing.assert_allclose(shuffled["box"], plain["bin"])
