"""Human-assistant task: predicates on hand-built features, the person's walk, the episode draws,
the variants (C MuJoCo scenes only). The expert episode is in test_expert_episodes.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import human_assistant as ha
from hexjax.sim.tasks import registry
from hexjax.sim.tasks.base import TaskConfig

TABLE = (1.0, 2.0, 0.7)  # second table x, y, yaw


@pytest.fixture(scope="module")
def task():
    return registry.make("human_assistant", "compact")


def _carry(picked=False):
    return ha.Carry(
        table=jnp.asarray(TABLE), start=jnp.array([0.35, 0.95]), stop=jnp.array([1.6, 1.8]),
        walk_t=jnp.asarray(3.0), speed=jnp.asarray(0.5), side=jnp.asarray(1.0),
        picked=jnp.asarray(picked), placed=jnp.zeros((), bool),
    )  # fmt: skip


def _on_table_xy(local):
    """World xy of a point given in the second table's frame."""
    c, s = np.cos(TABLE[2]), np.sin(TABLE[2])
    return np.array(
        [TABLE[0] + c * local[0] - s * local[1], TABLE[1] + s * local[0] + c * local[1]]
    )


def _feats(task, local=(0.0, 0.0), lift=0.0, held=False, tilt_deg=0.0, speed=0.0):
    z = task.layout()["top"] + ha.BOX_HALF_Z + lift
    return ha.Features(
        box=jnp.asarray(np.append(_on_table_xy(local), z), jnp.float32),
        box_up=jnp.cos(jnp.deg2rad(jnp.asarray(tilt_deg))), box_speed=jnp.asarray(speed),
        held=jnp.asarray(held), t=jnp.asarray(10.0),
    )  # fmt: skip


def test_box_resting_on_the_second_table_succeeds_and_latches(task):
    feats = _feats(task, local=(-0.08, 0.1))
    carry = task.update(_carry(picked=True), feats)
    assert bool(task.success(feats, carry))
    assert int(task.stage(feats, carry)) == 3
    gone = _feats(task, local=(3.0, 0.0))  # success stays once latched
    assert bool(task.success(gone, task.update(carry, gone)))


@pytest.mark.parametrize(
    "kw",
    [
        dict(local=(0.3, 0.0)),  # past the top's far edge (half depth 0.25)
        dict(local=(0.0, 0.45)),  # off its side (half width 0.4)
        dict(lift=0.08),  # still in the air
        dict(held=True),  # not released
        dict(tilt_deg=35.0),  # fell over
        dict(speed=0.5),  # still sliding
    ],
)
def test_box_not_resting_on_the_top_fails(task, kw):
    feats = _feats(task, **kw)
    carry = task.update(_carry(picked=True), feats)
    assert not bool(task.on_table(feats, carry))
    assert not bool(task.success(feats, carry))


def test_footprint_turns_with_the_table(task):
    feats = _feats(task, local=(0.0, 0.37))  # inside the yawed top, near its side
    assert bool(task.on_table(feats, _carry()))
    unturned = _carry().replace(table=jnp.array([TABLE[0], TABLE[1], 0.0]))
    assert not bool(task.on_table(feats, unturned))  # the same point, past an unturned top's edge


def test_box_must_be_lifted_first(task):
    placed_untouched = _feats(task)
    carry = task.update(_carry(picked=False), placed_untouched)
    assert not bool(task.success(placed_untouched, carry))
    assert int(task.stage(placed_untouched, carry)) == 0


def test_stages_follow_the_carry(task):
    rest = task.layout()["box"]
    on_first = ha.Features(
        box=jnp.asarray(rest), box_up=jnp.ones(()), box_speed=jnp.zeros(()),
        held=jnp.asarray(True), t=jnp.asarray(2.0),
    )  # fmt: skip
    carry = task.update(_carry(), on_first)
    assert not bool(carry.picked) and int(task.stage(on_first, carry)) == 0
    lifted = on_first.replace(box=jnp.asarray(rest + np.array([0.0, 0.0, 0.1])))
    carry = task.update(carry, lifted)
    assert bool(carry.picked) and int(task.stage(lifted, carry)) == 1
    near = _feats(task, lift=0.1, held=True)
    carry = task.update(carry, near)
    assert int(task.stage(near, carry)) == 2 and not bool(task.success(near, carry))


