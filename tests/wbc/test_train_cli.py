"""``python -m hexjax.train_wbc`` / ``hexjax.eval_wbc``: flags, refusals, checkpoint errors, and a
tiny train -> resume -> evaluate run (slow: three MJX programs compile on the CPU)."""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tyro
from test_skills import kneel_clip, walk_library
from toy_envs import PointMassReach

from hexjax import embodiment, eval_wbc, train_wbc
from hexjax.errors import CheckpointError, ConfigError, UnknownNameError
from hexjax.wbc import checkpoint
from hexjax.wbc.motions import clip as motion_clip
from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.registry import EvalConfig, TrainConfig, default_config

TINY_PPO = dict(
    num_timesteps=64,  # two PPO iterations of 4 envs x 2 minibatches x 4 steps x batch 4 / 4
    num_envs=4,
    batch_size=4,
    num_minibatches=2,
    unroll_length=4,
    episode_length=20,
    num_evals=0,  # no brax evaluation program to compile
    policy_hidden_layer_sizes=(16,),
    value_hidden_layer_sizes=(16,),
)
TRACKING_KEYS = {
    "fall_rate",
    "forward_velocity_error",
    "planar_velocity_error",
    "yaw_rate_error",
    "pose_rms_error",
    "foot_position_error",
}


def _flags(argv: dict) -> list[str]:
    out = []
    for k, v in argv.items():
        out += [f"--{k}", *(str(x) for x in (v if isinstance(v, tuple) else (v,)))]
    return out


def _tiny_args(out: Path, motions: Path, **extra) -> list[str]:
    ppo = {f"ppo.{k.replace('_', '-')}": v for k, v in TINY_PPO.items()}
    evals = {"eval.episodes": 2, "eval.seconds": 1.5, "eval.max-cpu-episodes": 1}
    return [
        "--robot",
        "compact",
        "--skill",
        "walk",
        "--out",
        str(out),
        "--motions",
        str(motions),
    ] + (_flags(ppo | evals | extra))


