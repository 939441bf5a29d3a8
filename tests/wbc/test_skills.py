"""Skill envs (tracking, kneel), the command interface and the controller, on the built-in robot.

Reference motions here are small hand-built clips of the real ``MotionClip``/``MotionLibrary``
types (stand keyframe, a knee oscillation, a crouch), so the tests do not depend on the motion
generator. MJX compiles dominate on the CPU: compiled resets are shared per module.
"""

from __future__ import annotations

import functools
import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.errors import ConfigError, UnknownNameError
from hexjax.sim.tasks import geometry as geo
from hexjax.wbc.controller import WholeBodyController
from hexjax.wbc.motions.clip import SITE_ROLES, MotionClip, MotionLibrary
from hexjax.wbc.skills import registry
from hexjax.wbc.skills.command import (
    KNEEL,
    STAND,
    WALK,
    CommandConfig,
    make_command,
    upper_joint_names,
)
from hexjax.wbc.skills.kneel import KneelConfig, KneelEnv
from hexjax.wbc.skills.tracking import TrackingConfig, TrackingEnv, select_clip

ROBOT = "compact"


# --- hand-built motions (shared with test_train_cli) -----------------------------------------
def _root_qadr(emb) -> int:
    m = emb.mj_model
    free = int(np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0])
    return int(m.jnt_qposadr[free])


def make_clip(emb, kind, qpos, name, command=(0.0, 0.0, 0.0), cyclic=True) -> MotionClip:
    """A clip of ``qpos`` frames with its sites, centre of mass and finite-difference velocities."""
    m, d = emb.mj_model, mujoco.MjData(emb.mj_model)
    sites, com = [], []
    root_body = m.jnt_bodyid[np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0]]
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        sites.append([d.site_xpos[emb.site_id(r)].copy() for r in SITE_ROLES])
        com.append(d.subtree_com[root_body].copy())
    qvel = np.zeros((len(qpos), m.nv))
    for t in range(len(qpos) - 1):
        mujoco.mj_differentiatePos(m, qvel[t], emb.ctrl_dt, qpos[t], qpos[t + 1])
    frames = len(qpos)
    return MotionClip(
        name=name,
        robot=emb.name,
        kind=kind,
        dt=emb.ctrl_dt,
        qpos=np.asarray(qpos),
        qvel=qvel,
        site_pos=np.asarray(sites),
        site_names=tuple(emb.sites[r] for r in SITE_ROLES),
        com=np.asarray(com),
        phase=np.arange(frames) / frames,
        cyclic=cyclic,
        command=np.asarray(command, float),
        contact=np.ones((frames, 2), bool),
    )


def stand_library(emb, frames: int = 10) -> MotionLibrary:
    qpos = np.tile(emb.default_qpos, (frames, 1))
    return MotionLibrary.stack([make_clip(emb, "stand", qpos, "stand", cyclic=False)])


def walk_library(emb, frames: int = 20) -> MotionLibrary:
    """Two 'walks' in place: knee oscillations whose amplitude differs per command."""
    knee = emb.qpos_adr(["left_knee_joint", "right_knee_joint"])
    clips = []
    for k, vx in enumerate((0.0, 0.5)):
        qpos = np.tile(emb.default_qpos, (frames, 1))
        s = np.sin(2 * np.pi * np.arange(frames) / frames)
        qpos[:, knee[0]] += 0.1 * (k + 1) * np.maximum(s, 0)
        qpos[:, knee[1]] += 0.1 * (k + 1) * np.maximum(-s, 0)
        clips.append(make_clip(emb, "walk", qpos, f"walk_{k}", (vx, 0.0, 0.0)))
    return MotionLibrary.stack(clips)


def kneel_clip(emb, frames: int = 15) -> MotionClip:
    """Stand -> a deep crouch, the root lowered so the soles stay on the floor."""
    m, d = emb.mj_model, mujoco.MjData(emb.mj_model)
    bend = {"hip_pitch_joint": -0.5, "knee_joint": 1.0, "ankle_pitch_joint": -0.5}
    qpos = np.tile(emb.default_qpos, (frames, 1))
    root_z = _root_qadr(emb) + 2
    foot = emb.site_id("left_foot")
    for t, s in enumerate(np.linspace(0, 1, frames)):
        for side in ("left", "right"):
            for joint, delta in bend.items():
                qpos[t, emb.qpos_adr([f"{side}_{joint}"])[0]] += s * delta
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        qpos[t, root_z] -= d.site_xpos[foot, 2]
    return make_clip(emb, "kneel", qpos, "kneel", cyclic=False)


# --- shared envs and compiled functions ------------------------------------------------------
@pytest.fixture(scope="module")
def emb():
    return embodiment.load(ROBOT)


@pytest.fixture(scope="module")
def walk_env(emb):
    return TrackingEnv(emb, walk_library(emb), mode=WALK)


@pytest.fixture(scope="module")
def walk_resets(walk_env):
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    return jax.jit(jax.vmap(walk_env.reset))(keys)


@pytest.fixture(scope="module")
def kneel_env(emb):
    return KneelEnv(emb, [kneel_clip(emb)])


def _extra_block(env, extra, name: str) -> np.ndarray:
    """The entries of block ``name`` in an env's ``_extra_obs`` vector."""
    at = 0
    for block, size in env._extra_obs_blocks():
        if block == name:
            return np.asarray(extra)[at : at + size]
        at += size
    raise KeyError(name)


def _mj_data(emb, qpos, qvel=None) -> mujoco.MjData:
    d = mujoco.MjData(emb.mj_model)
    d.qpos[:] = qpos
    d.qvel[:] = 0.0 if qvel is None else qvel
    mujoco.mj_forward(emb.mj_model, d)
    return d