def test_person_waits_walks_and_stops():
    carry = _carry()
    xy, yaw, walking = ha.person_pose(carry, jnp.asarray(1.0))
    np.testing.assert_allclose(xy, carry.start)
    assert not bool(walking)
    np.testing.assert_allclose(yaw, np.arctan2(-0.95, -0.35), atol=1e-6)  # faces the robot
    length = float(jnp.linalg.norm(carry.stop - carry.start))
    mid, _, walking = ha.person_pose(carry, jnp.asarray(3.0 + 0.5 * length / 0.5))
    np.testing.assert_allclose(mid, 0.5 * (carry.start + carry.stop), atol=1e-5)
    assert bool(walking)
    end, _, walking = ha.person_pose(carry, ha.arrival_time(carry) + 2.0)
    np.testing.assert_allclose(end, carry.stop, atol=1e-5)
    assert not bool(walking)


def test_episode_draws_stay_in_their_ranges(task):
    d = mjx.make_data(task.scene.embodiment.mj_model)
    p, lay = task.params, task.layout()
    sides = set()
    for seed in range(6):
        d2, carry = task.init(jax.random.PRNGKey(seed), d)
        dist = float(jnp.linalg.norm(carry.table[:2]))
        bearing = abs(float(np.rad2deg(carry.table[2])))
        assert p.table_distance[0] <= dist <= p.table_distance[1]
        assert p.table_bearing_deg[0] <= bearing <= p.table_bearing_deg[1]
        assert p.walk_start_s[0] <= float(carry.walk_t) <= p.walk_start_s[1]
        box = np.asarray(d2.qpos[task._box_qpos : task._box_qpos + 3])
        assert np.all(np.abs(box - lay["box"])[:2] <= np.asarray(p.box_jitter) + 1e-6)
        # The person stops beside the table, off its top, and the table moved to the draw.
        local = np.asarray(geo.to_heading(carry.table[2], carry.stop - carry.table[:2]))
        assert abs(local[1]) > ha.TABLE_HALF[1] + 0.3
        np.testing.assert_allclose(d2.mocap_pos[task._table_2, :2], carry.table[:2], atol=1e-6)
        sides.add(float(carry.side))
    assert sides == {-1.0, 1.0}


def test_variants_change_the_scene_and_the_light():
    plain = registry.make("human_assistant", "compact")
    busy = registry.make("human_assistant", "compact", "distractors")
    lit = registry.make("human_assistant", "compact", "lighting")
    m0, m1 = plain.scene.embodiment.mj_model, busy.scene.embodiment.mj_model
    assert m1.nmocap == m0.nmocap + 3  # two blocks and the bystander
    assert m1.nq == m0.nq + 6  # the bystander's arms
    assert m1.ngeom > m0.ngeom + 3  # blocks on the second table too
    assert plain.camera_overrides() == {} and busy.camera_overrides() == {}
    assert lit.scene.embodiment.mj_model.ngeom == m0.ngeom
    over = lit.camera_overrides()
    assert {"light_dir", "ambient", "background"} <= set(over)
    from hexjax.sim.camera import CameraConfig

    env = registry.make_env("human_assistant", "compact", TaskConfig("lighting", CameraConfig()))
    assert env.camera_config.background == over["background"] != CameraConfig().background


def test_box_spans_the_shoulders_of_each_robot():
    for robot in ("compact", "tall", "wheeled"):
        t = registry.make("human_assistant", robot)
        half_y = t.two_hand_objects["box"]
        assert half_y == t.box_half[1]
        assert abs(t.facts.shoulder[0, 1]) < half_y + 0.05
