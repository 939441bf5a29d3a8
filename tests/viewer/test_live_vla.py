"""Live mode with a HEX policy: forecast -> ghost qpos, chunk -> hand paths, routing -> heatmap
weights, the refusals of bad input before a server starts, and (slow) the panel stepping a tiny
untrained policy on a task env through the rollout's own plan/execute functions."""

from __future__ import annotations

import numpy as np
import pytest
import tiny_vla

from hexjax.embodiment.parts import (
    MAX_PART_STATE_DIM,
    NUM_PARTS,
    PART_INDEX,
)
from hexjax.errors import CheckpointError, ConfigError, UnknownNameError
from hexjax.viewer import app, convert, live, live_vla, overlays

# --- pure conversions --------------------------------------------------------------------------


def test_ghost_qpos_unnormalises_the_forecast_into_the_part_joints(compact):
    arm = compact.parts["left_arm"]
    n, p = len(arm), PART_INDEX["left_arm"]
    q01 = -np.ones((2, NUM_PARTS, MAX_PART_STATE_DIM), np.float32)
    q99 = np.ones_like(q01)
    lo, hi = np.linspace(-1.0, 0.0, n), np.linspace(0.5, 2.0, n)  # compact's arm quantiles
    q01[1, p, :n], q99[1, p, :n] = lo, hi
    q01[0, p, :n], q99[0, p, :n] = lo - 1.0, hi + 2.0  # another robot's: a different scale
    stats = tiny_vla.stats(("tall", "compact"), q01, q99)
    true = np.linspace(-0.4, 0.9, n).astype(np.float32)  # the joint angles to recover
    future = np.zeros((2, NUM_PARTS, MAX_PART_STATE_DIM), np.float32)
    future[1, p, :n] = (true - (lo + hi) / 2) / ((hi - lo) / 2)  # normalised, step 2 of 2
    future[1, p, n : 2 * n] = 0.77  # the velocities: not positions, must not land in qpos
    base = compact.default_qpos.copy()
    base[:3] = [0.4, -0.2, 0.9]  # the root pose comes from the current state

    qpos = live_vla.ghost_qpos(compact, stats, "compact", future, base)
    assert qpos.shape == (2, compact.mj_model.nq)
    adr = compact.qpos_adr(arm)
    np.testing.assert_allclose(qpos[1, adr], true, atol=1e-6)
    np.testing.assert_array_equal(qpos[:, :7], np.broadcast_to(base[:7], (2, 7)))
    np.testing.assert_allclose(qpos[0, adr], (lo + hi) / 2, atol=1e-6)  # 0 -> the centre
    others = np.setdiff1d(np.arange(7, compact.mj_model.nq), compact.qpos_adr(compact.joint_names))
    np.testing.assert_array_equal(qpos[1, others], base[others])  # nothing else written
    assert not np.isclose(qpos[1, adr], 0.77).any()
    # the statistics of the wrong robot give other angles; an unknown robot is refused
    wrong = live_vla.ghost_qpos(compact, stats, "tall", future, base)
    assert np.abs(wrong[1, adr] - true).max() > 0.1
    with pytest.raises(UnknownNameError, match="tall"):
        live_vla.ghost_qpos(compact, stats, "g1", future, base)


def test_hand_paths_follow_the_planned_arm_targets(compact):
    stand = compact.default_qpos
    arm = compact.parts["left_arm"]
    act = compact.actuator_ids(arm)
    targets = np.tile(compact.default_ctrl, (3, 1))
    targets[2, act] += 0.4  # the last chunk step bends the left arm
    paths = live_vla.hand_paths(compact, stand, targets)
    assert paths.shape == (2, 3, 3)
    start = live.site_position(compact, stand, "left_hand")
    np.testing.assert_allclose(paths[0, 0], start, atol=1e-5)
    bent = stand.copy()
    bent[compact.qpos_adr(arm)] = targets[2, act]
    np.testing.assert_allclose(paths[0, 2], live.site_position(compact, bent, "left_hand"), 1e-5)
    assert np.linalg.norm(paths[0, 2] - start) > 0.05
    np.testing.assert_allclose(paths[1, 2], paths[1, 0], atol=1e-6)  # the right hand stays