# --- tracking rewards --------------------------------------------------------------------------
def test_perfect_tracking_earns_the_paper_weights_and_a_displaced_pose_loses_the_hand_value(
    emb, walk_env
):
    env = walk_env
    carry = env._initial_carry(jax.random.PRNGKey(3)).replace(
        clip=jnp.asarray(1), phase=jnp.asarray(0.3)
    )
    k = int(0.3 * env.ref.qpos.shape[1])
    qpos = np.asarray(env.ref.qpos[1, k]).copy()
    qpos[_root_qadr(emb) : _root_qadr(emb) + 2] += (1.5, -0.7)  # far from the clip: must not matter
    qvel = np.asarray(env.ref.qvel[1, k])
    data = _mj_data(emb, qpos, qvel)
    info = SimpleNamespace(skill=carry)
    terms = env._reward_terms(data, data, jnp.zeros(env.action_size), info)
    weights = env.tracking.reward
    for name, weight in (("pose", 0.65), ("velocity", 0.1), ("end_effector", 0.15), ("com", 0.1)):
        assert getattr(weights, name) == weight
        np.testing.assert_allclose(float(terms[name]), weight, rtol=1e-5, err_msg=name)

    knee = emb.qpos_adr(["left_knee_joint"])[0]
    qpos[knee] += 0.1
    displaced = env._reward_terms(data, _mj_data(emb, qpos, qvel), jnp.zeros(env.action_size), info)
    expected = 0.65 * np.exp(-weights.pose_scale * 0.1**2)  # exp(-2 * 0.01) * 0.65
    np.testing.assert_allclose(float(displaced["pose"]), expected, rtol=1e-5)
    assert float(displaced["end_effector"]) < 0.15  # the foot moved with the knee

    # The root is part of the pose: tilting it by 0.2 rad costs the squared chord 2 - 2 cos 0.2.
    qpos[knee] -= 0.1
    quat = qpos[_root_qadr(emb) + 3 : _root_qadr(emb) + 7]
    tilt = np.zeros(4)
    mujoco.mju_mulQuat(tilt, np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0]), quat)  # world x
    qpos[_root_qadr(emb) + 3 : _root_qadr(emb) + 7] = tilt
    tilted = env._reward_terms(data, _mj_data(emb, qpos, qvel), jnp.zeros(env.action_size), info)
    expected = 0.65 * np.exp(-weights.pose_scale * (2 - 2 * np.cos(0.2)))
    np.testing.assert_allclose(float(tilted["pose"]), expected, rtol=1e-4)
    errors = env.tracking_errors(_mj_data(emb, qpos, qvel), carry)
    np.testing.assert_allclose(float(errors["tilt"]), 2 - 2 * np.cos(0.2), rtol=1e-4)
    assert float(errors["pose"]) < 1e-10  # the joints are on the reference
    # Tilted as a rigid body about its root, the robot swings its feet out from under its centre
    # of mass: the COM term (relative to the feet) sees it; relative to the root it barely would.
    assert float(tilted["com"]) < 0.1 - 1e-3


def test_tracked_joints_leave_out_the_commanded_upper_body(emb, walk_env):
    upper = set(upper_joint_names(emb))
    assert upper == set(emb.parts["left_arm"] + emb.parts["right_arm"] + emb.parts["waist"])
    assert not upper & set(walk_env.tracked_joints)
    assert set(emb.parts["left_leg"]) <= set(walk_env.tracked_joints)


# --- reference-state initialisation and command conditioning -------------------------------------
def test_rsi_resets_start_at_different_phases_on_the_reference(emb, walk_env, walk_resets):
    carry = walk_resets.info["env"].skill
    phases = np.asarray(carry.phase)
    assert np.unique(np.round(phases, 3)).size >= 6  # 8 resets, random phases
    qpos = np.asarray(walk_resets.pipeline_state.qpos)
    track = np.asarray(walk_env._track_qadr)
    from_stand = 0
    for n in range(len(phases)):
        k = int(phases[n] * walk_env.ref.qpos.shape[1])
        ref = np.asarray(walk_env.ref.qpos[int(carry.clip[n]), k])
        err = np.max(np.abs(qpos[n, track] - ref[track]))
        stand = np.max(np.abs(qpos[n, track] - emb.default_qpos[track]))
        assert (
            err <= walk_env.config.reset_noise + 1e-5 or stand <= walk_env.config.reset_noise + 1e-5
        )
        from_stand += err > walk_env.config.reset_noise + 1e-5
    assert from_stand < len(phases)  # most start on the reference (stand_start_prob = 0.1)
    start = walk_env.observation_size - walk_env._extra_obs_size() + walk_env.command_obs_size
    sin_cos = np.asarray(walk_resets.obs)[:, start : start + 2]  # the phase follows the command
    np.testing.assert_allclose(sin_cos[:, 0], np.sin(2 * np.pi * phases), atol=1e-5)


def test_command_conditioning_picks_the_nearest_clip(emb, walk_env, walk_resets):
    lib = walk_library(emb)
    for velocity, clip in (((0.05, 0.0, 0.0), 0), ((0.3, 0.0, 0.0), 1), ((0.45, 0.0, 0.0), 1)):
        command = make_command(emb, "walk", velocity)
        assert int(select_clip(walk_env.ref, command, by_velocity=True)) == clip
        assert lib.nearest(velocity) == clip
    carry = walk_resets.info["env"].skill
    for n in range(8):
        assert int(carry.clip[n]) == lib.nearest(np.asarray(carry.command.velocity[n]))
    # The command is in the observation: its velocity follows the mode one-hot.
    obs = np.asarray(walk_resets.obs)
    start = walk_env.observation_size - walk_env._extra_obs_size()
    np.testing.assert_allclose(obs[:, start : start + 3], np.eye(3)[[WALK] * 8])
    np.testing.assert_allclose(obs[:, start + 3 : start + 6], carry.command.velocity, atol=1e-6)
    # So is the reference: the selected clip's command last, after the gap to its next frame.
    clip_commands = np.asarray(walk_env.ref.commands)[np.asarray(carry.clip)]
    np.testing.assert_allclose(obs[:, -3:], clip_commands, atol=1e-6)
    joints = len(walk_env.tracked_joints)
    qpos = np.asarray(walk_resets.pipeline_state.qpos)[:, np.asarray(walk_env._track_qadr)]
    frames = walk_env.ref.qpos.shape[1]
    for n in range(8):
        phase = (float(carry.phase[n]) + walk_env.dt / float(walk_env.ref.period[0])) % 1.0
        k = min(int(phase * frames), frames - 1)  # the next frame of a cyclic clip
        target = np.asarray(walk_env.ref.qpos[int(carry.clip[n]), k])[
            np.asarray(walk_env._track_qadr)
        ]
        np.testing.assert_allclose(obs[n, -3 - joints : -3], target - qpos[n], atol=1e-5)
    blind = TrackingEnv(emb, walk_library(emb), TrackingConfig(observe_reference=False))
    assert blind.observation_size == walk_env.observation_size - joints - 3


