"""Stand episodes that start where a kneel hands over to the stand (``rise_start_prob``): which
kneel-clip frames they start from, how often, what the registry feeds them, and the evaluation
that starts every episode there (``--eval.rise-starts``); the heading a stand may be asked to
hold from where it starts or takes over (the ``heading`` term, ``observe_heading``); and the
stand's reference when the controller hands it a robot still low (``take_over_low``)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from test_skills import _extra_block, _mj_data, _root_qadr, kneel_clip, make_clip, stand_library

from hexjax import embodiment, eval_wbc
from hexjax.errors import ConfigError
from hexjax.sim.tasks import geometry as geo
from hexjax.wbc import checkpoint
from hexjax.wbc.motions.clip import MotionLibrary
from hexjax.wbc.skills import registry
from hexjax.wbc.skills.command import STAND, WALK
from hexjax.wbc.skills.registry import EvalConfig, StandMotions
from hexjax.wbc.skills.tracking import (
    TrackingConfig,
    TrackingEnv,
    rise_frames,
    with_eval_termination,
)

WINDOW = 0.05


@pytest.fixture(scope="module")
def emb():
    return embodiment.load("compact")


@pytest.fixture(scope="module")
def kneel_and_rise(emb):
    """Down a crouch in 15 frames, a hold of 5, back up in 15, then 3 frames held standing."""
    down = kneel_clip(emb).qpos
    qpos = np.concatenate([down, np.repeat(down[-1:], 5, 0), down[::-1], np.repeat(down[:1], 3, 0)])
    return make_clip(emb, "kneel", qpos, "kneel_left", cyclic=False)


def _torso(emb, qpos) -> np.ndarray:
    m, d = emb.mj_model, mujoco.MjData(emb.mj_model)
    out = []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out.append(d.site_xpos[emb.site_id("torso"), 2])
    return np.asarray(out)


def test_rise_frames_are_the_moving_frames_of_the_way_up_near_standing_height(emb, kneel_and_rise):
    torso = _torso(emb, kneel_and_rise.qpos)
    stand = torso[0]
    qpos, qvel = rise_frames([kneel_and_rise], emb, stand, WINDOW)
    # the way up is frames 20..34 (34 is the stand pose again, where the clip stops moving)
    expected = [t for t in range(20, 34) if torso[t] >= stand - WINDOW]
    assert 0 < len(expected) < 14  # the window takes the top of the rise only
    np.testing.assert_array_equal(qpos, kneel_and_rise.qpos[expected])
    np.testing.assert_array_equal(qvel, kneel_and_rise.qvel[expected])
    assert np.all(torso[expected] < stand)  # rising still: none is the held stand pose
    assert np.all(qvel[:, 2] > 0)  # the root rises: the way down's same poses are not taken
    with pytest.raises(ConfigError, match="rise_window"):
        rise_frames([kneel_and_rise], emb, stand + 1.0, WINDOW)


def test_a_stand_starts_its_share_of_episodes_from_rise_frames_at_its_first_frame(
    emb, kneel_and_rise
):
    cfg = TrackingConfig(rise_start_prob=0.5, rise_window=WINDOW)
    env = TrackingEnv(emb, stand_library(emb), cfg, STAND, rise_clips=[kneel_and_rise])
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 256))
    qvel = np.asarray(states.pipeline_state.qvel)
    # the stand library holds still (zero velocities); the rise frames move
    rise = np.abs(qvel).max(axis=1) > 1e-6
    assert 0.4 < rise.mean() < 0.6
    phase = np.asarray(states.info["env"].skill.phase)
    assert np.all(phase[rise] == 0.0)  # the reference starts as the controller starts it
    assert 0.02 < np.mean(phase[~rise] == 0.0) < 0.25  # stand starts: 0.1 of all, 0.2 of these
    torso = np.asarray(jax.vmap(env.torso_height)(states.pipeline_state))
    assert np.all(torso[rise] < env.stand_height)
    assert np.all(torso[rise] > env.stand_height - WINDOW - 0.02)  # the reset noise moves it
    qpos = np.asarray(states.pipeline_state.qpos)
    np.testing.assert_allclose(qpos[rise, env.root_qadr : env.root_qadr + 2], 0.0)
    assert not np.asarray(states.done).any()
    # off, no episode starts from a rise frame however many clips the env holds
    off = TrackingEnv(emb, stand_library(emb), TrackingConfig(), STAND, rise_clips=[kneel_and_rise])
    assert off._rise is None


def test_rise_starts_refuse_a_walk_missing_clips_and_shares_over_one(emb, kneel_and_rise):
    cfg = TrackingConfig(rise_start_prob=0.2)
    with pytest.raises(ConfigError, match="stand skill"):
        walk = MotionLibrary.stack([make_clip(emb, "walk", np.tile(emb.default_qpos, (4, 1)), "w")])
        TrackingEnv(emb, walk, cfg, WALK, rise_clips=[kneel_and_rise])
    with pytest.raises(ConfigError, match="kneel clips"):
        TrackingEnv(emb, stand_library(emb), cfg, STAND)
    with pytest.raises(ConfigError, match="sum to at most 1"):
        TrackingConfig(stand_start_prob=0.6, rise_start_prob=0.5)
    with pytest.raises(ConfigError, match="rise_window"):
        TrackingConfig(rise_window=0.0)


def test_registry_feeds_saves_and_reloads_a_stands_rise_clips(emb, kneel_and_rise, tmp_path):
    library = stand_library(emb)
    generated = {"stand": library, "kneel_left": kneel_and_rise, "walk": None}
    base = registry.default_config("stand")
    cfg = dataclasses.replace(
        base, tracking=dataclasses.replace(base.tracking, rise_start_prob=0.2)
    )
    motions = _patched_load(cfg, emb, generated)
    assert isinstance(motions, StandMotions) and motions.rise_clips == (kneel_and_rise,)
    assert _patched_load(base, emb, generated) is library  # without rise starts: the library
    registry.save_motions(tmp_path, motions)
    loaded = registry.load_run_motions(tmp_path, emb, "stand")
    assert isinstance(loaded, StandMotions) and len(loaded.rise_clips) == 1
    np.testing.assert_array_equal(loaded.rise_clips[0].qpos, kneel_and_rise.qpos)
    np.testing.assert_array_equal(loaded.library.qpos, library.qpos)
    assert registry.make_env(emb, cfg, loaded)._rise is not None
    # a motion file of the stand's alone cannot feed them
    path = tmp_path / "stand.npz"
    from hexjax.wbc.motions import clip as motion_clip

    motion_clip.save(library, path)
    with pytest.raises(ConfigError, match="drop --motions"):
        registry.load_motions(emb, dataclasses.replace(cfg, motions=path))


def _patched_load(cfg, emb, generated):
    from hexjax.wbc import motions as motion_lib

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(motion_lib, "load_or_generate", lambda emb, seed: generated)
        return registry.load_motions(emb, cfg)


def _stand_run(folder, emb, motions, skill="stand", rise_start_prob=0.0):
    cfg = registry.default_config(skill)
    tracking = dataclasses.replace(cfg.tracking, rise_start_prob=rise_start_prob)
    cfg = dataclasses.replace(cfg, tracking=tracking)
    registry.save_motions(folder, motions)
    return {"config": checkpoint.to_jsonable(cfg), "robot": emb.name, "skill": skill}


def test_eval_starts_every_episode_from_the_rise_only_when_asked(emb, kneel_and_rise, tmp_path):
    # a stand trained with a fifth of its episodes from the rise
    motions = StandMotions(stand_library(emb), (kneel_and_rise,))
    sidecar = _stand_run(tmp_path, emb, motions, rise_start_prob=0.2)
    env, _, _ = eval_wbc._eval_env(sidecar, tmp_path, EvalConfig(rise_starts=True))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    qvel = np.asarray(jax.jit(jax.vmap(env.reset))(keys).pipeline_state.qvel)
    assert (np.abs(qvel).max(axis=1) > 1e-6).all()  # every start moves: a rise frame
    # by default its evaluation starts as the stands' always did
    env, _, _ = eval_wbc._eval_env(sidecar, tmp_path, EvalConfig())
    assert env.tracking.rise_start_prob == 0.0 and env._rise is None
    assert with_eval_termination(TrackingConfig(rise_start_prob=0.3)).rise_start_prob == 0.0
    # a stand trained without them takes the robot's generated kneel clips
    plain = tmp_path / "plain"
    sidecar_plain = _stand_run(plain, emb, stand_library(emb))
    from hexjax.wbc import motions as motion_lib

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(motion_lib, "load_or_generate", lambda emb, seed: {"kneel_r": kneel_and_rise})
        env, _, _ = eval_wbc._eval_env(sidecar_plain, plain, EvalConfig(rise_starts=True))
    assert env._rise is not None
    walk = tmp_path / "walk"
    sidecar_walk = _stand_run(walk, emb, stand_library(emb), skill="walk")
    with pytest.raises(ConfigError, match="is for a stand"):
        eval_wbc._eval_env(sidecar_walk, walk, EvalConfig(rise_starts=True))


def test_a_stand_observes_and_scores_its_turn_from_the_heading_it_took_over_with(emb):
    root = _root_qadr(emb)
    reward = dataclasses.replace(TrackingConfig().reward, heading=0.4)
    cfg = TrackingConfig(reward=reward, observe_heading=True)
    env = TrackingEnv(emb, stand_library(emb), cfg, STAND)
    carry = env._initial_carry(jax.random.PRNGKey(0))
    carry = carry.replace(origin=jnp.array([0.3, -0.2, np.pi / 2]))  # took over facing +y
    info = SimpleNamespace(skill=carry)
    for yaw, offset in ((np.pi / 2 + 0.3, -0.3), (np.pi / 2 - 0.7, 0.7), (-np.pi + 0.2, -1.77)):
        here = np.array(emb.default_qpos)
        here[root + 3 : root + 7] = geo.yaw_quat(yaw)
        data = _mj_data(emb, here)
        seen = _extra_block(env, env._extra_obs(data, info), "heading_offset")
        np.testing.assert_allclose(seen, [offset], atol=1e-2)
        terms = env._reward_terms(data, data, jnp.zeros(env.action_size), info)
        want = 0.4 * np.exp(-(seen[0] ** 2) / reward.heading_sigma)
        assert float(terms["heading"]) == pytest.approx(want, rel=1e-4)
    plain = TrackingEnv(emb, stand_library(emb), TrackingConfig(), STAND)
    assert plain.observation_size == env.observation_size - 1  # the releases' inputs
    assert float(plain._reward_terms(data, data, jnp.zeros(env.action_size), info)["heading"]) == 0
    walk = MotionLibrary.stack([make_clip(emb, "walk", np.tile(emb.default_qpos, (4, 1)), "w")])
    with pytest.raises(ConfigError, match="yaw-rate commands"):
        TrackingEnv(emb, walk, cfg, WALK)


def _crouch_library(emb) -> tuple[MotionLibrary, np.ndarray]:
    """The stand pose held, and a crouch: 15 frames down from the stand pose, then a hold of 5."""
    crouch = kneel_clip(emb).qpos
    crouch = np.concatenate([crouch, np.repeat(crouch[-1:], 5, axis=0)])
    upright = np.tile(emb.default_qpos, (len(crouch), 1))
    clips = [
        make_clip(emb, "stand", q, n, cyclic=False) for q, n in ((upright, "up"), (crouch, "low"))
    ]
    return MotionLibrary.stack(clips), crouch


def test_a_stand_taking_over_low_retraces_the_squat_from_the_robots_height(emb):
    library, crouch = _crouch_library(emb)
    env = TrackingEnv(emb, library, TrackingConfig(), STAND)
    torso = _torso(emb, crouch)
    carry = env._initial_carry(jax.random.PRNGKey(0))
    carry = carry.replace(command=carry.command.replace(height=jnp.asarray(torso[0])))
    low = env.take_over_low(carry, jnp.asarray((torso[6] + torso[7]) / 2))
    assert (int(low.clip), int(low.from_clip)) == (0, 1)  # the command's clip, after the squat's
    assert float(low.phase) == pytest.approx(-6 / 20)
    track = env._track_qadr
    np.testing.assert_allclose(env.reference_state(low)["q"], crouch[6, track], atol=1e-6)
    refs = []
    for _ in range(10):
        low = env.advance(low, jax.random.PRNGKey(1), sample=False)
        refs.append(np.asarray(env.reference_state(low)["q"]))
    knee = [list(np.asarray(track)).index(a) for a in emb.qpos_adr(["left_knee_joint"])][0]
    bend = np.asarray(refs)[:, knee] - emb.default_qpos[emb.qpos_adr(["left_knee_joint"])[0]]
    assert np.all(np.diff(bend) <= 1e-6) and bend[0] > 0.1  # straightens frame by frame
    np.testing.assert_allclose(refs[-1], crouch[0, track], atol=1e-6)  # up: the stand pose
    standing = env.take_over_low(carry, jnp.asarray(torso[0] + 0.01))
    assert float(standing.phase) == 0.0 and int(standing.from_clip) == int(standing.clip) == 0


def test_the_controller_hands_a_low_kneel_to_a_stand_whose_reference_starts_there(emb):
    from hexjax.wbc.controller import WholeBodyController
    from hexjax.wbc.skills.command import KNEEL, make_command
    from hexjax.wbc.skills.kneel import KneelEnv

    library, _ = _crouch_library(emb)
    stand = TrackingEnv(emb, library, TrackingConfig(), STAND)
    envs = {"stand": stand, "kneel": KneelEnv(emb, [kneel_clip(emb)])}
    policy = lambda obs: jnp.zeros(stand.action_size) + 0.0 * jnp.sum(obs)  # noqa: E731
    data = jax.jit(stand.reset)(jax.random.PRNGKey(0)).pipeline_state
    data = data.replace(site_xpos=data.site_xpos.at[:, 2].add(-0.04))  # 4 cm low: handed over

    def take_over(rise_reference: bool):
        controller = WholeBodyController(
            envs, {"stand": policy, "kneel": policy}, rise_reference=rise_reference
        )
        state = controller.init(make_command(emb, "kneel"), jax.random.PRNGKey(0))
        assert int(state.active) == KNEEL
        _, state = controller.act(state, data, make_command(emb, "stand"))
        return state

    low = take_over(True)
    assert int(low.active) == STAND
    assert float(low.info.skill.phase) < 0 and int(low.info.skill.from_clip) == 1
    plain = take_over(False)
    assert int(plain.active) == STAND and float(plain.info.skill.phase) > 0
