"""Replay: qpos rebuilt from recorded episodes, file selection, and the panel driven without a
browser (a real viser server on a free local port, always stopped)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexjax import data as hdata
from hexjax import embodiment
from hexjax.errors import DataError
from hexjax.viewer import app, convert, replay


def test_joint_angles_round_trip_through_an_mcap_file(
    tmp_path, compact, episode_from_qpos, waving_qpos
):
    qpos = waving_qpos(compact, 4)
    path = hdata.write_episode(tmp_path / "ep.mcap", episode_from_qpos(compact, qpos))
    loaded = replay.LoadedEpisode.load(path, compact)
    adr = compact.qpos_adr(compact.joint_names)
    rebuilt = replay.episode_qpos(compact, loaded.episode)
    np.testing.assert_allclose(rebuilt[:, adr], qpos[:, adr], atol=1e-6)
    expected_pos, _ = convert.body_poses(compact.mj_model, rebuilt)
    np.testing.assert_allclose(loaded.body_pos, expected_pos, atol=1e-6)
    assert not loaded.base_recorded  # legged: the floating base is not in the state
    assert "base pose not recorded" in loaded.caption(0)
    assert "step 4/4" in loaded.caption(3) and "success **yes**" in loaded.caption(3)


def test_wheeled_base_is_integrated_from_recorded_velocity(episode_from_qpos):
    emb = embodiment.load("wheeled")
    steps, fps = 50, 50.0
    base = emb.qpos_adr(emb.base_joints)  # x, y, yaw
    dof = emb.dof_adr(emb.base_joints)
    t = np.arange(steps) / fps
    qpos = np.tile(emb.default_qpos, (steps, 1))
    qvel = np.zeros((steps, emb.mj_model.nv))
    # drive forward at 0.4 m/s in the heading frame while turning at 0.5 rad/s
    yaw = emb.default_qpos[base[2]] + 0.5 * t
    qvel[:, dof[0]], qvel[:, dof[1]], qvel[:, dof[2]] = 0.4 * np.cos(yaw), 0.4 * np.sin(yaw), 0.5
    qpos[:, base[2]] = yaw
    qpos[:, base[0]] = emb.default_qpos[base[0]] + 0.8 * (np.sin(yaw) - np.sin(yaw[0]))
    qpos[:, base[1]] = emb.default_qpos[base[1]] - 0.8 * (np.cos(yaw) - np.cos(yaw[0]))
    rebuilt = replay.episode_qpos(emb, episode_from_qpos(emb, qpos, qvel, fps))
    np.testing.assert_allclose(rebuilt[:, base[2]], yaw, atol=1e-5)
    np.testing.assert_allclose(rebuilt[:, base[:2]], qpos[:, base[:2]], atol=0.4 / fps)


def test_episode_of_another_robot_is_refused(compact, episode_from_qpos, waving_qpos):
    tall = embodiment.load("tall")
    episode = episode_from_qpos(tall, waving_qpos(tall, 2))
    with pytest.raises(DataError, match="recorded on 'tall'"):
        replay.episode_qpos(compact, episode)


def _task_episode(emb, episode_from_qpos, task: str, variant: str, steps: int):
    """An episode of ``task`` whose raw qpos is its scene's, as make_data records it, with the
    bottle lifted 1 cm a step; returns it and the scene's model."""
    from hexjax.sim.tasks import registry, scene

    model = registry.make(task, emb.name, variant).scene.embodiment.mj_model
    qpos = np.tile(model.qpos0, (steps, 1))
    adr, _ = scene.free_qpos_adr(model, "bottle")
    qpos[:, adr + 2] += 0.01 * np.arange(steps)
    robot = episode_from_qpos(emb, np.tile(emb.default_qpos, (steps, 1)))
    meta = {"variant": variant}
    return dataclasses.replace(robot, qpos=qpos, task=task, meta=meta), model