# --- upper-body commands -----------------------------------------------------------------------
def test_upper_targets_are_resampled_smoothly_within_the_joint_limits(walk_env):
    env = walk_env
    advance = jax.jit(env.advance)
    carry = env._initial_carry(jax.random.PRNGKey(5))
    targets = []
    for t in range(400):  # 8 s: several 2-4 s resamples
        carry = advance(carry, jax.random.fold_in(jax.random.PRNGKey(6), t))
        targets.append(np.asarray(carry.command.upper))
    targets = np.asarray(targets)  # (T, U)
    assert np.all(targets >= np.asarray(env._upper_lo) - 1e-6)
    assert np.all(targets <= np.asarray(env._upper_hi) + 1e-6)
    assert np.ptp(targets, axis=0).max() > 0.2  # they do move
    # Smooth: a smoothstep over >= 2 s moves a joint at most 1.5 * range / 100 steps per step.
    span = np.asarray(env._upper_hi - env._upper_lo)
    assert np.max(np.abs(np.diff(targets, axis=0)) / span) < 1.5 * 0.5 / 100 + 1e-6


def test_fast_upper_moves_reach_their_target_and_hold_it(emb):
    """upper_move_s: a new target is reached within the move time, then held until the next
    one; upper_fraction 1 reaches past half-way to the limits, waist_fraction 0 pins the waist."""
    command = CommandConfig(
        upper_interval_s=(2.0, 2.0), upper_move_s=(0.4, 0.4), upper_fraction=1.0,
        upper_hold_prob=0.0, waist_fraction=0.0,
    )  # fmt: skip
    env = TrackingEnv(emb, walk_library(emb), TrackingConfig(command=command), mode=WALK)
    advance = jax.jit(env.advance)
    carry = env._initial_carry(jax.random.PRNGKey(5))
    targets = []
    for t in range(300):  # three 100-step intervals, each a 20-step move and an 80-step hold
        carry = advance(carry, jax.random.fold_in(jax.random.PRNGKey(6), t))
        targets.append(np.asarray(carry.command.upper))
    targets = np.asarray(targets)  # (T, U); targets[i] is the command at step i + 1
    moving = np.abs(np.diff(targets, axis=0)).max(axis=1) > 1e-6  # (T - 1,)
    for start in (100, 200):  # a new target is drawn at steps 100 and 200
        assert moving[start - 1 : start + 18].all()
        assert not moving[start + 19 : start + 98].any()
    waist = np.isin(env.upper_names, emb.parts["waist"])
    assert np.abs(targets[:, waist] - np.asarray(env._stand_upper)[waist]).max() < 1e-6
    stand = np.asarray(env._stand_upper)[~waist]
    lo, hi = np.asarray(env._upper_lo)[~waist], np.asarray(env._upper_hi)[~waist]
    reach = np.maximum(
        (targets[:, ~waist] - stand) / (hi - stand), (targets[:, ~waist] - stand) / (lo - stand)
    )
    assert reach.max() > 0.6  # past where upper_fraction 0.5 can go
    with pytest.raises(ConfigError, match="upper_move_s"):
        CommandConfig(upper_move_s=(1.0, 0.5))
    with pytest.raises(ConfigError, match="waist_fraction"):
        CommandConfig(waist_fraction=1.5)


def test_zero_action_drives_the_arms_to_the_commanded_targets(emb, walk_env):
    env = walk_env
    upper = {"left_arm": np.linspace(-0.5, 0.5, len(emb.parts["left_arm"]))}
    command = make_command(emb, "walk", upper=upper)
    carry = env._initial_carry(jax.random.PRNGKey(0)).replace(command=command)
    ctrl = np.asarray(env._ctrl(env.compose_action(jnp.zeros(env.action_size), carry)))
    arm = emb.actuator_ids(emb.parts["left_arm"])
    np.testing.assert_allclose(ctrl[arm], upper["left_arm"], atol=1e-5)
    with pytest.raises(ConfigError, match="shape"):
        make_command(emb, upper={"left_arm": np.zeros(3)})
    with pytest.raises(UnknownNameError, match="left_arm"):
        make_command(emb, upper={"tail": np.zeros(3)})


def test_leg_actions_are_residuals_around_the_next_reference_frame(emb, walk_env):
    env = walk_env
    legs = emb.actuator_ids(emb.parts["left_leg"] + emb.parts["right_leg"])
    leg_q = emb.qpos_adr(emb.parts["left_leg"] + emb.parts["right_leg"])
    knee = list(emb.parts["left_leg"]).index("left_knee_joint")
    carry = env._initial_carry(jax.random.PRNGKey(0))
    carry = carry.replace(phase=jnp.asarray(0.2), clip=jnp.asarray(1))  # left knee bent here
    nxt = int(np.floor(float(env._advance_phase(carry)) * env.ref.qpos.shape[1]))
    reference = np.asarray(env.ref.qpos[1, nxt])[leg_q]
    assert abs(reference[knee] - emb.default_qpos[leg_q][knee]) > 0.1  # the clip moves the knee

    def ctrl(env, value):
        action = jnp.full(env.action_size, value)
        applied = env.compose_action(action, carry)
        assert float(jnp.max(jnp.abs(applied))) <= 1.0  # what the latency queue carries
        return np.asarray(env._ctrl(applied))[legs]

    np.testing.assert_allclose(ctrl(env, 0.0), reference, atol=1e-5)
    lo, hi = np.asarray(env._ctrl_lo)[legs], np.asarray(env._ctrl_hi)[legs]
    want = np.clip(reference + 0.5 * env.config.action_scale, lo, hi)
    np.testing.assert_allclose(ctrl(env, 0.5), want, atol=1e-5)
    off = TrackingEnv(emb, walk_library(emb), TrackingConfig(reference_feedforward=False))
    np.testing.assert_allclose(ctrl(off, 0.0), emb.default_ctrl[legs], atol=1e-6)