@pytest.fixture(scope="module")
def walk_motions(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("motions") / "walk.npz"
    motion_clip.save(walk_library(embodiment.load("compact")), path)
    return path


FAKE_BLOCKS = (("parts", 3), ("command", 2))  # a fake run's observation


def _fake_run(
    folder: Path,
    robot: str = "compact",
    skill: str = "walk",
    blocks=FAKE_BLOCKS,
    cfg: TrainConfig | None = None,
    observation_size: int | None = None,
) -> Path:
    """A run folder with a sidecar and an untrained checkpoint (no MJX, no training); with
    ``blocks=None`` its sidecar gives ``observation_size`` and no blocks, as older runs' did."""
    ppo = dataclasses.replace(PPOConfig(), **{k: v for k, v in TINY_PPO.items()})
    cfg = cfg or dataclasses.replace(default_config(skill), robot=robot, ppo=ppo, out=folder)
    run = checkpoint.prepare_run(folder, overwrite=False, resume=False)
    sidecar = {
        "robot": robot,
        "skill": skill,
        "config": checkpoint.to_jsonable(cfg),
        "observation_size": observation_size or sum(n for _, n in blocks),
        "action_size": 2,
    }
    if blocks is not None:
        sidecar["observation_blocks"] = [list(b) for b in blocks]
    checkpoint.write_sidecar(run, sidecar)
    normalizer, params = checkpoint._templates(checkpoint.read_sidecar(run))
    checkpoint.save(run, 7, (normalizer, params["policy"], params["value"]))
    return run


# --- flags and refusals ------------------------------------------------------------------------
def _leaf_flags(cls, prefix: str = "") -> list[str]:
    flags = []
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if typing.get_origin(hint) is typing.Annotated:
            if tyro.conf.Suppress in hint.__metadata__:
                continue  # not on the command line (AMPConfig.ppo: --ppo.* stands for it)
            hint = hint.__origin__
        name = f"{prefix}{f.name.replace('_', '-')}"
        if dataclasses.is_dataclass(hint):
            flags += _leaf_flags(hint, f"{name}.")
        else:
            flags.append(f"--{name}")
    return flags


def test_help_lists_every_field(capsys):
    with pytest.raises(SystemExit):
        train_wbc.parse(["--skill", "kneel", "--help"])
    text = capsys.readouterr().out
    flags = _leaf_flags(TrainConfig)
    assert len(flags) > 80
    missing = [f for f in flags if f not in text]
    assert not missing, missing


def test_unknown_skill_and_robot_errors_list_the_valid_names(tmp_path, capsys):
    with pytest.raises(UnknownNameError, match="stand, walk"):
        train_wbc.parse(["--skill", "run"])
    assert train_wbc.main(["--skill", "run"]) == 2
    assert "valid skills are: kneel, stand, walk" in capsys.readouterr().err
    cfg = TrainConfig(robot="nope", out=tmp_path / "x")
    with pytest.raises(UnknownNameError, match="compact"):
        train_wbc.train(cfg)
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_an_existing_run_is_refused_without_overwrite(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="--overwrite"):
        train_wbc.train(TrainConfig(out=tmp_path / "run"))
    assert (tmp_path / "run" / "keep.txt").read_text() == "mine"
    with pytest.raises(ConfigError, match="exclude"):
        checkpoint.prepare_run(tmp_path / "run", overwrite=True, resume=True)


def test_resume_refuses_missing_runs_and_other_skills(tmp_path):
    with pytest.raises(CheckpointError, match="without --resume"):
        train_wbc.train(TrainConfig(out=tmp_path / "none", resume=True))
    run = _fake_run(tmp_path / "walk")
    with pytest.raises(CheckpointError, match="skill 'walk', not 'stand'"):
        train_wbc.train(dataclasses.replace(default_config("stand"), out=run, resume=True))
    with pytest.raises(CheckpointError, match="skill 'walk', not 'kneel'"):  # kneel resumes too
        train_wbc.train(dataclasses.replace(default_config("kneel"), out=run, resume=True))
    # A format-1 run (no format_version, no reference_feedforward): trained without feed-forward.
    sidecar = json.loads((run / "run.json").read_text())
    del sidecar["config"]["tracking"]["reference_feedforward"]
    (run / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="--tracking.no-reference-feedforward"):
        train_wbc.train(dataclasses.replace(default_config("walk"), out=run, resume=True))
    # A format-2 run observed no reference.
    sidecar["format_version"] = 2
    del sidecar["config"]["tracking"]["observe_reference"]
    (run / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="--tracking.no-observe-reference"):
        train_wbc.train(dataclasses.replace(default_config("walk"), out=run, resume=True))
    # A format-3 kneel run: its leg actions were offsets from the stand pose.
    kneel = _fake_run(tmp_path / "kneel", skill="kneel")
    sidecar = json.loads((kneel / "run.json").read_text())
    sidecar["format_version"] = 3
    del sidecar["config"]["kneel"]["posture_feedforward"]
    (kneel / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="--kneel.no-posture-feedforward"):
        train_wbc.train(dataclasses.replace(default_config("kneel"), out=kneel, resume=True))
    # A format-4 kneel run (the 70 M release's): its policy did not observe its base offset.
    sidecar["format_version"] = 4
    del sidecar["config"]["kneel"]["observe_position"]
    (kneel / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="--kneel.no-observe-position"):
        train_wbc.train(dataclasses.replace(default_config("kneel"), out=kneel, resume=True))


def test_init_from_refuses_runs_whose_policy_does_not_fit(tmp_path):
    source = _fake_run(tmp_path / "walk")  # FAKE_BLOCKS, action 2, TINY_PPO's networks
    ppo = dataclasses.replace(PPOConfig(), **TINY_PPO)
    cfg = dataclasses.replace(default_config("stand"), ppo=ppo, init_from=str(source))
    params, record = train_wbc.init_params(cfg, FAKE_BLOCKS, 2)
    step, saved = checkpoint.restore(source, checkpoint.read_sidecar(source))
    assert record["run"] == str(source) and record["step"] == step == 7
    assert record["skill"] == "walk" and record["observation_blocks"] == [
        ["parts", 3],
        ["command", 2],
    ]
    for got, want in zip(jax.tree.leaves(params), jax.tree.leaves(saved), strict=True):
        np.testing.assert_array_equal(got, want)

    with pytest.raises(CheckpointError, match="block 'parts' has 3 entries in the source, 4 here"):
        train_wbc.init_params(cfg, (("parts", 4), ("command", 2)), 2)
    with pytest.raises(CheckpointError, match="action_size 2, this run's 3"):
        train_wbc.init_params(cfg, FAKE_BLOCKS, 3)
    wider = dataclasses.replace(ppo, policy_hidden_layer_sizes=(32,))
    with pytest.raises(CheckpointError, match="--ppo.policy-hidden-layer-sizes"):
        train_wbc.init_params(dataclasses.replace(cfg, ppo=wider), FAKE_BLOCKS, 2)
    with pytest.raises(CheckpointError, match="robot 'compact', not 'g1'"):
        train_wbc.init_params(dataclasses.replace(cfg, robot="g1"), FAKE_BLOCKS, 2)
    missing = dataclasses.replace(cfg, init_from=str(tmp_path / "none"))
    with pytest.raises(CheckpointError, match="no such run folder.*--init-from None"):
        train_wbc.init_params(missing, FAKE_BLOCKS, 2)
    with pytest.raises(CheckpointError, match="own folder.*--resume"):
        train_wbc.init_params(cfg, FAKE_BLOCKS, 2, out=source)
    # "{robot}" is --robot's name: ckpts/{robot}/walk for any robot
    robot_path = str(tmp_path / "{robot}_walk")
    _fake_run(tmp_path / "compact_walk")
    started = train_wbc.init_params(dataclasses.replace(cfg, init_from=robot_path), FAKE_BLOCKS, 2)
    assert started[1]["run"] == str(tmp_path / "compact_walk")
    # A kneel (AMP) starts from a stand, whose tracking inputs it drops, and is a source too.
    kneel = dataclasses.replace(default_config("kneel"), ppo=ppo, init_from=str(source))
    assert train_wbc.init_params(kneel, FAKE_BLOCKS[:1], 2)[1]["skill"] == "walk"
    kneel_run = _fake_run(tmp_path / "kneel", skill="kneel")
    from_kneel = dataclasses.replace(cfg, init_from=str(kneel_run))
    assert train_wbc.init_params(from_kneel, FAKE_BLOCKS, 2)[1]["skill"] == "kneel"
    # A kneel from a kneel takes over its discriminator: it must be of the same sizes.
    kneel_from_kneel = dataclasses.replace(kneel, init_from=str(kneel_run))
    assert train_wbc.init_params(kneel_from_kneel, FAKE_BLOCKS[:1], 2)[1]["skill"] == "kneel"
    other_disc = dataclasses.replace(kneel.amp, disc_hidden_layer_sizes=(8,))
    with pytest.raises(CheckpointError, match="--amp.disc-hidden-layer-sizes"):
        train_wbc.init_params(
            dataclasses.replace(kneel_from_kneel, amp=other_disc), FAKE_BLOCKS[:1], 2
        )
    # A policy switch the source was trained without (format 2: no reference in its input).
    sidecar = json.loads((source / "run.json").read_text())
    sidecar["format_version"] = 2
    del sidecar["config"]["tracking"]["observe_reference"]
    (source / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="start from it with --tracking.no-observe-reference"):
        train_wbc.init_params(cfg, FAKE_BLOCKS, 2)
    assert train_wbc.init_params(kneel, FAKE_BLOCKS[:1], 2)  # the kneel has no such switch


def test_init_from_a_run_without_blocks_builds_its_env_to_read_them(tmp_path, walk_motions):
    from hexjax.wbc.skills import registry

    ppo = dataclasses.replace(PPOConfig(), **TINY_PPO)
    cfg = dataclasses.replace(default_config("walk"), ppo=ppo, motions=walk_motions)
    emb = embodiment.load("compact")
    motions = registry.load_motions(emb, cfg)
    blocks = registry.make_env(emb, cfg, motions).observation_blocks()
    assert [name for name, _ in blocks][:3] == ["parts", "last_action", "command"]
    size = sum(n for _, n in blocks)
    old = _fake_run(tmp_path / "old", blocks=None, cfg=cfg, observation_size=size)
    registry.save_motions(old, motions)
    started = dataclasses.replace(cfg, skill="stand", init_from=str(old))
    record = train_wbc.init_params(started, blocks, 2)[1]
    assert record["observation_blocks"] == [list(b) for b in blocks]
    sidecar = json.loads((old / "run.json").read_text())
    sidecar["observation_size"] += 1
    (old / "run.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="does not describe"):
        train_wbc.init_params(started, blocks, 2)


def test_a_refused_init_from_deletes_and_writes_nothing(tmp_path, walk_motions):
    old = tmp_path / "run"
    old.mkdir()
    (old / "keep.txt").write_text("mine")
    cfg = dataclasses.replace(
        default_config("walk"), out=old, overwrite=True, motions=walk_motions,
        init_from=str(tmp_path / "no_such_run"),
    )  # fmt: skip
    with pytest.raises(CheckpointError, match="no such run folder"):
        train_wbc.train(cfg)
    assert (old / "keep.txt").read_text() == "mine"  # --overwrite waited for the check


# --- checkpoints -------------------------------------------------------------------------------
def test_a_run_keeps_its_newest_checkpoints(tmp_path):
    run = _fake_run(tmp_path / "run")  # step 7, saved with the default keep
    normalizer, params = checkpoint._templates(checkpoint.read_sidecar(run))
    for step in (8, 9, 10):
        checkpoint.save(run, step, (normalizer, params["policy"], params["value"]), keep=5)
    assert checkpoint.saved_steps(run) == [7, 8, 9, 10]
    checkpoint.save(run, 11, (normalizer, params["policy"], params["value"]), keep=2)
    assert checkpoint.saved_steps(run) == [10, 11]
    with pytest.raises(ConfigError, match="keep_checkpoints must be >= 1"):
        TrainConfig(keep_checkpoints=0)


def test_load_policy_round_trips_and_refuses_another_robot(tmp_path, capsys):
    run = _fake_run(tmp_path / "run")
    policy = checkpoint.load_policy(run, robot="compact", skill="walk")
    assert policy.step == 7 and policy(jnp.ones(5)).shape == (2,)
    rebuilt = checkpoint.from_jsonable(TrainConfig, policy.sidecar["config"])
    assert rebuilt.ppo.num_envs == 4 and rebuilt.tracking == default_config("walk").tracking
    with pytest.raises(CheckpointError, match="robot 'compact', not 'g1'"):
        checkpoint.load_policy(run, robot="g1")
    assert eval_wbc.main(["--ckpt", str(run), "--robot", "g1"]) == 2
    assert "--robot compact" in capsys.readouterr().err
    assert eval_wbc.main(["--ckpt", str(run), "--robot", "nosuch"]) == 2  # no robot at all
    assert "unknown robot 'nosuch'; valid robots are: compact" in capsys.readouterr().err


def test_eval_out_is_checked_before_the_rollouts(tmp_path, capsys):
    run = _fake_run(tmp_path / "run")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    # a folder as --out: refused before the checkpoint is read, naming the fix
    assert eval_wbc.main(["--ckpt", str(run), "--out", str(folder)]) == 2
    assert "is a folder; pass a file path" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert eval_wbc.main(["--ckpt", str(run), "--out", str(blocked / "eval.json")]) == 2
    assert "cannot make the folder of --out" in capsys.readouterr().err
    nested = tmp_path / "new" / "deeper" / "eval.json"
    eval_wbc._writable(nested)  # a missing folder is made
    assert nested.parent.is_dir() and not nested.exists()


def test_corrupt_checkpoints_raise_checkpoint_errors_naming_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="not a hexjax WBC run"):
        checkpoint.load_policy(tmp_path)
    run = _fake_run(tmp_path / "run")
    for item in (run / "checkpoints" / "7" / "params").rglob("*"):
        if item.is_file():
            item.write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match=r"checkpoints/7 is corrupt.*--overwrite"):
        checkpoint.load_policy(run)
    (run / "run.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"run\.json is corrupt"):
        checkpoint.load_policy(run)


# --- brax PPO without its evaluator, on a toy env (no MJX) --------------------------------------
class _ReachWithTerms(PointMassReach):
    """The toy reach task with its reward logged as one term, as the hexjax envs log theirs."""

    def reset(self, rng):
        state = super().reset(rng)
        return state.replace(metrics={"reward/reach": jnp.zeros(())})

    def step(self, state, action):
        state = super().step(state, action)  # keeps the "reward" brax's EvalWrapper adds
        return state.replace(metrics={**state.metrics, "reward/reach": state.reward})


def test_ppo_without_evaluations_checkpoints_and_records_training_episodes(tmp_path):
    ppo = PPOConfig(
        num_timesteps=3 * 2 * 1280,  # three points of two training steps of 1280 env steps
        num_envs=32,
        episode_length=30,  # each env runs 40 steps per training step: episodes end in each
        unroll_length=10,
        batch_size=32,
        num_minibatches=4,
        policy_hidden_layer_sizes=(16,),
        value_hidden_layer_sizes=(16,),
        num_evals=4,  # the untrained policy, then three points
        run_evals=False,
    )
    cfg = dataclasses.replace(default_config("walk"), ppo=ppo, domain_randomization=False)
    run = checkpoint.prepare_run(tmp_path / "run", overwrite=False, resume=False)
    history: list[dict] = []
    progress = train_wbc._Progress(ppo.num_timesteps, 0, enabled=False)
    sidecar = {"step": 0, "wall_time_s": 100.0}  # 100 s from an earlier call of this run
    clock = train_wbc._RunClock(run, sidecar, wall_before=100.0)
    train_wbc._train_ppo(_ReachWithTerms(), cfg, run, 0, None, progress, history, clock)

    points = [2560.0, 5120.0, 7680.0]
    assert [h["step"] for h in history] == points  # one record per point, none per step
    walls = [h["wall_time_s"] for h in history]  # the run's clock: earlier calls included
    assert 100.0 < walls[0] < walls[1] < walls[2] < clock.seconds()
    # after each checkpoint the sidecar says how far the run got (the last one: 7680)
    written = json.loads((run / "run.json").read_text())
    assert written["step"] == 7680 and walls[1] < written["wall_time_s"] <= walls[2]
    assert written["metrics"] == history[-1] and written["env_steps_per_s"] > 0  # the last point's
    assert sorted(int(p.name) for p in (run / "checkpoints").iterdir()) == points
    assert json.loads((run / "metrics.json").read_text()) == history
    for record in history:
        assert not any(k.startswith("eval/") for k in record)
        assert record["episode/length"] == 30.0  # the toy task never ends an episode early
        # 30 steps of 1 - distance (at most 1, at least 1 - 3 * sqrt(2) per step).
        assert -98.0 < record["episode/sum_reward"] < 30.0
        assert record["episode/reward/reach"] == pytest.approx(record["episode/sum_reward"])
        assert "training/total_loss" in record
        assert "episode/sps" not in record and "episode/total_loss" not in record

    reward, terms, length, ends = train_wbc.curve_series(history)
    assert [label for label, _ in reward] == ["training episodes"]
    assert [label for label, _ in terms] == ["reach (training episodes)"]
    assert [label for label, _ in length] == ["training episodes"]
    assert ends == []  # the toy env names no end cause
    assert [s for s, _ in reward[0][1]] == points
    train_wbc.plot_curves(history, run / "curves.png", "toy reach")
    assert (run / "curves.png").stat().st_size > 0


def test_a_run_started_from_a_trained_run_begins_where_it_ended(tmp_path):
    """A toy reach policy trained to > 18 per episode; a new run started from its checkpoint
    scores > 18 at its first evaluation, where the run from scratch scored under 5."""
    ppo = PPOConfig(
        num_timesteps=20_000, num_envs=32, episode_length=30, unroll_length=10, batch_size=32,
        num_minibatches=4, learning_rate=3e-3, entropy_cost=1e-3, discounting=0.9,
        policy_hidden_layer_sizes=(32, 32), value_hidden_layer_sizes=(32, 32), num_evals=2,
        num_eval_envs=64, deterministic_eval=True,
    )  # fmt: skip
    cfg = dataclasses.replace(default_config("walk"), ppo=ppo, domain_randomization=False)

    def run_from(folder: Path, restore, timesteps: int) -> list[dict]:
        run = checkpoint.prepare_run(folder, overwrite=False, resume=False)
        sidecar = {"robot": "compact", "skill": "walk", "config": checkpoint.to_jsonable(cfg)}
        sidecar |= {"observation_size": 4, "observation_blocks": [["obs", 4]], "action_size": 2}
        checkpoint.write_sidecar(run, sidecar)
        history: list[dict] = []
        progress = train_wbc._Progress(timesteps, 0, enabled=False)
        clock = train_wbc._RunClock(run, sidecar, wall_before=0.0)
        run_cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(ppo, num_timesteps=timesteps))
        train_wbc._train_ppo(_ReachWithTerms(), run_cfg, run, 0, restore, progress, history, clock)
        return history

    trained = run_from(tmp_path / "source", None, ppo.num_timesteps)
    first, last = trained[0]["eval/episode_reward"], trained[-1]["eval/episode_reward"]
    assert first < 5.0 and last > 18.0, trained
    restore, _ = train_wbc.init_params(
        dataclasses.replace(cfg, init_from=str(tmp_path / "source")), (("obs", 4),), 2
    )
    started = run_from(tmp_path / "started", restore, 1280)  # one training step
    assert started[0]["step"] == 0.0
    assert started[0]["eval/episode_reward"] > 18.0, started