def test_task_episode_replays_on_its_scene_with_the_props(tmp_path, compact, episode_from_qpos):
    episode, model = _task_episode(compact, episode_from_qpos, "pour", "distractors", 3)
    assert model.nq > compact.mj_model.nq  # the bottle's free joint and more
    path = hdata.write_episode(tmp_path / "pour.mcap", episode)
    loaded = replay.LoadedEpisode.load(path, compact)
    assert loaded.model.nq == model.nq and "pour/distractors" in loaded.model_name
    bottle = model.body("bottle").id
    np.testing.assert_allclose(np.diff(loaded.body_pos[:, bottle, 2]), 0.01, atol=1e-5)
    server = app.start_server(port=0)
    try:  # the panel draws the scene's bodies, the bottle among them
        panel = replay.ReplayPanel(server, [path])
        panel.step(2)
        np.testing.assert_allclose(
            panel.robot.frames[bottle].position, loaded.body_pos[2, bottle], atol=1e-6
        )
    finally:
        server.stop()


def test_task_episode_of_another_scene_is_refused(compact, episode_from_qpos):
    episode, _ = _task_episode(compact, episode_from_qpos, "pour", "default", 2)
    with pytest.raises(DataError, match="re-record"):  # a task this hexjax does not have
        replay.episode_model(compact, dataclasses.replace(episode, task="juggle"))
    short = dataclasses.replace(episode, qpos=episode.qpos[:, :-1])
    with pytest.raises(DataError, match="scene of pour has"):
        replay.episode_model(compact, short)


def test_episode_files_accept_mcap_only(tmp_path):
    script = tmp_path / "evil.py"
    script.write_text("raise SystemExit('executed')\n")
    with pytest.raises(DataError, match="MCAP episodes only"):
        replay.episode_files(script)
    with pytest.raises(DataError, match="no .mcap episodes"):
        replay.episode_files(tmp_path)
    with pytest.raises(DataError, match="does not exist"):
        replay.episode_files(tmp_path / "missing.mcap")
    (tmp_path / "b.mcap").touch()
    (tmp_path / "a.mcap").touch()
    assert [p.name for p in replay.episode_files(tmp_path)] == ["a.mcap", "b.mcap"]


def test_panel_steps_and_shows_the_frame(tmp_path, compact, episode_from_qpos, waving_qpos):
    episode = episode_from_qpos(compact, waving_qpos(compact, 5))
    path = hdata.write_episode(tmp_path / "ep.mcap", episode)
    server = app.start_server(port=0)
    try:
        panel = replay.ReplayPanel(server, [path])
        assert panel.timeline.max == 4
        panel.step(2)
        assert panel.timeline.value == 2
        np.testing.assert_array_equal(panel.image.image, episode.image[2])
        hip = panel.robot.frames[2]  # the body after the pelvis moves with the joints
        np.testing.assert_allclose(hip.position, panel.current.body_pos[2, 2], atol=1e-6)
        panel.step(10)
        assert panel.timeline.value == 4  # clamped when not playing
        panel.playing = True
        panel.step(1)
        assert panel.timeline.value == 0  # wraps while playing
    finally:
        server.stop()


def test_non_loopback_host_warns(monkeypatch):
    bound = []

    class FakeServer:  # never open a port on a public interface in a test
        def __init__(self, host, port, verbose):
            bound.append((host, port))
            self.scene = type("Scene", (), {"set_up_direction": lambda self, d: None})()

    monkeypatch.setattr(app.viser, "ViserServer", FakeServer)
    assert app.is_loopback("127.0.0.1") and app.is_loopback("localhost") and app.is_loopback("::1")
    assert not app.is_loopback("0.0.0.0") and not app.is_loopback("example.org")
    with pytest.warns(app.ExposedViewerWarning, match="no authentication"):
        app.start_server("0.0.0.0", port=8123)
    assert bound == [("0.0.0.0", 8123)]


def test_cli_refuses_a_missing_episode_before_serving(tmp_path):
    from hexjax import view

    with pytest.raises(DataError, match="does not exist"):
        view.run(["replay", str(tmp_path / "nope.mcap")])
    with pytest.raises(SystemExit):
        view.run(["play"])  # unknown subcommand: tyro lists replay and live


def test_cli_prints_bad_input_as_one_error_line(tmp_path, capsys):
    from hexjax import view

    text = tmp_path / "notes.txt"
    text.write_text("not an episode")
    assert view.main(["replay", str(text)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "MCAP episodes only" in err
    assert "Traceback" not in err
