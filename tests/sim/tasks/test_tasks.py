"""Task framework without MJX compiles: registry, scenes (C MuJoCo), predicates on hand-built
features, pose helpers. Each task scene compiles in about a second."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexjax.errors import ConfigError, RobotModelError, UnknownNameError
from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import locomotion, mirror_pose, pour, registry, scene
from hexjax.sim.tasks.base import TaskConfig

BUILTIN = ("compact", "tall", "wheeled")


def test_unknown_task_lists_valid_names():
    with pytest.raises(UnknownNameError, match="mirror_pose"):
        registry.make("juggle", "compact")


def test_unsupported_robot_names_the_robots_that_can():
    with pytest.raises(ConfigError, match="compact, wheeled"):
        registry.check("pour", "tall")


def test_registry_holds_the_papers_suite_in_order():
    assert registry.names() == [
        "mirror_pose", "pour", "human_assistant", "walk_stop", "kneel_pick", "tidy_table",
        "bring_pack", "box_convey",
    ]  # fmt: skip
    assert "wheeled" not in registry.robots("box_convey")  # no squatting on wheels
    assert registry.robots("kneel_pick") == ("compact",)


def test_unknown_variant_lists_variants(tmp_path):
    with pytest.raises(UnknownNameError, match="intervention"):
        registry.make("mirror_pose", "compact", "slow")
    # make_env refuses it before it loads any controller (this folder holds none)
    config = TaskConfig(variant="slow")
    with pytest.raises(UnknownNameError, match="variant 'slow' of mirror_pose"):
        registry.make_env("mirror_pose", "compact", config, controllers=tmp_path)


PAIRS = [(t, r) for t in registry.names() for r in registry.robots(t)]


@pytest.mark.parametrize("task,robot", PAIRS)
def test_scene_keeps_robot_layout_and_stands_in_c_mujoco(task, robot):
    """The composite scene keeps the robot's qpos layout, and holds still for 1 s of physics."""
    try:
        t = registry.make(task, robot)
    except RobotModelError as err:  # a real robot whose model files are not on this machine
        assert robot not in BUILTIN
        pytest.skip(str(err))
    emb = t.scene.embodiment
    base = registry.base_embodiment(robot)
    m = emb.mj_model
    assert np.allclose(emb.default_qpos[: base.mj_model.nq], base.default_qpos)
    assert (m.neq == 1) == emb.floating_base  # the kinematic anchor weld on legged robots
    d = mujoco.MjData(m)
    d.qpos[:] = emb.default_qpos
    d.ctrl[:] = emb.default_ctrl
    for _ in range(500):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    torso = d.site_xpos[emb.site_id("torso"), 2]
    assert torso > 0.9 * t.facts.torso_height


def test_variants_change_the_scene():
    plain = registry.make("pour", "compact").scene.embodiment.mj_model
    busy = registry.make("pour", "compact", "distractors").scene.embodiment.mj_model
    assert busy.nmocap == plain.nmocap + 3
    bystander = registry.make("mirror_pose", "compact", "intervention").scene.embodiment.mj_model
    assert bystander.nq == registry.make("mirror_pose", "compact").scene.embodiment.mj_model.nq + 6


# --- mirror pose predicates ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def mirror():
    return registry.make("mirror_pose", "compact")


def _mirror_carry(task, gestures=(0, 1, 2), starts=(0.5, 4.0, 7.5)):
    return mirror_pose.Carry(
        gesture=jnp.asarray(gestures, jnp.int32),
        start=jnp.asarray(starts),
        held=jnp.zeros(()),
        done=jnp.zeros(len(gestures), bool),
        distract=jnp.zeros(16, jnp.int32),
    )


def test_mirror_matches_only_the_shown_gesture():
    for g in range(3):
        dirs = jnp.asarray(mirror_pose.DIRECTIONS[g])
        hits = [bool(mirror_pose.matches(dirs, jnp.asarray(k), 25.0)) for k in range(3)]
        assert hits == [k == g for k in range(3)]


def _run_mirror(task, carry, pose_of_t, t_end):
    dt = task._dt
    for i in range(int(round(t_end / dt))):
        t = (i + 1) * dt
        feats = mirror_pose.Features(arm_dir=pose_of_t(t, carry), t=jnp.asarray(t))
        carry = task.update(carry, feats)
    return carry, feats


def test_mirror_success_needs_every_gesture_held(mirror):
    carry = _mirror_carry(mirror)

    def follow(t, c, lag=0.4):
        k = int(mirror_pose.segment(c, jnp.asarray(t - lag)))
        return jnp.asarray(mirror_pose.DIRECTIONS[c.gesture[max(k, 0)]])

    done, feats = _run_mirror(mirror, carry, follow, 9.5)
    assert bool(mirror.success(feats, done))
    assert int(mirror.stage(feats, done)) == 1 + 2  # A on show at the end

    def skip_second(t, c):
        k = int(mirror_pose.segment(c, jnp.asarray(t)))
        return jnp.asarray(mirror_pose.DIRECTIONS[0 if k == 1 else c.gesture[max(k, 0)]])

    failed, feats = _run_mirror(mirror, carry, skip_second, 9.5)
    assert list(np.asarray(failed.done)) == [True, False, True]
    assert not bool(mirror.success(feats, failed))