def test_runs_of_older_formats_load_with_the_policy_io_they_were_trained_with(tmp_path):
    from hexjax.wbc import checkpoint

    def read(skill: str, config: dict, version: int) -> registry.TrainConfig:
        """The config a run of sidecar ``version`` holding ``config`` is read back with."""
        sidecar = {"robot": ROBOT, "skill": skill, "config": config, "format_version": version}
        (tmp_path / "run.json").write_text(json.dumps(sidecar))
        return checkpoint.from_jsonable(
            registry.TrainConfig, checkpoint.read_sidecar(tmp_path)["config"]
        )

    # (skill, config section, its switches, (format, each switch on?) per format)
    cases = (
        ("walk", "tracking", ("reference_feedforward", "observe_reference"),
         ((1, False, False), (2, True, False), (3, True, True))),
        ("kneel", "kneel", ("posture_feedforward", "observe_position", "observe_heading"),
         ((3, False, False, False), (4, True, False, False), (5, True, True, False),
          (6, True, True, True))),
    )  # fmt: skip
    for skill, section, switches, formats in cases:
        config = checkpoint.to_jsonable(registry.default_config(skill))
        for name in switches:
            del config[section][name]
        for version, *expected in formats:
            cfg = getattr(read(skill, config, version), section)
            for name, on in zip(switches, expected, strict=True):
                assert getattr(cfg, name) is on, (skill, version, name)


# --- kneel (AMP) ---------------------------------------------------------------------------------
def test_kneel_env_emits_amp_features_of_the_documented_size(emb, kneel_env):
    legs = len(emb.parts["left_leg"]) + len(emb.parts["right_leg"])
    assert kneel_env.feature_size == 10 + 2 * legs + 3 * 2
    state = jax.jit(kneel_env.reset)(jax.random.PRNGKey(0))
    features = np.asarray(state.info["amp_features"])
    assert features.shape == (kneel_env.feature_size,)
    assert np.isfinite(features).all()
    np.testing.assert_allclose(
        features[0], state.pipeline_state.qpos[_root_qadr(emb) + 2], atol=1e-6
    )
    pairs = kneel_env.expert_pairs(hold_pairs=4)
    frames = len(kneel_clip(emb).qpos)
    assert pairs.shape == (2 * (frames - 1) + 2 * 4, 2 * kneel_env.feature_size)
    # Forward pairs go down, the reversed ones come back up (root height is feature 0).
    f = kneel_env.feature_size
    assert pairs[0, f] < pairs[0, 0] and pairs[frames - 1, f] > pairs[frames - 1, 0]


def test_kneel_actions_are_residuals_around_the_clip_frame_the_command_has_reached(emb, kneel_env):
    clip = kneel_clip(emb)
    lowest = len(clip.qpos) - 1  # the test clip goes straight down
    fed = np.asarray(emb.actuator_ids(kneel_env.feedforward_joints))
    fed_qpos = np.asarray(emb.qpos_adr(kneel_env.feedforward_joints))
    carry = kneel_env._initial_carry(jax.random.PRNGKey(0))
    carry = kneel_env.follow_command(carry, fresh=True)
    assert float(carry.phase) == 0.0  # a fresh start stands at the clip's first frame
    kneel = carry.replace(command=kneel_env.posture_command(carry.command, jnp.asarray(True)))

    def ctrl(carry, value=0.0):
        action = jnp.full(kneel_env.action_size, value)
        return np.asarray(kneel_env._ctrl(kneel_env.compose_action(action, carry)))[fed]

    # Zero action: the PD targets are the clip's next frame, one frame further down each step.
    np.testing.assert_allclose(ctrl(kneel), clip.qpos[1][fed_qpos], atol=1e-5)
    down = kneel
    for _ in range(lowest + 3):  # past the lowest frame it holds there
        down = kneel_env.advance(down, jax.random.PRNGKey(1), sample=False)
    assert float(down.phase) == pytest.approx(1.0)
    np.testing.assert_allclose(ctrl(down), clip.qpos[lowest][fed_qpos], atol=1e-5)
    # The stand command takes it back up the clip.
    up = down.replace(command=kneel_env.posture_command(down.command, jnp.asarray(False)))
    up = kneel_env.advance(up, jax.random.PRNGKey(2), sample=False)
    assert float(up.phase) == pytest.approx(1.0 - 1.0 / lowest)
    np.testing.assert_allclose(ctrl(up), clip.qpos[lowest - 2][fed_qpos], atol=1e-5)
    # The observation's reference gap is that next frame minus the joints now.
    data = _mj_data(emb, clip.qpos[0])
    info = SimpleNamespace(skill=kneel)
    gap = _extra_block(kneel_env, kneel_env._extra_obs(data, info), "reference_gap")
    np.testing.assert_allclose(gap, clip.qpos[1][fed_qpos] - clip.qpos[0][fed_qpos], atol=1e-5)
    # Without the feed-forward the legs act around the stand pose, and the observation has no gap.
    off = KneelEnv(emb, [clip], KneelConfig(posture_feedforward=False))
    assert off.feedforward_joints is None
    assert "reference_gap" not in [name for name, _ in off.observation_blocks()]
    np.testing.assert_allclose(
        np.asarray(off._ctrl(off.compose_action(jnp.zeros(off.action_size), down)))[fed],
        emb.default_ctrl[fed],
        atol=1e-6,
    )


