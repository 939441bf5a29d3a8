"""The reference-motion generator: plans followed, checks that pass and that can fail, npz files."""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.errors import DataError, RobotModelError
from hexjax.wbc import motions
from hexjax.wbc.motions import clip as clip_io
from hexjax.wbc.motions import gait
from hexjax.wbc.motions.geometry import measure
from hexjax.wbc.motions.kinematics import forward, shift_root

ROBOT = "compact"
COMMAND = (0.5, 0.1, 0.3)
TINY = motions.MotionConfig(
    gait=motions.GaitConfig(vx=(0.0, 0.5), vy=(0.0,), yaw_rate=(0.0,)),
    stand=motions.StandConfig(
        heights=(0.0, -0.1), pitches=(0.3,), waist_yaws=(0.0,), n_random=1, ramp=0.3, hold=0.1
    ),  # fmt: skip
    squat=motions.SquatConfig(hold=0.1, move=0.4),
    kneel=motions.KneelConfig(sides=("right",), hold=0.1, step=0.4, lower=0.6, hold_kneel=0.2),
)


@pytest.fixture(scope="module")
def emb():
    return embodiment.load(ROBOT)


@pytest.fixture(scope="module")
def solver(emb):
    return motions.IKSolver(emb, motions.IKConfig())


@pytest.fixture(scope="module")
def walk(solver):
    return motions.walk_clip(solver, motions.GaitConfig(), COMMAND, {"seed": 0})


@pytest.fixture(scope="module")
def kneel(solver):
    return motions.kneel_clip(solver, TINY.kneel, "right", {"seed": 0})


@pytest.fixture(scope="module")
def library(emb):
    return motions.generate(emb, TINY, seed=3)


def test_walk_passes_every_check(walk, emb):
    report = motions.check(walk, emb)
    assert report.ok, report.failures
    assert report.max_ik_error < 0.01 and report.min_foot_height > -1e-3
    assert report.min_leg_clearance > 0 and report.joint_limit_excess <= 0


def test_walk_shapes_and_contract(walk, emb):
    m = emb.mj_model
    n = int(round(0.8 / emb.ctrl_dt))
    assert walk.kind == "walk" and walk.cyclic and walk.dt == emb.ctrl_dt
    assert walk.qpos.shape == (n, m.nq) and walk.qvel.shape == (n, m.nv)
    assert walk.site_pos.shape == (n, len(motions.SITE_ROLES), 3) and walk.com.shape == (n, 3)
    assert walk.contact.shape == (n, 2) and walk.contact.dtype == bool
    assert np.all((walk.phase >= 0) & (walk.phase < 1))
    np.testing.assert_allclose(walk.command, COMMAND)
    # Each foot is in the air for (1 - 0.2) / 2 of the cycle, both down for 0.2.
    assert np.isclose((~walk.contact).mean(axis=0), 0.4, atol=0.03).all()
    assert np.isclose(walk.contact.all(axis=1).mean(), 0.2, atol=0.03)


def test_feet_follow_the_plan(walk, emb):
    feet = walk.site_pos[:, :2]  # (T, 2, 3) left, right sole centres
    lift = feet[..., 2] - measure(emb).leg("left").foot_pos[2]
    for i in range(2):
        swing = ~walk.contact[:, i]
        assert abs(lift[swing, i].max() - 0.08) < 0.01  # swing height peaks near the plan
        assert np.all(np.abs(lift[~swing, i]) < 2e-3)
        # A stance foot stays put: within 1 cm over each stance (split at the wrap).
        stance = feet[walk.contact[:, i], i]
        jumps = np.linalg.norm(np.diff(stance, axis=0), axis=1)
        for segment in np.split(stance, np.flatnonzero(jumps > 0.05) + 1):
            assert np.max(np.linalg.norm(segment - segment[0], axis=1)) < 0.01


def test_mean_pelvis_velocity_matches_command(walk, emb):
    geo = measure(emb)
    a = geo.root_dof
    # Body-frame planar velocity from the world-frame linear qvel and the pelvis heading.
    quat = walk.qpos[:, geo.root_qpos + 3 : geo.root_qpos + 7]
    heading = np.arctan2(
        2 * (quat[:, 0] * quat[:, 3] + quat[:, 1] * quat[:, 2]),
        1 - 2 * (quat[:, 2] ** 2 + quat[:, 3] ** 2),
    )
    v = walk.qvel[:, a : a + 2]
    c, s = np.cos(heading), np.sin(heading)
    body = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1).mean(0)
    yaw_rate = walk.qvel[:, a + 5].mean()
    measured = np.array([*body, yaw_rate])
    assert np.all(np.abs(measured - COMMAND) <= 0.1 * np.abs(COMMAND)), measured