def test_routing_weights_put_the_gate_weight_on_the_chosen_expert():
    expert = np.array([[2, 0, 1]] + [[0, 0, 0]] * (NUM_PARTS - 1))  # (P, S)
    weight = np.array([[0.7, 1.0, 0.25]] + [[1.0] * 3] * (NUM_PARTS - 1))
    w = live_vla.routing_weights(expert, weight, 4)
    assert w.shape == (3, NUM_PARTS, 4)
    np.testing.assert_allclose(w[0, 0], [0.1, 0.1, 0.7, 0.1])
    np.testing.assert_allclose(w[1, 0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(w.sum(-1), 1.0)
    image = overlays.routing_image(w, cell=(1, 1))  # (P, S, 3)
    # gate 0.7 of 4 experts: expert 2's colour, (0.7 - 0.25) / 0.75 = 0.6 of the way from white
    paler = np.round(255 - 0.6 * (255 - overlays.EXPERT_PALETTE[2].astype(float)))
    np.testing.assert_array_equal(image[0, 0], paler)
    np.testing.assert_array_equal(image[0, 1], overlays.EXPERT_PALETTE[0])  # a certain gate
    np.testing.assert_array_equal(image[0, 2], [255, 255, 255])  # 0.25 of 4: a uniform gate


def test_ghost_of_a_task_scene_draws_the_robot_only(monkeypatch):
    from hexjax.sim.tasks import registry

    emb = registry.make_env("mirror_pose", "compact").embodiment
    m = emb.mj_model
    robot = set(overlays.robot_bodies(emb))
    person = m.body("person").id
    assert emb.site_id("imu") >= 0 and m.site_bodyid[emb.site_id("imu")] in robot
    assert person not in robot and 0 not in robot
    # draw every visible geom (props included), so the ghost has props to leave out
    visible = [g for g in range(m.ngeom) if convert.geom_rgba(m, g)[3] > 0]
    monkeypatch.setattr(convert, "drawn_geoms", lambda model, groups=None: visible)
    server = app.start_server(port=0)
    try:
        ghost = overlays.GhostRobot(server, emb)
        names = convert.body_names(m)
        drawn = {mesh.name.split("/")[2] for mesh in ghost.scene.meshes}
        assert drawn and drawn <= {names[b] for b in robot}
        full = app.RobotScene(server, m, root="/full", robot_only=True)
        assert any(names[person] in mesh.name for mesh in full.meshes)
        assert len(full.meshes) > len(ghost.scene.meshes)
    finally:
        server.stop()


# --- bad input: refused before a server starts ------------------------------------------------


@pytest.fixture
def no_server(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a server started (or a policy compiled) before the error")

    monkeypatch.setattr(app, "start_server", refuse)
    monkeypatch.setattr(live_vla.VLASim, "reset", refuse)


def test_cli_passes_the_vla_run(monkeypatch, tmp_path):
    from hexjax import view

    calls = []
    monkeypatch.setattr(live, "serve", lambda *a, **kw: calls.append((a, kw)))
    view.run(["live", "--vla", str(tmp_path), "--task", "pour"])
    ((args, kwargs),) = calls
    assert args[0] is None  # the robot defaults to the run's first embodiment
    assert kwargs["vla"] == tmp_path and kwargs["task"] == "pour"


def test_vla_option_combinations_are_refused(no_server, tmp_path):
    from hexjax import view

    with pytest.raises(ConfigError, match="pass one of them"):
        view.run(["live", "--vla", str(tmp_path), "--ckpt", str(tmp_path), "--task", "pour"])
    with pytest.raises(ConfigError, match="needs --task"):
        view.run(["live", "--vla", str(tmp_path)])


def test_a_folder_that_is_not_a_run_names_train_vla(no_server, tmp_path):
    from hexjax import view

    with pytest.raises(CheckpointError, match="hexjax.train_vla"):
        view.run(["live", "--vla", str(tmp_path), "--task", "mirror_pose"])


def test_a_robot_the_run_was_not_trained_on_is_refused(no_server):
    vla = tiny_vla.vla(("compact", "wheeled"))
    with pytest.raises(ConfigError, match="trained on compact, wheeled, not 'tall'.*--robot"):
        live.serve("tall", task="mirror_pose", vla=vla)
    with pytest.raises(UnknownNameError, match="mirror_pose"):
        live.serve("compact", task="fly", vla=vla)  # the task registry's own error


def test_a_camera_the_policy_cannot_read_is_refused(no_server):
    from hexjax.sim.camera import CameraConfig

    vla = tiny_vla.vla()
    env = live.load_task("mirror_pose", "compact", camera=CameraConfig(width=16, height=16))
    with pytest.raises(ConfigError, match=r"16x16.*TaskConfig\(camera=vla.camera\(\)\)"):
        live_vla.VLASim(env, vla, 1)
    with pytest.raises(ConfigError, match="no camera"):
        live_vla.VLASim(live.load_task("mirror_pose", "compact"), vla, 1)


# --- the panel, headless -----------------------------------------------------------------------


@pytest.mark.slow
def test_live_vla_panel_runs_the_hierarchy_and_draws_the_policy_output():
    vla = tiny_vla.vla(replan_every=3, blend_steps=2)
    sim = live_vla.make_sim(vla, "mirror_pose", None, "default", 2)
    assert sim.task.robot == "compact" and sim.env.camera_config.width == 32
    server = app.start_server(port=0)
    try:
        panel = live_vla.VLAPanel(server, sim)
        assert panel.gizmos == {}  # the policy drives: no GUI command
        for _ in range(4):
            panel.tick()
        assert (sim.chunks, sim.k, sim.t) == (2, 1, 4)  # replanned after 3 steps
        assert sim.plan.targets.shape == (2, 6, sim.emb.mj_model.nu)  # the whole chunk decoded
        # the policy drives the arms away from the stand pose
        arm = sim.emb.actuator_ids(sim.emb.parts["left_arm"])
        assert np.abs(np.asarray(sim.prev)[:, arm] - sim.emb.default_ctrl[arm]).max() > 1e-3
        assert sim.task.instruction in panel.task_md.content
        assert "chunk 2" in panel.status.content and "step 4" in panel.status.content

        # ghost: the forecast's last step at the current root, drawn for env 0
        future = np.asarray(sim.plan.output.future_states[0, -1])
        want = live_vla.ghost_qpos(sim.emb, vla.stats, "compact", future[None], sim.qpos(0))
        pos, _ = convert.body_poses(sim.emb.mj_model, want)
        assert panel.ghost.scene.visible
        np.testing.assert_allclose(panel.ghost.scene.frames[3].position, pos[0, 3], atol=1e-5)
        # hand paths of the chunk (6 steps -> 5 segments per hand) and the routing heatmap
        assert len(panel.paths.handles) == 2
        slots = vla.model_config.upp.time_slots
        assert panel.routing.image.image.shape == (NUM_PARTS * 12, slots * 4, 3)

        panel.env.value, panel.layer.value, panel.paused = "1", "out", True
        panel.tick()  # paused: nothing steps, env 1's overlays are drawn
        assert sim.t == 4
        r = sim.plan.output.routing
        want = live_vla.routing_weights(
            np.asarray(r.moe_out_expert[1]), np.asarray(r.moe_out_weight[1]), 4
        )
        np.testing.assert_array_equal(panel.routing.image.image, overlays.routing_image(want))
        panel.show_ghost.value = False
        panel.tick()
        assert not panel.ghost.scene.visible
    finally:
        server.stop()