def test_kneel_observes_its_base_offset_from_the_clip_path_laid_from_where_it_took_over(emb):
    root = _root_qadr(emb)
    qpos = np.array(kneel_clip(emb).qpos)
    qpos[:, root] += np.linspace(0.0, 0.2, len(qpos))  # the clip's base moves 0.2 m forward
    env = KneelEnv(emb, [make_clip(emb, "kneel", qpos, "kneel", cyclic=False)])
    assert [name for name, _ in env.observation_blocks()][-2:] == ["base_offset", "heading_offset"]
    carry = env._initial_carry(jax.random.PRNGKey(0))
    command = env.posture_command(carry.command, jnp.asarray(True))
    # Taken over at (1, 2) facing +y, at the clip's lowest frame: 0.2 m along +y from there.
    carry = carry.replace(command=command, phase=jnp.ones(()), origin=jnp.array([1, 2, np.pi / 2]))
    np.testing.assert_allclose(np.asarray(env.reference_base_xy(carry)), [1.0, 2.2], atol=1e-6)
    # The base at (1.1, 2.0), facing +y: the reference is 0.2 m ahead and 0.1 m to its left.
    here = np.array(emb.default_qpos)
    here[root : root + 2] = 1.1, 2.0
    here[root + 3 : root + 7] = geo.yaw_quat(np.pi / 2)
    data = _mj_data(emb, here)
    info = SimpleNamespace(skill=carry)
    offset = _extra_block(env, env._extra_obs(data, info), "base_offset")
    np.testing.assert_allclose(offset, [0.2, 0.1], atol=1e-6)
    error = float(env.posture_error(data, carry)["position"])
    assert error == pytest.approx(np.hypot(0.1, 0.2), rel=1e-5)
    off = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(observe_position=False))
    assert "base_offset" not in [name for name, _ in off.observation_blocks()]
    assert off.observation_size == env.observation_size - 2


def test_kneel_resets_down_its_clip_start_on_the_clip_base_path(emb):
    """A reset at a random frame of a clip whose base moves puts the base where the clip's path
    has it by then, so the position term and limit start at zero (it started over the origin,
    up to 0.18 m off the path of the generated compact clips)."""
    root = _root_qadr(emb)
    qpos = np.array(kneel_clip(emb).qpos)
    qpos[:, root] += np.linspace(0.0, 0.2, len(qpos))  # the clip's base moves 0.2 m forward
    clip = make_clip(emb, "kneel", qpos, "kneel", cyclic=False)
    env = KneelEnv(emb, [clip], KneelConfig(clip_start_prob=1.0, max_position_error=0.05))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 8))
    carry = states.info["env"].skill
    assert float(carry.phase.max()) > 0.5  # some starts are far down the clip
    error = jax.vmap(env.posture_error)(states.pipeline_state, carry)
    np.testing.assert_allclose(np.asarray(error["position"]), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(error["heading"]), 0.0, atol=1e-5)
    base_x = np.asarray(states.pipeline_state.qpos[:, root])
    want = np.asarray(jax.vmap(env.reference_base_xy)(carry))[:, 0]
    np.testing.assert_allclose(base_x, want, atol=1e-6)
    assert base_x.max() > 0.1  # on the path, not over the origin
    assert not np.asarray(states.done).any()


def test_kneel_observes_and_scores_its_turn_from_the_clip_heading(emb):
    root = _root_qadr(emb)
    env = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(max_heading_error=0.5))
    carry = env._initial_carry(jax.random.PRNGKey(0))
    # Taken over facing +y (yaw pi/2); the clip does not turn.
    carry = carry.replace(phase=jnp.ones(()), origin=jnp.array([0.0, 0.0, np.pi / 2]))
    info = SimpleNamespace(skill=carry)
    cfg = env.kneel.reward
    for yaw, offset in (
        (np.pi / 2 + 0.3, -0.3),
        (np.pi / 2 - 0.7, 0.7),
        (-np.pi + 0.2, -np.pi / 2 - 0.2),
    ):
        here = np.array(emb.default_qpos)
        here[root + 3 : root + 7] = geo.yaw_quat(yaw)
        data = _mj_data(emb, here)
        seen = _extra_block(env, env._extra_obs(data, info), "heading_offset")
        np.testing.assert_allclose(seen, [offset], atol=1e-4)
        assert float(env.posture_error(data, carry)["heading"]) == pytest.approx(
            abs(offset), abs=1e-4
        )
        terms = env._reward_terms(data, data, jnp.zeros(env.action_size), info)
        want = cfg.heading * np.exp(-(offset**2) / cfg.heading_sigma)
        assert float(terms["heading"]) == pytest.approx(want, rel=1e-4)
        assert bool(env._terminated(data, info)) is (abs(offset) > 0.5)
    off = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(observe_heading=False))
    assert "heading_offset" not in [name for name, _ in off.observation_blocks()]
    assert off.observation_size == env.observation_size - 1
    with pytest.raises(ConfigError, match="max_heading_error"):
        KneelConfig(max_heading_error=-1.0)


def test_kneel_ends_a_training_episode_once_the_base_is_off_its_place(emb):
    root = _root_qadr(emb)
    here = np.array(emb.default_qpos)
    here[root : root + 2] = 0.0, 0.25  # 0.25 m to the side of the clip's start, facing +x
    data = _mj_data(emb, here)
    done = {}
    for limit in (None, 0.2, 0.3):
        env = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(max_position_error=limit))
        carry = env._initial_carry(jax.random.PRNGKey(0)).replace(
            phase=jnp.zeros(()), origin=jnp.zeros(3)
        )
        assert float(env.posture_error(data, carry)["position"]) == pytest.approx(0.25, abs=1e-6)
        info = SimpleNamespace(skill=carry)
        done[limit] = bool(env._terminated(data, info))
        ends = env._episode_ends(data, info, jnp.ones((), bool))
        # Each limit set is a named end cause (the step's ``end/<cause>`` metric), none if unset.
        assert set(ends) == {"fall", "nonfinite"} | (set() if limit is None else {"position"})
        assert not bool(ends["fall"]) and not bool(ends["nonfinite"])
        if limit is not None:
            assert bool(ends["position"]) is done[limit]
    assert done == {None: False, 0.2: True, 0.3: False}
    with pytest.raises(ConfigError, match="max_position_error"):
        KneelConfig(max_position_error=0.0)