def test_mirror_late_reaction_fails(mirror):
    carry = _mirror_carry(mirror)

    def late(t, c):  # reaches each pose 2.5 s after its switch: after react_s + hold_s
        k = int(mirror_pose.segment(c, jnp.asarray(t - 2.5)))
        now = int(mirror_pose.segment(c, jnp.asarray(t)))
        g = c.gesture[max(k, 0)] if k == now else (c.gesture[max(now, 0)] + 1) % 3
        return jnp.asarray(mirror_pose.DIRECTIONS[g])

    done, feats = _run_mirror(mirror, carry, late, 9.5)
    assert not bool(jnp.any(done.done))
    before_first = mirror_pose.Features(arm_dir=feats.arm_dir, t=jnp.asarray(0.1))
    assert int(mirror.stage(before_first, done)) == 0


# --- pour predicates ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pouring():
    return registry.make("pour", "compact")


def _pour_carry(target=1):
    cups = jnp.array([[0.35, -0.05, 0.8], [0.35, 0.07, 0.8], [0.35, 0.19, 0.8]])
    return pour.Carry(
        target=jnp.asarray(target), point_t=jnp.asarray(1.0), poured=jnp.zeros(()),
        wrong=jnp.zeros((), bool), cups=cups,
    )  # fmt: skip


def _pour_feats(mouth, tilt_deg, held=True):
    return pour.Features(
        mouth=jnp.asarray(mouth), tilt_cos=jnp.cos(jnp.deg2rad(jnp.asarray(tilt_deg))),
        held=jnp.asarray(held), t=jnp.asarray(3.0),
    )  # fmt: skip


def _pour_for(task, carry, feats, seconds):
    for _ in range(int(round(seconds / task._dt))):
        carry = task.update(carry, feats)
    return carry


def test_pour_into_pointed_cup_succeeds(pouring):
    feats = _pour_feats([0.36, 0.08, 0.88], 90.0)
    carry = _pour_for(pouring, _pour_carry(1), feats, 0.7)
    assert bool(pouring.success(feats, carry))
    assert int(pouring.stage(feats, carry)) == 3


def test_pour_upright_or_elsewhere_or_wrong_cup_fails(pouring):
    upright = _pour_feats([0.36, 0.08, 0.88], 10.0)
    carry = _pour_for(pouring, _pour_carry(1), upright, 1.0)
    assert not bool(pouring.success(upright, carry))
    assert int(pouring.stage(upright, carry)) == 1  # carrying
    between = _pour_feats([0.36, 0.13, 0.88], 90.0)  # tilted between two cups: over neither
    assert not bool(pouring.success(between, _pour_for(pouring, _pour_carry(1), between, 1.0)))
    wrong = _pour_feats([0.35, -0.05, 0.88], 90.0)  # over cup 0
    carry = _pour_for(pouring, _pour_carry(1), wrong, 0.1)
    right = _pour_feats([0.36, 0.08, 0.88], 90.0)
    carry = _pour_for(pouring, carry, right, 1.0)
    assert bool(carry.wrong) and not bool(pouring.success(right, carry))
    assert int(pouring.stage(_pour_feats([0.2, 0.0, 0.9], 0.0, held=False), carry)) == 0


# --- helpers ------------------------------------------------------------------------------------
def test_relative_and_compose_pose_are_inverse():
    key_a, key_b, key_c = jax.random.split(jax.random.PRNGKey(0), 3)
    fq = jax.random.normal(key_a, (4,))
    fq = fq / jnp.linalg.norm(fq)
    q = jax.random.normal(key_b, (4,))
    q = q / jnp.linalg.norm(q)
    fp, p = jax.random.normal(key_c, (2, 3))
    rp, rq = geo.relative_pose(fp, fq, p, q)
    p2, q2 = geo.compose_pose(fp, fq, rp, rq)
    np.testing.assert_allclose(p2, p, atol=1e-5)
    np.testing.assert_allclose(jnp.abs(jnp.dot(q2, q)), 1.0, atol=1e-5)
    np.testing.assert_allclose(geo.quat_yaw(geo.yaw_quat(jnp.asarray(0.7))), 0.7, atol=1e-6)


def test_clip_norm_shortens_only_what_is_too_long():
    long, short = jnp.array([3.0, 4.0]), jnp.array([0.03, 0.04])
    np.testing.assert_allclose(geo.clip_norm(long, 0.5), [0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(geo.clip_norm(short, 0.5), short)
    np.testing.assert_allclose(geo.clip_norm(jnp.zeros(3), 0.5), 0.0)


def test_squat_keeps_feet_flat_and_lowers_the_hip():
    emb = registry.make("mirror_pose", "compact").scene.embodiment
    loco = locomotion.Locomotion(emb, kinematic=True)
    assert np.allclose(loco.squat_angles(jnp.asarray(0.0)), 0.0)
    hip, knee, ankle = np.asarray(loco.squat_angles(jnp.asarray(0.2)))
    assert hip < 0 < knee and ankle < 0
    assert abs(hip + knee + ankle) < 1e-5  # flat foot: pitch angles sum to the stand's
    m = emb.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = emb.default_qpos
    legs = loco.legs["act"]
    for i, act in enumerate(legs.reshape(-1)):
        j = m.actuator_trnid[act, 0]
        d.qpos[m.jnt_qposadr[j]] += (hip, knee, ankle)[i % 3]
    mujoco.mj_kinematics(m, d)
    foot = d.site_xpos[emb.site_id("left_foot")]
    ref = mujoco.MjData(m)
    ref.qpos[:] = emb.default_qpos
    mujoco.mj_kinematics(m, ref)
    drop = (ref.xpos[1, 2] - ref.site_xpos[emb.site_id("left_foot"), 2]) - (d.xpos[1, 2] - foot[2])
    assert 0.15 < drop < 0.25


def test_task_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TaskConfig().variant = "fast"  # type: ignore[misc]
    assert scene.ANCHOR_WELD
