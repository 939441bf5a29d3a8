"""Live mode: arm IK, the base env's arm actions, command injection into a skill carry, and
(slow: MJX compiles for minutes on the CPU) the jitted batch driven by the panel."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from hexjax.viewer import live


def test_arm_ik_reaches_a_reachable_target(compact):
    stand = compact.default_qpos
    arm = compact.parts["left_arm"]
    bent = stand.copy()
    bent[compact.qpos_adr(arm)] += np.linspace(-0.3, 0.4, len(arm))  # a pose the arm can take
    target = live.site_position(compact, bent, "left_hand")
    angles = live.arm_ik(compact, stand, "left_hand", target, arm)
    reached = stand.copy()
    reached[compact.qpos_adr(arm)] = angles
    assert np.linalg.norm(live.site_position(compact, reached, "left_hand") - target) < 5e-3
    start = np.linalg.norm(live.site_position(compact, stand, "left_hand") - target)
    assert start > 0.05  # the test moved the hand


def test_arm_actions_invert_the_base_env_action_map(compact):
    joints = compact.parts["right_arm"]
    ids = compact.actuator_ids(joints)
    angles = compact.default_ctrl[ids] + 0.2
    got_ids, actions = live.arm_actions(compact, 0.5, "right_arm", angles)
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_allclose(actions, 0.4)
    _, saturated = live.arm_actions(compact, 0.5, "right_arm", angles + 5.0)
    np.testing.assert_allclose(saturated, 1.0)


def test_with_command_freezes_the_training_schedule(compact):
    from hexjax.sim.env import EnvInfo
    from hexjax.wbc.skills.command import SkillCarry, SkillInfo, make_command

    command = make_command(compact, "walk", (0.5, 0.0, 0.1))
    zero = jnp.zeros((), jnp.int32)
    stand = make_command(compact)
    carry = SkillCarry(
        command=stand,
        t=zero + 7,
        phase=jnp.zeros(()),
        clip=zero,
        from_clip=zero,
        command_next=zero + 9,
        upper_from=stand.upper,
        upper_to=stand.upper + 1,
        upper_start=zero,
        upper_arrive=zero + 9,
        upper_next=zero + 9,
        direct=jnp.zeros(6),
        direct_from=jnp.zeros(6),
        direct_to=jnp.zeros(6),
        prev_action=jnp.zeros(3),
        origin=jnp.zeros(3),
    )
    base = EnvInfo(
        rng=jnp.zeros(2, jnp.uint32),
        step=zero,
        last_action=jnp.zeros(3),
        action_queue=jnp.zeros((1, 3)),
        latency=zero,
        next_push=zero,
        nonfinite=jnp.zeros((), bool),
    )
    info = SkillInfo(**vars(base), skill=carry, first=carry)
    state = State(
        pipeline_state=None,
        obs=jnp.zeros(1),
        reward=jnp.zeros(()),
        done=jnp.zeros(()),
        metrics={},
        info={"env": info, "other": 1},
    )
    out = live.with_command(state, command).info["env"].skill
    assert int(out.command.mode) == 1 and float(out.command.velocity[0]) == 0.5
    assert int(out.command_next) > 10**9 and int(out.upper_next) > 10**9
    np.testing.assert_array_equal(out.upper_from, command.upper)
    np.testing.assert_array_equal(out.upper_to, command.upper)
    assert int(out.upper_start) == 7


@pytest.mark.slow
def test_live_panel_steps_the_batch_and_poses_the_arm(compact):
    from hexjax.sim.env import HumanoidEnv
    from hexjax.viewer import app

    sim = live.LiveSim(HumanoidEnv(compact), None, num_envs=2)
    server = app.start_server(port=0)
    try:
        panel = live.LivePanel(server, sim)
        panel.env.value = "1"
        panel.arms.value = True
        gizmo = panel.gizmos["left_hand"]
        target = np.asarray(gizmo.position) + np.array([0.1, 0.0, 0.1])
        gizmo.position = target
        panel._on_gizmo("left_hand", "left_arm")
        for _ in range(25):
            panel.tick()
        qpos = sim.qpos(1)
        reached = np.linalg.norm(live.site_position(compact, qpos, "left_hand") - target)
        assert reached < 0.06, reached
        assert qpos[2] > 0.6  # still standing
        np.testing.assert_allclose(panel.robot.frames[1].position, sim.body_pose(1)[0][1])
    finally:
        server.stop()


# --- --task: a simulated task of hexjax.sim.tasks.registry in live mode ------------------------


@pytest.fixture
def no_server(monkeypatch):
    """Fail the test if anything tries to start a viewer server or load a checkpoint."""
    from hexjax.viewer import app

    def refuse(*args, **kwargs):
        raise AssertionError("a server started (or a checkpoint loaded) before the error")

    monkeypatch.setattr(app, "start_server", refuse)
    monkeypatch.setattr(live, "load_skill", refuse)


def test_cli_parses_task_and_variant(monkeypatch):
    from hexjax import view

    calls = []
    monkeypatch.setattr(live, "serve", lambda *a, **kw: calls.append((a, kw)))
    view.run(["live", "--task", "pour", "--variant", "distractors", "--num-envs", "2"])
    ((args, kwargs),) = calls
    assert args == ("compact", None, 2)
    assert kwargs["task"] == "pour" and kwargs["variant"] == "distractors"
    view.run(["live"])
    assert calls[1][1]["task"] is None and calls[1][1]["variant"] == "default"


def test_unknown_task_gives_the_registry_error_before_a_server_starts(no_server):
    from hexjax import view
    from hexjax.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="mirror_pose") as err:
        view.run(["live", "--task", "fly"])
    assert "pour" in str(err.value)


def test_unsupported_robot_gives_the_registry_error_before_a_server_starts(no_server):
    from hexjax import view
    from hexjax.errors import ConfigError, UnknownNameError

    with pytest.raises(ConfigError, match="Robots that can: compact, wheeled"):
        view.run(["live", "--task", "pour", "--robot", "g1"])
    with pytest.raises(UnknownNameError, match="valid robots"):
        view.run(["live", "--task", "pour", "--robot", "r2d2"])
    with pytest.raises(ConfigError, match="cannot do it"):
        view.run(["live", "--task", "box_convey", "--robot", "wheeled"])


def test_unknown_variant_lists_the_tasks_variants(no_server):
    from hexjax.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="distractors"):
        live.serve("compact", task="pour", variant="upside_down")


def test_task_with_ckpt_or_controllers_without_task_is_refused(no_server, tmp_path):
    from hexjax import view
    from hexjax.errors import ConfigError

    with pytest.raises(ConfigError, match="--controllers"):
        view.run(["live", "--task", "pour", "--ckpt", str(tmp_path / "run")])
    with pytest.raises(ConfigError, match="needs --task"):
        view.run(["live", "--variant", "distractors"])
    with pytest.raises(ConfigError, match="needs --task"):
        view.run(["live", "--controllers", str(tmp_path)])
    with pytest.raises(ConfigError, match="holds no skill folder"):
        view.run(["live", "--task", "pour", "--controllers", str(tmp_path)])


def test_task_text_shows_instruction_stage_and_success():
    text = live.task_text("pour water into the cup", "tilt", False)
    assert "pour water into the cup" in text and "tilt" in text and "not yet" in text
    assert "**yes**" in live.task_text("pour water into the cup", "done", True)
    assert live.task_text("a", "b", True) != live.task_text("a", "b", False)
    assert live.stage_name(("reach", "grasp"), 1) == "grasp"
    assert live.stage_name(("reach",), 3) == "stage 3"


@pytest.mark.slow
def test_live_panel_runs_a_task_and_shows_its_status():
    from hexjax.viewer import app

    env = live.load_task("mirror_pose", "compact")
    sim = live.LiveSim(env, None, num_envs=2)
    server = app.start_server(port=0)
    try:
        panel = live.LivePanel(server, sim)
        assert len(panel.robot.frames) == env.embodiment.mj_model.nbody  # props, mannequin too
        panel.mode.value, panel.vx.value = "walk", 0.5
        x0 = sim.qpos(0)[0]
        for _ in range(10):
            panel.tick()
        assert env.task.instruction in panel.task_md.content
        assert "stage" in panel.task_md.content and "success" in panel.task_md.content
        assert sim.qpos(0)[0] > x0 + 0.02  # the kinematic legs follow the GUI velocity
        panel.arms.value = True
        panel._on_gizmo("left_hand", "left_arm")
        ids = sim.emb.actuator_ids(sim.emb.parts["left_arm"])
        np.testing.assert_allclose(sim.targets[ids], panel.upper["left_arm"], atol=1e-6)
    finally:
        server.stop()