def test_kneel_task_rewards_the_commanded_posture(emb, kneel_env):
    clip = kneel_clip(emb)
    kneeling = _mj_data(emb, clip.qpos[-1])
    standing = _mj_data(emb, emb.default_qpos)
    carry = kneel_env._initial_carry(jax.random.PRNGKey(1))
    action = jnp.zeros(kneel_env.action_size)

    def pose(data, kneel):
        command = kneel_env.posture_command(carry.command, jnp.asarray(kneel))
        info = SimpleNamespace(skill=carry.replace(command=command))
        return {k: float(v) for k, v in kneel_env._reward_terms(data, data, action, info).items()}

    assert pose(kneeling, True)["pose"] == pytest.approx(kneel_env.kneel.reward.pose, rel=1e-5)
    assert pose(kneeling, True)["height"] == pytest.approx(kneel_env.kneel.reward.height, rel=1e-5)
    assert pose(standing, True)["pose"] < 0.5 * pose(kneeling, True)["pose"]
    assert pose(standing, False)["pose"] == pytest.approx(kneel_env.kneel.reward.pose, rel=1e-5)
    assert pose(kneeling, False)["height"] < 0.5 * pose(standing, False)["height"]
    # The posture terms are rewards, wanted posture or not: falling (which ends the episode)
    # never earns more than staying up in the wrong one.
    weights = kneel_env.kneel.reward
    for data in (kneeling, standing):
        for kneel in (True, False):
            terms = pose(data, kneel)
            for name in ("pose", "height", "upper_body", "position"):
                assert 0 < terms[name] <= getattr(weights, name) + 1e-6
    # In place (the clip's base path from the origin) earns the position weight; 0.3 m off, less.
    assert pose(kneeling, True)["position"] == pytest.approx(weights.position, rel=1e-3)
    root = kneel_env.root_qadr
    moved = _mj_data(emb, np.asarray(clip.qpos[-1]) + np.eye(emb.mj_model.nq)[root] * 0.3)
    assert pose(moved, True)["position"] == pytest.approx(
        weights.position * np.exp(-0.09 / 0.05), rel=1e-3
    )


# --- registry ----------------------------------------------------------------------------------
def test_registry_maps_skills_and_lists_valid_names(emb):
    assert registry.names() == ["stand", "walk", "kneel"]
    assert registry.get("kneel").trainer == "amp" and registry.get("walk").trainer == "ppo"
    with pytest.raises(UnknownNameError, match="stand, walk") as err:
        registry.get("run")
    assert "kneel" in str(err.value)
    cfg = registry.default_config("stand")
    assert isinstance(registry.make_env(emb, cfg, stand_library(emb)), TrackingEnv)
    with pytest.raises(ConfigError, match="MotionLibrary"):
        registry.make_env(emb, cfg, [kneel_clip(emb)])


# --- controller ----------------------------------------------------------------------------------
def _constant(value: float, size: int):
    return lambda obs: jnp.full(size, value) + 0.0 * jnp.sum(obs)


def test_a_stand_reference_retraces_its_posture_before_taking_the_next(emb):
    crouch = kneel_clip(emb).qpos  # 15 frames from the stand pose down, then a hold
    crouch = np.concatenate([crouch, np.repeat(crouch[-1:], 5, axis=0)])
    upright = np.tile(emb.default_qpos, (len(crouch), 1))
    library = MotionLibrary.stack(
        [make_clip(emb, "stand", q, n, cyclic=False) for q, n in ((upright, "up"), (crouch, "low"))]
    )
    env = TrackingEnv(emb, library, mode=STAND)
    np.testing.assert_allclose(np.asarray(env.ref.settle), [1 / 20, 14 / 20])  # held from frame 14
    up, low = (float(h) for h in env.ref.heights)
    key = jax.random.PRNGKey(0)

    def ask(carry, height):
        return carry.replace(command=carry.command.replace(height=jnp.asarray(height)))

    def run(carry, steps):
        refs = []
        for _ in range(steps):
            carry = env.advance(carry, key, sample=False)
            refs.append(np.asarray(env.reference_state(carry)["q"]))
        return carry, np.stack(refs)

    carry = env.follow_command(ask(env._initial_carry(key), low), fresh=True)
    assert (int(carry.clip), float(carry.phase)) == (1, 0.0)
    carry, down = run(carry, 25)  # to the held crouch
    carry, path = run(ask(carry, up), 20)
    assert int(carry.clip) == 0 and int(carry.from_clip) == 1
    frame_step = np.abs(np.diff(crouch[:, env._track_qadr], axis=0)).max()
    steps = np.abs(np.diff(np.concatenate([down[-1:], path]), axis=0)).max(axis=1)
    assert steps.max() <= frame_step + 1e-6  # no jump from the crouch to the stand pose
    np.testing.assert_allclose(path[-1], upright[0, env._track_qadr], atol=1e-6)
    # Retraced with negated velocities; asked for the crouch again midway, it turns back at once.
    carry, half = run(ask(carry.replace(phase=jnp.asarray(-0.5)), low), 1)
    assert int(carry.clip) == 1 and float(carry.phase) > 0
    assert np.abs(half[0] - crouch[9, env._track_qadr]).max() <= frame_step + 1e-6
    back = env.reference_state(carry.replace(phase=-carry.phase, from_clip=jnp.asarray(1)))
    ahead = env.reference_state(carry)
    np.testing.assert_allclose(np.asarray(back["qd"]), -np.asarray(ahead["qd"]), atol=1e-6)


@functools.cache
def _controller(kneel_feedforward: bool = False):
    emb = embodiment.load(ROBOT)
    # Leg actions as stand-pose offsets, so the applied leg action names the active policy.
    offsets = TrackingConfig(reference_feedforward=False)
    kneel = KneelConfig(posture_feedforward=kneel_feedforward)
    envs = {
        "stand": TrackingEnv(emb, stand_library(emb), offsets, mode=STAND),
        "walk": TrackingEnv(emb, walk_library(emb), offsets, mode=WALK),
        "kneel": KneelEnv(emb, [kneel_clip(emb)], kneel),
    }
    return WholeBodyController(envs, _policies(envs["walk"].action_size)), emb


def _policies(size: int) -> dict:
    """Constant policies whose leg action names the skill (stand 0.1, walk -0.1, kneel 0.2)."""
    return {
        "stand": _constant(0.1, size),
        "walk": _constant(-0.1, size),
        "kneel": _constant(0.2, size),
    }


def _with_policy(mode: str, policy) -> WholeBodyController:
    """The test controller with ``mode``'s policy replaced by ``policy``."""
    controller, _ = _controller()
    envs = dict(zip(("stand", "walk", "kneel"), controller.envs, strict=True))
    return WholeBodyController(envs, _policies(envs["walk"].action_size) | {mode: policy})