def test_walk_cycle_closes(walk, emb):
    m = emb.mj_model
    wrapped = shift_root(emb, walk.qpos[0], walk.root_delta)
    step = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, step, 1.0, walk.qpos[-1], wrapped)
    steps = np.zeros((walk.n_frames - 1, m.nv))
    for t in range(walk.n_frames - 1):
        mujoco.mj_differentiatePos(m, steps[t], 1.0, walk.qpos[t], walk.qpos[t + 1])
    # The last frame flows into the first (moved by the cycle's displacement) like any frame.
    assert np.abs(step).max() <= 1.5 * np.abs(steps).max()
    np.testing.assert_allclose(walk.site_pos[0, :2, 2], walk.site_pos[-1, :2, 2], atol=0.02)


def test_kneel_reaches_the_floor_and_returns(kneel, emb):
    report = motions.check(kneel, emb)
    assert report.ok, report.failures
    radius = measure(emb).leg("right").knee_radius
    assert radius == pytest.approx(emb.mj_model.geom("right_knee").size[0])
    _, _, pos = forward(emb, kneel.qpos, ("geom:right_knee",))
    assert abs(pos[:, 0, 2].min() - radius) < 0.003  # the knee's collider onto the floor, not in
    assert pos[0, 0, 2] > 0.25  # it started standing
    np.testing.assert_allclose(kneel.qpos[-1], emb.default_qpos, atol=1e-3)
    np.testing.assert_allclose(kneel.qpos[0], emb.default_qpos, atol=1e-3)


def test_library_generation(library, emb):
    assert set(library) == {"stand", "walk", "squat", "kneel_right"}
    walk = library["walk"]
    assert walk.qpos.shape[:2] == (2, 40) and walk.commands.shape == (2, 3)
    assert walk.nearest((0.45, 0.0, 0.1)) == 1 and walk.nearest((-0.2, 0, 0)) == 0
    arrays = walk.to_jax()
    k = jax.jit(arrays.nearest)(jnp.array([0.45, 0.0, 0.1]))
    assert int(k) == 1
    np.testing.assert_allclose(jnp.take(arrays.qpos, k, axis=0), walk.qpos[1], rtol=1e-6)
    stand = library["stand"]
    assert len(stand) == 3 and stand.nearest_posture(stand.postures[2]) == 2
    assert all(r.ok for r in motions.check_all(library, emb)), [
        r.failures for r in motions.check_all(library, emb) if not r.ok
    ]


def test_same_seed_same_arrays(library, emb):
    again = motions.generate(emb, TINY, seed=3)
    for key in library:
        np.testing.assert_array_equal(library[key].qpos, again[key].qpos)
    other = motions.stand_postures(emb, TINY.stand, seed=4)
    assert not np.allclose(other, library["stand"].postures)