def test_curves_label_evaluation_episodes_and_amp_rewards():
    history = [
        {"step": 1.0, "eval/episode_reward": 5.0, "eval/episode_reward/pose": 2.0},
        {"step": 2.0, "eval/episode_reward": 6.0, "eval/avg_episode_length": 40.0},
        {"step": 3.0, "reward/total": 0.5, "reward/style": 0.2, "episode/end/fall": 0.25},
    ]
    reward, terms, length, ends = train_wbc.curve_series(history)
    assert reward == [
        ("evaluation episodes", [(1.0, 5.0), (2.0, 6.0)]),
        ("reward/total", [(3.0, 0.5)]),
        ("reward/style", [(3.0, 0.2)]),
    ]
    assert terms == [("pose (evaluation episodes)", [(1.0, 2.0)])]
    assert length == [("evaluation episodes", [(2.0, 40.0)])]
    assert ends == [("fall (training episodes)", [(3.0, 0.25)])]
    assert train_wbc.curve_series([]) == ([], [], [], [])


# --- a tiny run end to end ---------------------------------------------------------------------
@pytest.mark.slow
def test_train_resume_and_evaluate_with_both_backends(tmp_path, walk_motions):
    out = tmp_path / "walk"
    assert train_wbc.main(_tiny_args(out, walk_motions)) == 0
    sidecar = json.loads((out / "run.json").read_text())
    first = checkpoint.latest_step(out)
    assert first == 64 and sidecar["step"] == 64 and sidecar["skill"] == "walk"
    assert {"git_commit", "device_kind", "wall_time_s", "metrics", "config"} <= set(sidecar)
    assert (out / "curves.png").stat().st_size > 0 and (out / "checkpoints" / "64").is_dir()
    assert TRACKING_KEYS <= set(json.loads((out / "eval.json").read_text()))

    (out / "eval.json").unlink()
    resumed = _tiny_args(out, walk_motions, **{"ppo.num-timesteps": 128}) + ["--resume"]
    assert train_wbc.main([*resumed, "--no-final-eval"]) == 0
    assert checkpoint.latest_step(out) == 128  # continued from 64, not from scratch
    assert json.loads((out / "run.json").read_text())["step"] == 128
    assert not (out / "eval.json").exists()  # --no-final-eval: trained, not evaluated

    evals = EvalConfig(episodes=2, seconds=1.5, max_cpu_episodes=1)
    for backend, step in (("mjx", 64), ("mujoco", None)):  # mjx: the older checkpoint
        args = eval_wbc.EvalArgs(ckpt=out, backend=backend, eval=evals, step=step)
        metrics = eval_wbc.evaluate(args)
        assert metrics["step"] == (step or 128)
        assert TRACKING_KEYS <= set(metrics) and metrics["backend"] == backend
        assert 0.0 <= metrics["fall_rate"] <= 1.0 and np.isfinite(metrics["pose_rms_error"])
    assert (out / "eval_mujoco.json").is_file()