def test_controller_switches_the_active_policy_at_each_mode_change(walk_resets):
    controller, emb = _controller()
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    modes = jnp.asarray([STAND] * 3 + [WALK] * 3 + [STAND] * 2 + [KNEEL] * 3 + [STAND] * 2)
    base = make_command(emb, "stand")
    legs = emb.actuator_ids(emb.parts["left_leg"])

    def run(state, mode):
        command = base.replace(
            mode=mode, velocity=jnp.where(mode == WALK, 0.4, 0.0) * jnp.eye(3)[0]
        )
        ctrl, state = controller.act(state, data, command)
        return state, (state.active, state.info.last_action[legs[0]], state.info.skill.t, ctrl)

    state = controller.init(base, jax.random.PRNGKey(0))
    _, (active, leg_action, t, ctrl) = jax.jit(lambda s: jax.lax.scan(run, s, modes))(state)
    np.testing.assert_array_equal(np.asarray(active), np.asarray(modes))  # standing: no hold
    expected = np.select([modes == STAND, modes == WALK, modes == KNEEL], [0.1, -0.1, 0.2])
    np.testing.assert_allclose(np.asarray(leg_action), expected, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(t), np.arange(1, len(modes) + 1))  # one carry
    assert np.isfinite(np.asarray(ctrl)).all()


def test_the_kneel_switched_to_starts_down_its_clip_from_the_first_frame(walk_resets):
    controller, emb = _controller(kneel_feedforward=True)
    kneel_env = controller.envs[KNEEL]
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    modes = jnp.asarray([STAND] * 4 + [KNEEL] * 3)

    def run(state, mode):
        _, state = controller.act(state, data, make_command(emb, "stand").replace(mode=mode))
        return state, state.info.skill.phase

    state = controller.init(make_command(emb, "stand"), jax.random.PRNGKey(0))
    _, phase = jax.jit(lambda s: jax.lax.scan(run, s, modes))(state)
    assert float(phase[3]) > 0  # the stand's own reference phase
    lowest = int(kneel_env._lowest[0])
    np.testing.assert_allclose(np.asarray(phase[4:]), np.arange(1, 4) / lowest, atol=1e-6)


def test_the_kneel_switched_to_lays_its_base_path_from_where_the_robot_is(walk_resets):
    emb = embodiment.load(ROBOT)
    size = emb.mj_model.nu
    # A kneel policy whose leg action is the observed distance to its base path (the base
    # offset, then the heading offset, end the observation).
    controller = _with_policy("kneel", lambda obs: jnp.full(size, jnp.linalg.norm(obs[-3:-1])))
    root = _root_qadr(emb)
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)

    def at(x, y, yaw):
        qpos = data.qpos.at[root : root + 2].set(jnp.array([x, y]))
        return data.replace(qpos=qpos.at[root + 3 : root + 7].set(geo.yaw_quat(jnp.asarray(yaw))))

    stand, kneel = make_command(emb, "stand"), make_command(emb, "kneel")
    state = controller.init(stand, jax.random.PRNGKey(0))
    act = jax.jit(controller.act)
    _, state = act(state, at(0.5, 0.0, 0.0), stand)
    np.testing.assert_allclose(np.asarray(state.info.skill.origin), [0.5, 0.0, 0.0], atol=1e-6)
    _, state = act(state, at(0.7, 0.0, 0.0), stand)  # walking on: the origin stays
    np.testing.assert_allclose(np.asarray(state.info.skill.origin), [0.5, 0.0, 0.0], atol=1e-6)
    _, state = act(state, at(1.0, -0.3, 0.4), kneel)  # kneels here: its path starts here
    assert int(state.active) == KNEEL
    np.testing.assert_allclose(np.asarray(state.info.skill.origin), [1.0, -0.3, 0.4], atol=1e-6)
    legs = emb.actuator_ids(emb.parts["left_leg"])
    assert float(state.info.last_action[legs[0]]) == pytest.approx(0.0, abs=1e-5)
    _, state = act(state, at(1.1, -0.3, 0.4), kneel)  # 0.1 m off the path it laid
    assert float(state.info.last_action[legs[0]]) == pytest.approx(0.1, abs=1e-5)


def test_a_skill_switched_to_reads_the_clip_its_command_selects(walk_resets):
    emb = embodiment.load(ROBOT)
    size = emb.mj_model.nu
    # A walk policy whose leg action is the observed reference clip's forward velocity.
    controller = _with_policy("walk", lambda obs: jnp.full(size, obs[-3]))
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    state = controller.init(make_command(emb, "stand"), jax.random.PRNGKey(0))  # stand clip 0
    walk = make_command(emb, "walk", (0.4, 0.0, 0.0))  # selects walk clip 1 (vx 0.5)
    _, state = jax.jit(controller.act)(state, data, walk)
    legs = emb.actuator_ids(emb.parts["left_leg"])
    np.testing.assert_allclose(float(state.info.last_action[legs[0]]), 0.5, atol=1e-6)


def test_controller_keeps_kneeling_until_the_robot_is_back_up(walk_resets):
    controller, emb = _controller()
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    low = data.replace(site_xpos=data.site_xpos.at[:, 2].add(-0.2))  # torso 20 cm down
    state = controller.init(make_command(emb, "kneel"), jax.random.PRNGKey(0))
    stand = make_command(emb, "stand")
    _, held = controller.act(state, low, stand)
    _, released = controller.act(state, data, stand)
    assert int(held.active) == KNEEL and int(released.active) == STAND


def test_a_controller_without_a_kneel_skill_stands_when_asked_to_kneel(walk_resets):
    full, emb = _controller()
    envs = dict(zip(("stand", "walk", "kneel"), full.envs, strict=True))
    size = envs["walk"].action_size
    policies = {"stand": _constant(0.1, size), "walk": _constant(-0.1, size)}
    controller = WholeBodyController({m: envs[m] for m in policies}, policies)
    assert controller.modes == ("stand", "walk")
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    state = controller.init(make_command(emb, "kneel"), jax.random.PRNGKey(0))
    assert int(state.active) == STAND
    legs = emb.actuator_ids(emb.parts["left_leg"])
    for mode, leg_action in (("kneel", 0.1), ("walk", -0.1), ("kneel", 0.1)):
        _, state = jax.jit(controller.act)(state, data, make_command(emb, mode))
        assert int(state.active) == (WALK if mode == "walk" else STAND)
        np.testing.assert_allclose(float(state.info.last_action[legs[0]]), leg_action, atol=1e-6)


