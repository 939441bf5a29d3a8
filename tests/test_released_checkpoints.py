"""The checkpoints committed under ckpts/: complete manifests, and skills that still do their job.

Each released whole-body skill is loaded as a user loads it and run in plain C MuJoCo (the
sim-to-sim path of ``eval_wbc --backend mujoco``) for a few short episodes under random commands,
arm targets and pushes, with the code as it is now: a change to the env, the observation or the
controller that breaks a trained policy fails here.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from hexjax import eval_wbc
from hexjax.errors import ConfigError
from hexjax.eval_wbc import EvalArgs, evaluate
from hexjax.sim.tasks import geometry as geo
from hexjax.wbc import checkpoint
from hexjax.wbc.amp_state import DISCRIMINATOR_ITEMS
from hexjax.wbc.skills.registry import EvalConfig

CKPTS = Path(__file__).resolve().parents[1] / "ckpts"
RELEASES = sorted(
    p.parent for p in CKPTS.glob("*/*/manifest.json") if p.parent.parent.name != "vla"
)


def test_the_walk_controller_is_released():
    assert CKPTS / "compact" / "walk" in RELEASES


@pytest.mark.parametrize("release", RELEASES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_manifest_names_what_trained_the_release(release):
    manifest = json.loads((release / "manifest.json").read_text())
    assert manifest["kind"] == "wbc"
    assert (manifest["robot"], manifest["skill"]) == (release.parent.name, release.name)
    assert re.fullmatch(r"[0-9a-f]{40}", manifest["git_commit"])
    assert manifest["card"].startswith("NVIDIA") and manifest["wall_time_s"] > 0
    assert manifest["config"]["robot"] == manifest["robot"]
    # One checkpoint, the manifest's step, and the evaluations it reports.
    assert checkpoint.saved_steps(release) == [manifest["step"]]
    evals = {k: v["step"] for k, v in manifest["metrics"].items() if k != "training"}
    assert "eval" in evals and set(evals.values()) == {manifest["step"]}, evals
    # A kneel keeps the discriminator that ``--init-from`` it takes over, not the optimisers.
    learner = checkpoint.restore_learner(release, manifest["step"])
    if manifest["skill"] == "kneel":
        assert set(learner) == set(DISCRIMINATOR_ITEMS)
    else:
        assert learner is None


@pytest.mark.parametrize("release", RELEASES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_released_skill_keeps_the_robot_up_in_c_mujoco(release):
    manifest = json.loads((release / "manifest.json").read_text())
    before = {p: p.read_bytes() for p in release.iterdir() if p.is_file()}
    kneel = manifest["skill"] == "kneel"
    # The kneel is commanded for the first half of an episode: 5 s to go down (3 s) and hold.
    # Its releases fall in 3 % (g1) and 19 % (compact) of 20 s episodes (C MuJoCo, 32), so four
    # episodes may hold one fall (g1/kneel, seed 7: one, 9.9 s in, as it stands up); a broken
    # policy falls in most.
    seconds, episodes = (10.0, 4) if kneel else (6.0, 2)
    short = EvalConfig(episodes=episodes, seconds=seconds, seed=7, max_cpu_episodes=episodes)
    metrics = evaluate(EvalArgs(ckpt=release, backend="mujoco", eval=short))
    assert metrics["step"] == manifest["step"] and metrics["episodes"] == episodes
    assert metrics["seed"] == 7 and metrics["hand_fraction"] is None  # the file says what ran
    assert metrics["fall_rate"] <= (0.25 if kneel else 0.0)
    if manifest["skill"] == "walk":
        assert metrics["forward_velocity_error"] < 0.2  # released: 0.081-0.084 over 32 x 20 s
    if kneel:  # down to the kneel height in every episode, and back up to the stand's
        assert metrics["kneel_reached"] == 1.0 and metrics["kneel_success"] >= 0.75
    # No --out: the release's own evaluations are left as released.
    assert eval_wbc.is_release(release)
    assert {p: p.read_bytes() for p in release.iterdir() if p.is_file()} == before


def test_evaluation_without_pushes_leaves_the_robot_unkicked():
    policy = checkpoint.load_policy(CKPTS / "compact" / "kneel")
    velocity = {}
    for pushes in (True, False):
        env, _, kneel = eval_wbc._eval_env(policy.sidecar, policy.run, EvalConfig(pushes=pushes))
        assert kneel and env.config.push.enabled is pushes
        data = mjx.make_data(env.sys)
        due = SimpleNamespace(step=jnp.int32(10), next_push=jnp.int32(10))  # a push due now
        pushed = env._maybe_push(data, due, jax.random.PRNGKey(1))
        velocity[pushes] = np.asarray(pushed.qvel[:2] - data.qvel[:2])
    assert np.linalg.norm(velocity[True]) > 0.01  # the kick the evaluation gives by default
    assert np.all(velocity[False] == 0.0)


def test_evaluation_can_drive_the_hands_and_head_as_a_task_does():
    """``--eval.hand-fraction`` / ``--eval.head-fraction`` override what the run trained with, so
    that two runs trained with different shares are compared under the same commands."""
    from hexjax import embodiment

    policy = checkpoint.load_policy(CKPTS / "compact" / "kneel")
    trained = policy.sidecar["config"]["kneel"]["command"]

    def driven(**fractions):
        env, _, _ = eval_wbc._eval_env(policy.sidecar, policy.run, EvalConfig(**fractions))
        return set(env.driven_names)

    body = embodiment.load(policy.sidecar["robot"])
    fingers = set(body.parts["left_hand"]) | set(body.parts["right_hand"])
    head = set(body.parts["head"])
    assert fingers and head
    as_trained = driven()
    assert bool(as_trained & fingers) == bool(trained.get("hand_fraction"))
    assert bool(as_trained & head) == bool(trained.get("head_fraction"))
    for share in (0.0, 1.0):
        assert bool(driven(hand_fraction=share) & fingers) == bool(share)
        assert bool(driven(head_fraction=share) & head) == bool(share)
    with pytest.raises(ConfigError, match="hand_fraction must be in"):
        EvalConfig(hand_fraction=1.5)


def test_evaluation_never_ends_an_episode_on_the_kneels_place_or_heading():
    """Training may end episodes on the place and the turn; the evaluation measures them."""
    import copy

    policy = checkpoint.load_policy(CKPTS / "compact" / "kneel")
    sidecar = copy.deepcopy(policy.sidecar)
    sidecar["config"]["kneel"] |= {"max_position_error": 0.1, "max_heading_error": 0.1}
    env, _, _ = eval_wbc._eval_env(sidecar, policy.run, EvalConfig())
    assert env.kneel.max_position_error is None and env.kneel.max_heading_error is None
    data = mjx.make_data(env.sys)
    qpos = data.qpos.at[:2].set(jnp.array([0.5, 0.5]))  # 0.7 m off the path, turned 1 rad
    qpos = qpos.at[3:7].set(geo.yaw_quat(jnp.asarray(1.0)))
    carry = env._initial_carry(jax.random.PRNGKey(0))
    assert not bool(env._terminated(data.replace(qpos=qpos), SimpleNamespace(skill=carry)))


KNEELERS = sorted(p.parent.parent.name for p in CKPTS.glob("*/kneel/manifest.json"))


@pytest.mark.slow
@pytest.mark.parametrize("robot", KNEELERS)
def test_released_controller_kneels_from_a_stand_and_stands_back_up(robot):
    """The path a task takes: the controller built from ``ckpts/<robot>`` hands a standing robot
    to the released kneel and back to the released stand (MJX, one robot; 2 min a robot on 2
    cores)."""
    from hexjax.wbc.controller import MODES, WholeBodyController
    from hexjax.wbc.skills.command import make_command

    controller = WholeBodyController.from_release(CKPTS / robot, robot)
    env = controller.envs[0]
    data = env.reset(jax.random.PRNGKey(0)).pipeline_state
    stand = make_command(env.embodiment, "stand")
    second = int(round(1 / env.embodiment.ctrl_dt))
    kneel, up = MODES.index("kneel"), MODES.index("stand")
    modes = jnp.asarray([up] * second + [kneel] * 6 * second + [up] * 6 * second)

    def run(carry, mode):
        data, state = carry
        data, state = controller.step(state, data, stand.replace(mode=mode))
        return (data, state), (data.qpos[2], state.active)

    state = controller.init(stand, jax.random.PRNGKey(1))
    _, (z, active) = jax.jit(lambda c: jax.lax.scan(run, c, modes))((data, state))
    z, active = np.asarray(z), np.asarray(active)  # z: the floating base's height
    start = z[second - 1]
    assert len(set(active.tolist())) == 2  # the stand's policy, the kneel's, the stand's again
    assert z[6 * second : 7 * second].max() < 0.8 * start  # down (G1: 0.75 m -> 0.50 m)
    assert z.min() > 0.4 * start  # never on the floor
    assert abs(z[-second:].mean() - start) < 0.05  # up again at the stand's height