@pytest.mark.slow
def test_kneel_trains_with_amp_and_evaluates_kneel_success(tmp_path):
    motions = tmp_path / "kneel.npz"
    motion_clip.save(kneel_clip(embodiment.load("compact")), motions)
    amp = {
        "amp.disc-hidden-layer-sizes": 16,
        "amp.disc-batch-size": 8,
        "amp.replay-size": 64,
        "amp.disc-updates-per-iteration": 1,
    }
    # A turn limit of 0.1 mrad ends almost every training episode within its first steps (the
    # evaluation never ends on it), so the curves must put those ends on the turn.
    args = _tiny_args(tmp_path / "kneel", motions, **amp, **{"kneel.max-heading-error": 1e-4})
    args[args.index("walk")] = "kneel"
    assert train_wbc.main(args) == 0
    history = json.loads((tmp_path / "kneel" / "metrics.json").read_text())
    ends = [{k: v for k, v in h.items() if k.startswith("episode/end/")} for h in history]
    assert ends and all(
        set(e) == {f"episode/end/{c}" for c in ("fall", "nonfinite", "heading")} for e in ends
    ), ends
    assert all(e["episode/end/heading"] > 0.5 > e["episode/end/nonfinite"] for e in ends), ends
    metrics = json.loads((tmp_path / "kneel" / "eval.json").read_text())
    assert {"fall_rate", "kneel_reached", "kneel_returned", "kneel_success"} <= set(metrics)
    clip = motion_clip.load(motions).name  # the turn's sign, named by the run's one clip
    assert f"kneel_turn_signed_rad/{clip}" in metrics