def test_controller_refuses_unknown_or_unpaired_skills_and_an_empty_release(tmp_path):
    full, _ = _controller()
    size = full.envs[WALK].action_size
    with pytest.raises(UnknownNameError, match="run"):
        WholeBodyController({"run": full.envs[WALK]}, {"run": _constant(0.0, size)})
    with pytest.raises(ConfigError, match="both an env and a policy"):
        WholeBodyController({"walk": full.envs[WALK]}, {})
    with pytest.raises(ConfigError, match="hexjax.release"):
        WholeBodyController.from_release(tmp_path)


@pytest.mark.slow
def test_controller_steps_physics_through_stand_walk_kneel_transitions(walk_resets):
    controller, emb = _controller()
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    modes = jnp.asarray([STAND] * 10 + [WALK] * 10 + [STAND] * 10 + [KNEEL] * 10 + [STAND] * 10)
    base = make_command(emb, "stand")

    def run(carry, mode):
        data, state = carry
        data, state = controller.step(state, data, base.replace(mode=mode))
        return (data, state), (data.time, state.active, jnp.all(jnp.isfinite(data.qpos)))

    state = controller.init(base, jax.random.PRNGKey(0))
    _, (time, active, finite) = jax.jit(lambda c: jax.lax.scan(run, c, modes))((data, state))
    np.testing.assert_allclose(np.diff(np.asarray(time)), emb.ctrl_dt, rtol=1e-4)
    assert np.asarray(finite).all()
    assert set(np.asarray(active).tolist()) == {STAND, WALK, KNEEL}


def _random_actions(env, n: int, seed: int) -> jax.Array:
    return jax.random.uniform(jax.random.PRNGKey(seed), (n, env.action_size), minval=-1, maxval=1)


def _direct(env, parts) -> np.ndarray:
    """Indices into the carry's direct targets of ``parts``' joints."""
    names = [j for p in parts for j in env.embodiment.parts[p]]
    return np.asarray([env.direct_names.index(n) for n in names])


@pytest.mark.parametrize(
    "fractions, driven",
    [
        (dict(head_fraction=1.0), ("head",)),
        (dict(hand_fraction=1.0), ("left_hand", "right_hand")),
        (dict(head_fraction=1.0, hand_fraction=0.5), ("left_hand", "right_hand", "head")),
    ],
)
def test_direct_targets_follow_the_schedule_not_the_policy(emb, fractions, driven):
    env = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(command=CommandConfig(**fractions)))
    names = [j for p in driven for j in emb.parts[p]]
    assert set(env.driven_names) == set(names)
    idx = _direct(env, driven)
    carry = env._initial_carry(jax.random.PRNGKey(3))
    np.testing.assert_allclose(np.asarray(carry.direct), np.asarray(env._stand_direct))

    def run(carry, key):
        carry = env.advance(carry, key)
        return carry, carry.direct

    keys = jax.random.split(jax.random.PRNGKey(4), 600)  # 12 s: several upper-body targets
    carry, direct = jax.jit(lambda c: jax.lax.scan(run, c, keys))(carry)
    direct = np.asarray(direct)
    lo, hi = np.asarray(env._direct_lo), np.asarray(env._direct_hi)
    assert np.all(direct >= lo - 1e-6) and np.all(direct <= hi + 1e-6)
    assert np.ptp(direct[:, idx], axis=0).min() > 0.1  # every driven joint moves over the episode
    others = np.setdiff1d(np.arange(len(env.direct_names)), idx)
    stand = np.broadcast_to(np.asarray(env._stand_direct)[others], direct[:, others].shape)
    np.testing.assert_allclose(direct[:, others], stand)  # the rest stay at the stand pose
    assert np.abs(np.diff(direct, axis=0)).max() < 0.1  # blended, not jumping
    # Whatever the policy outputs, the driven joints' PD targets are the carry's.
    act = np.asarray(emb.actuator_ids(names))
    for action in _random_actions(env, 2, seed=5):
        ctrl = env._ctrl(env.compose_action(action, carry))
        np.testing.assert_allclose(np.asarray(ctrl)[act], np.asarray(carry.direct)[idx], atol=1e-5)


def test_without_direct_targets_the_policy_moves_hands_and_head(kneel_env):
    assert kneel_env.driven_names == ()
    carry = kneel_env._initial_carry(jax.random.PRNGKey(3))
    act = np.asarray(kneel_env.embodiment.actuator_ids(kneel_env.direct_names))
    ctrl = np.stack(
        [
            np.asarray(kneel_env._ctrl(kneel_env.compose_action(x, carry)))[act]
            for x in _random_actions(kneel_env, 8, seed=5)
        ]
    )
    assert np.ptp(ctrl, axis=0).min() > 0.05  # each hand and head joint follows the actions


def test_the_controller_hands_the_direct_targets_to_a_skill_that_trained_with_them(
    emb, walk_resets
):
    command = CommandConfig(head_fraction=1.0, hand_fraction=1.0)
    env = KneelEnv(emb, [kneel_clip(emb)], KneelConfig(command=command))
    controller = WholeBodyController({"kneel": env}, {"kneel": _constant(0.3, env.action_size)})
    data = jax.tree.map(lambda x: x[0], walk_resets.pipeline_state)
    state = controller.init(make_command(emb, "kneel"), jax.random.PRNGKey(0))
    # hands open (fingers at their lower limits), head looking down
    given = np.asarray(env._direct_lo).copy()
    given[_direct(env, ("head",))] = [0.2, 0.6]  # yaw, pitch
    ctrl, state = jax.jit(controller.act)(state, data, make_command(emb, "kneel"), given)
    act = np.asarray(emb.actuator_ids(env.direct_names))
    np.testing.assert_allclose(np.asarray(ctrl)[act], given, atol=1e-5)
    np.testing.assert_allclose(np.asarray(state.info.skill.direct), given)
