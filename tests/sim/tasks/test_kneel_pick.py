"""Kneel-pick: predicates on hand-built features and carries, the dynamic script on a stand-in
``Data`` (no MJX compile), variants. The expert episode is in test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from flax import struct

from hexjax.sim.tasks import kneel_pick, registry


@struct.dataclass
class _Data:
    """The fields of ``mjx.Data`` that ``init`` and ``script`` touch."""

    qpos: jax.Array
    qvel: jax.Array
    mocap_pos: jax.Array


@pytest.fixture(scope="module")
def task():
    return registry.make("kneel_pick", "compact")


@pytest.fixture(scope="module")
def dynamic():
    return registry.make("kneel_pick", "compact", "dynamic")


def _data(task) -> _Data:
    m = task.scene.embodiment.mj_model
    return _Data(
        qpos=jnp.asarray(task.scene.embodiment.default_qpos, jnp.float32),
        qvel=jnp.zeros(m.nv),
        mocap_pos=jnp.asarray(m.body_pos[m.body_mocapid >= 0], jnp.float32),
    )


def _carry(task, knelt=True):
    _, carry = task.init(jax.random.PRNGKey(0), _data(task))
    return carry.replace(knelt=jnp.asarray(knelt))


def _in_box_pos(task, carry):
    size = task.params.size
    z = carry.box[2] + size
    return (
        jnp.stack([carry.box + jnp.array([0.0, -0.03, size]), carry.box.at[1].add(0.03)])
        .at[:, 2]
        .set(z)
    )


def _feats(pos, speed=0.0, held=(False, False), torso_z=1.02):
    return kneel_pick.Features(
        pos=jnp.asarray(pos), speed=jnp.full((2,), speed), held=jnp.asarray(held),
        torso_z=jnp.asarray(torso_z), t=jnp.asarray(5.0),
    )  # fmt: skip


def test_blocks_in_box_and_standing_after_kneeling_succeeds(task):
    carry = _carry(task)
    feats = _feats(_in_box_pos(task, carry), torso_z=task.facts.torso_height)
    assert bool(jnp.all(task.in_box(feats, carry)))
    assert bool(task.success(feats, carry))
    assert int(task.stage(feats, carry)) == task.stages.index("done")


def test_success_needs_kneeling_resting_released_blocks_and_standing(task):
    carry = _carry(task)
    pos = _in_box_pos(task, carry)
    stand = task.facts.torso_height
    never_knelt = carry.replace(knelt=jnp.asarray(False))
    assert not bool(task.success(_feats(pos, torso_z=stand), never_knelt))
    assert int(task.stage(_feats(pos, torso_z=stand), never_knelt)) == 0
    still_low = _feats(pos, torso_z=stand - 0.3)
    assert not bool(task.success(still_low, carry))
    assert int(task.stage(still_low, carry)) == task.stages.index("stand")
    assert not bool(task.success(_feats(pos, speed=0.3, torso_z=stand), carry))  # still moving
    held = _feats(pos, held=(True, False), torso_z=stand)
    assert not bool(task.success(held, carry))
    assert int(task.stage(held, carry)) == task.stages.index("place")
    outside = pos.at[1].set(carry.start[1])  # one block still on the stool
    assert not bool(task.success(_feats(outside, torso_z=stand), carry))
    assert int(task.stage(_feats(outside, torso_z=stand - 0.3), carry)) == task.stages.index("pick")
    above = pos.at[:, 2].add(0.15)  # over the box, not in it
    assert not bool(jnp.any(task.in_box(_feats(above), carry)))


def test_kneeling_latches(task):
    carry = _carry(task, knelt=False)
    stand = task.facts.torso_height
    carry = task.update(carry, _feats(carry.start, torso_z=stand - 0.1))
    assert not bool(carry.knelt)
    carry = task.update(carry, _feats(carry.start, torso_z=stand - 0.35))
    carry = task.update(carry, _feats(carry.start, torso_z=stand))
    assert bool(carry.knelt)


def test_init_puts_blocks_on_their_sides_of_the_box(task):
    for seed in range(4):
        d, carry = task.init(jax.random.PRNGKey(seed), _data(task))
        assert float(carry.start[0, 1]) < float(carry.box[1]) < float(carry.start[1, 1])
        np.testing.assert_allclose(d.qpos[task._qpos[0] : task._qpos[0] + 3], carry.start[0])


def test_dynamic_script_moves_one_untouched_block_once(task, dynamic):
    d, carry = dynamic.init(jax.random.PRNGKey(3), _data(dynamic))
    carry = carry.replace(move_t=jnp.asarray(2.0))
    early, c_early = dynamic.script(carry, d, jnp.asarray(1.0))
    np.testing.assert_array_equal(early.qpos, d.qpos)
    moved, c_moved = dynamic.script(carry, d, jnp.asarray(2.5))
    assert bool(c_moved.moved)
    pos = np.stack([np.asarray(moved.qpos[a : a + 3]) for a in dynamic._qpos])
    shift = np.linalg.norm(pos - np.asarray(carry.start), axis=-1)
    k = int(carry.move_block)
    assert 0.039 < shift[k] < 0.071 and shift[1 - k] < 1e-6
    assert abs(pos[k, 1]) > abs(float(carry.start[k, 1]))  # outwards, away from the box
    again, _ = dynamic.script(c_moved, moved, jnp.asarray(3.0))
    np.testing.assert_array_equal(again.qpos, moved.qpos)
    # The preferred block already picked up: the other one jumps instead.
    a = int(dynamic._qpos[k])
    picked = d.replace(qpos=d.qpos.at[a + 2].add(0.1))
    other, _ = dynamic.script(carry, picked, jnp.asarray(2.5))
    b = int(dynamic._qpos[1 - k])
    assert np.linalg.norm(other.qpos[b : b + 3] - carry.start[1 - k]) > 0.039
    # The default variant's script never moves anything.
    d0, c0 = task.init(jax.random.PRNGKey(3), _data(task))
    still, _ = task.script(c0.replace(move_t=jnp.asarray(0.0)), d0, jnp.asarray(2.5))
    np.testing.assert_array_equal(still.qpos, d0.qpos)


def test_unseen_variant_swaps_blocks_for_balls():
    def kinds(variant):
        m = registry.make("kneel_pick", "compact", variant).scene.embodiment.mj_model
        return {int(m.geom_type[m.geom(f"block_{i}").id]) for i in range(kneel_pick.N_BLOCKS)}

    assert kinds("default") == {int(mujoco.mjtGeom.mjGEOM_BOX)}
    assert kinds("unseen") == {int(mujoco.mjtGeom.mjGEOM_SPHERE)}


def test_only_compact_kneels_and_picks():
    assert registry.robots("kneel_pick") == ("compact",)
    with pytest.raises(Exception, match="compact"):
        registry.check("kneel_pick", "tall")


def test_stool_is_laid_for_the_half_kneel_clips_hip_height(task):
    """The layout's kneeling hip is the generated clip's (the trained kneel goes down that clip),
    and that clip goes low enough to count as knelt."""
    from hexjax import embodiment
    from hexjax.wbc import motions
    from hexjax.wbc.motions.kinematics import SITE_ROLES, forward

    emb = embodiment.load("compact")
    solver = motions.IKSolver(emb, motions.IKConfig())
    clip = motions.kneel_clip(solver, motions.KneelConfig(), "left", {"seed": 0})
    facts = task.facts
    hip_drop = facts.base_height - float(np.min(clip.qpos[:, 2]))
    assert hip_drop == pytest.approx(kneel_pick.KNEEL_DROP * facts.base_height, abs=0.01)
    torso = forward(emb, clip.qpos)[0][:, SITE_ROLES.index("torso"), 2]
    assert facts.torso_height - float(np.min(torso)) > task.params.kneel_drop