def test_npz_round_trip(library, walk, tmp_path):
    for obj in (walk, library["walk"]):
        path = tmp_path / f"{type(obj).__name__}.npz"
        motions.save(obj, path)
        back = motions.load(path, robot=ROBOT)
        assert type(back) is type(obj)
        for f in dataclasses.fields(obj):
            a, b = getattr(obj, f.name), getattr(back, f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
                assert a.dtype == b.dtype
            else:
                assert a == b, f.name
    folder = tmp_path / "lib"
    motions.save_motions(library, folder)
    assert set(motions.load_motions(folder, ROBOT)) == set(library)


def test_cached_libraries_of_an_older_generator_are_made_again(library, emb, tmp_path, monkeypatch):
    from hexjax.wbc.motions import library as library_io

    made = []
    monkeypatch.setattr(library_io, "generate", lambda *a: made.append(1) or library)
    meta = {"config": TINY.to_json(), "seed": 3, "version": clip_io.FORMAT_VERSION}
    stale = {k: dataclasses.replace(v, meta=meta) for k, v in library.items()}  # no "generator"
    motions.save_motions(stale, tmp_path / ROBOT)
    motions.load_or_generate(emb, TINY, seed=3, root=tmp_path)
    assert made == [1]  # the stale cache was replaced...
    current = {
        k: dataclasses.replace(v, meta=meta | {"generator": library_io.GENERATOR_VERSION})
        for k, v in library.items()
    }
    motions.save_motions(current, tmp_path / ROBOT)
    motions.load_or_generate(emb, TINY, seed=3, root=tmp_path)
    assert made == [1]  # ...and a current one is read, not made again


def test_wrong_version_or_robot_raise(walk, tmp_path, monkeypatch):
    path = tmp_path / "walk.npz"
    motions.save(walk, path)
    with pytest.raises(DataError, match="regenerate"):
        motions.load(path, robot="g1")
    monkeypatch.setattr(clip_io, "FORMAT_VERSION", clip_io.FORMAT_VERSION + 1)
    with pytest.raises(DataError, match="version"):
        motions.load(path)
    with pytest.raises(DataError):
        motions.load(tmp_path / "missing.npz")


def test_checks_can_fail(walk, emb):
    m = emb.mj_model
    knee = m.joint(measure(emb).leg("left").knee_joint)
    qpos = walk.qpos.copy()
    qpos[5, knee.qposadr[0]] = knee.range[1] + 0.2
    bad = dataclasses.replace(walk, qpos=qpos)
    report = motions.check(bad, emb)
    assert not report.ok and any("limit" in f for f in report.failures)
    assert any("IK error" in f for f in report.failures)  # the foot left its target, too
    sunk = walk.qpos.copy()
    sunk[:, 2] -= 0.01  # the whole robot 1 cm into the floor
    report = motions.check(dataclasses.replace(walk, qpos=sunk), emb)
    assert any("below the floor" in f for f in report.failures)
    crossed = walk.qpos.copy()
    hip_roll = m.joint("left_hip_roll_joint")
    crossed[:, hip_roll.qposadr[0]] = hip_roll.range[0]  # swing the left leg inwards
    report = motions.check(dataclasses.replace(walk, qpos=crossed), emb)
    assert report.min_leg_clearance < 0 and any("overlap" in f for f in report.failures)


def test_wheeled_robots_are_refused(emb):
    wheeled = [n for n in embodiment.names() if not _legged(n)]
    if not wheeled:
        pytest.skip("no wheeled robot registered")
    with pytest.raises(RobotModelError, match="legged") as refused:
        measure(embodiment.load(wheeled[0]))
    assert "pick one of those: compact, tall" in str(refused.value)  # the legged ones, named


def _legged(name: str) -> bool:
    try:
        return embodiment.load(name).legged
    except RobotModelError:
        return True  # not loadable here: not the case this test is about


@pytest.fixture(scope="module")
def tall_solver():
    return motions.IKSolver(embodiment.load("tall"), motions.IKConfig())


def _sole_rolls(emb, clip) -> np.ndarray:
    """(T, 2) each sole's roll about its forward axis (rad)."""
    m, d, geo = emb.mj_model, mujoco.MjData(emb.mj_model), measure(emb)
    rolls = np.zeros((clip.n_frames, 2))
    for t, q in enumerate(clip.qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for i, side in enumerate(("left", "right")):
            rolls[t, i] = np.arcsin(d.site(geo.leg(side).foot_site).xmat.reshape(3, 3)[2, 1])
    return rolls


def test_roll_is_free_only_on_legs_without_an_ankle_roll(tall_solver, solver):
    tall, compact = tall_solver.geo, solver.geo
    assert tall.leg("left").ankle_roll is None and tall.leg("right").ankle_roll is None
    assert compact.leg("left").ankle_roll == "left_ankle_roll_joint"
    for s, expected in ((tall_solver, [0.0, 1.0, 1.0]), (solver, [1.0, 1.0, 1.0])):
        plan = motions.plan_walk(s.geo, motions.GaitConfig(), (0.0, 0.3, 0.0), s.emb.ctrl_dt)
        feet = gait.walk_targets(plan, 0, s.geo, s)[:2]  # frame 0: both soles down
        for foot in feet:
            np.testing.assert_allclose(foot.rot_cost, s.cfg.orientation_cost * np.array(expected))


def test_roll_less_legs_walk_sideways(tall_solver, monkeypatch):
    emb = tall_solver.emb
    clip = motions.walk_clip(tall_solver, motions.GaitConfig(), (0.0, 0.3, 0.0), {})
    report = motions.check(clip, emb)
    assert report.ok, report.failures
    assert report.max_ik_error < 1e-3 and report.min_foot_height > -1e-3
    # The soles do roll (about 9 degrees) and the rolled feet were raised onto their low edges.
    assert np.abs(_sole_rolls(emb, clip)[clip.contact]).max() > np.radians(4)
    plan = motions.plan_walk(tall_solver.geo, motions.GaitConfig(), clip.command, clip.dt)
    assert (clip.target_pos[..., 2] - plan.foot_pos[..., 2]).max() > 2e-3
    # Without the raise the rolled edge sinks; with flat-sole targets the feet miss their places.
    monkeypatch.setattr(gait, "FLOOR_PASSES", 0)
    sunk = motions.check(
        motions.walk_clip(tall_solver, motions.GaitConfig(), clip.command, {}), emb
    )
    assert any("below the floor" in f for f in sunk.failures), sunk.failures
    monkeypatch.undo()
    monkeypatch.setattr(type(tall_solver.geo.leg("left")), "orientation_weights", lambda _: 1.0)
    flat = motions.check(
        motions.walk_clip(tall_solver, motions.GaitConfig(), clip.command, {}), emb
    )
    assert flat.max_ik_error > 0.01 and any("IK error" in f for f in flat.failures)


@pytest.mark.parametrize("robot", ["tall", "h1"])
def test_roll_less_legs_cover_the_lateral_grid(robot):
    """The corners of the default command grid, sideways both ways, pass every check."""
    emb = embodiment.load(robot)
    solver = motions.IKSolver(emb, motions.IKConfig())
    cfg = motions.GaitConfig()
    for command in itertools.product((min(cfg.vx), max(cfg.vx)), (-0.3, 0.3), (-1.0, 1.0)):
        report = motions.check(motions.walk_clip(solver, cfg, command, {}), emb)
        assert report.ok, (command, report.failures)
