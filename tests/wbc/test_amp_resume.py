"""Resuming AMP training: the learner state through train_amp, orbax and ``train_wbc --resume``;
domain randomisation of the envs the AMP trainer steps.

The toy envs need no MJX; the kneel env is only built and wrapped (its model randomised), never
stepped. The CLI round trip (three kneel runs: train, resume, start from it; each compiling
the MJX env) is slow.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import DomainRandomizationVmapWrapper, VmapWrapper
from test_skills import kneel_clip
from toy_envs import VelocityImitation, expert_velocity_pairs

from hexjax import embodiment, release, train_wbc
from hexjax.errors import CheckpointError, ConfigError
from hexjax.sim.randomize import RandomizeConfig, domain_randomizer
from hexjax.wbc import amp_train, checkpoint
from hexjax.wbc.amp_state import DISCRIMINATOR_ITEMS, LEARNER_ITEMS, OPTIMIZER_ITEMS
from hexjax.wbc.amp_train import AMPConfig, AMPRestore, train_amp
from hexjax.wbc.motions import clip as motion_clip
from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.kneel import KneelEnv
from hexjax.wbc.skills.registry import default_config

PPO = PPOConfig(
    num_timesteps=80,  # two iterations of 4 envs x 2 minibatches x batch 4 / 4 x 5 steps
    num_envs=4,
    batch_size=4,
    num_minibatches=2,
    num_updates_per_batch=2,  # 2 epochs x 2 minibatches: 4 Adam steps per iteration
    unroll_length=5,
    episode_length=10,
    policy_hidden_layer_sizes=(8,),
    value_hidden_layer_sizes=(8,),
    num_evals=0,
)
AMP = AMPConfig(
    ppo=PPO,
    disc_hidden_layer_sizes=(8,),
    disc_batch_size=16,
    disc_updates_per_iteration=3,
    replay_size=64,
)
STEPS = PPO.env_steps_per_training_step  # 40


def _with_steps(cfg: AMPConfig, num_timesteps: int) -> AMPConfig:
    return dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, num_timesteps=num_timesteps))


def _adam_count(state_dict) -> int:
    """The step count of the (only) Adam in an optimiser state dict."""
    paths = jax.tree_util.tree_leaves_with_path(state_dict)
    (count,) = [v for p, v in paths if getattr(p[-1], "key", None) == "count"]
    return int(count)


def _same(a, b) -> bool:
    flat_a, flat_b = jax.tree.leaves(a), jax.tree.leaves(b)
    same_tree = jax.tree.structure(a) == jax.tree.structure(b)
    return same_tree and all(np.array_equal(x, y) for x, y in zip(flat_a, flat_b, strict=True))


@pytest.fixture(scope="module")
def expert():
    return expert_velocity_pairs(jax.random.PRNGKey(1), 64)


@pytest.fixture(scope="module")
def saved(expert):
    """Two iterations of a toy AMP run, and what its checkpoint_fn was handed."""
    calls = []
    result = train_amp(
        VelocityImitation(), expert, AMP, checkpoint_fn=lambda *args: calls.append(args)
    )
    return result, calls


# --- train_amp ---------------------------------------------------------------------------------
def test_checkpoint_fn_gets_the_final_learner_once_without_evaluations(saved):
    result, calls = saved
    assert [c[0] for c in calls] == [2 * STEPS]  # num_evals = 0: once, after the last iteration
    step, params, learner = calls[0]
    assert set(learner) == set(LEARNER_ITEMS)
    assert _same(learner["disc_params"], result.disc_params)
    assert _same(params, result.params)
    assert _adam_count(learner["ppo_optimizer"]) == 2 * 4  # 2 iterations x 4 minibatch updates
    assert _adam_count(learner["disc_optimizer"]) == 2 * 3


def test_resume_restores_params_and_learner_and_continues_the_step(saved, expert):
    result, calls = saved
    step, params, learner = calls[0]
    restore = AMPRestore(step=step, params=params, learner=learner)
    # Nothing left to train: the result is the restored state itself.
    idle = train_amp(VelocityImitation(), expert, AMP, restore=restore)
    assert idle.history == [] and _same(idle.disc_params, result.disc_params)
    assert _same(idle.params, result.params)
    fresh = train_amp(VelocityImitation(), expert, AMP, restore=AMPRestore(step, params))
    assert not _same(fresh.disc_params, result.disc_params)  # no learner: a new discriminator
    assert _same(fresh.params, result.params)

    seen, later = [], []
    resumed = train_amp(
        VelocityImitation(),
        expert,
        _with_steps(AMP, 4 * STEPS),
        lambda s, m: seen.append(s),
        restore=restore,
        checkpoint_fn=lambda *args: later.append(args),
    )
    assert seen == [3 * STEPS, 4 * STEPS] and [h["step"] for h in resumed.history] == seen
    # The optimisers continued from the saved moments and counts, not from zero.
    assert _adam_count(later[0][2]["ppo_optimizer"]) == 4 * 4
    assert _adam_count(later[0][2]["disc_optimizer"]) == 4 * 3

    def resumed_learner(learner_items):  # the learner saved first after resuming on these
        saved = []
        train_amp(
            VelocityImitation(),
            expert,
            _with_steps(AMP, 4 * STEPS),
            restore=AMPRestore(step=step, params=params, learner=learner_items),
            checkpoint_fn=lambda *args: saved.append(args),
        )
        return saved[0][2]

    # Without the learner only the policy comes back: the optimisers restart.
    assert _adam_count(resumed_learner(None)["ppo_optimizer"]) == 2 * 4
    # A new run started from this one (another kneel run): the discriminator goes on, the PPO
    # optimiser (of networks that may read other inputs) starts afresh.
    started = resumed_learner({k: v for k, v in learner.items() if k != "ppo_optimizer"})
    assert _adam_count(started["ppo_optimizer"]) == 2 * 4
    assert _adam_count(started["disc_optimizer"]) == 4 * 3
    # From a release (no optimiser states): the discriminator's params go on, both Adams restart.
    released = resumed_learner({k: learner[k] for k in DISCRIMINATOR_ITEMS})
    assert _adam_count(released["disc_optimizer"]) == 2 * 3
    assert _adam_count(released["ppo_optimizer"]) == 2 * 4


def test_resume_refuses_a_learner_of_other_sizes(saved, expert):
    _, calls = saved
    step, params, learner = calls[0]
    wider = dataclasses.replace(AMP, disc_hidden_layer_sizes=(16,))
    with pytest.raises(ConfigError, match="discriminator.*network sizes"):
        train_amp(VelocityImitation(), expert, wider, restore=AMPRestore(step, params, learner))
    partial = {k: v for k, v in learner.items() if k != "feature_stats"}
    with pytest.raises(ConfigError, match="feature_stats"):
        train_amp(VelocityImitation(), expert, AMP, restore=AMPRestore(step, params, partial))


# --- checkpoints -------------------------------------------------------------------------------
def _toy_run(folder: Path) -> Path:
    """A run folder whose sidecar describes the toy policy (observation 2, action 2)."""
    cfg = dataclasses.replace(default_config("kneel"), ppo=PPO, amp=AMP, out=folder)
    run = checkpoint.prepare_run(folder, overwrite=False, resume=False)
    sidecar = {
        "robot": "compact",
        "skill": "kneel",
        "config": checkpoint.to_jsonable(cfg),
        "observation_size": 2,
        "action_size": 2,
    }
    checkpoint.write_sidecar(run, sidecar)
    return run


def test_learner_items_round_trip_beside_a_loadable_policy(tmp_path, saved):
    result, calls = saved
    step, params, learner = calls[0]
    run = _toy_run(tmp_path / "run")
    checkpoint.save(run, step, params, learner)
    assert {p.name for p in (run / "checkpoints" / str(step)).iterdir()} >= {
        "params",
        "normalizer",
        *LEARNER_ITEMS,
    }
    back = checkpoint.restore_learner(run, step)
    assert set(back) == set(LEARNER_ITEMS) and _same(back, learner)
    policy = checkpoint.load_policy(run, skill="kneel")  # load_policy ignores the learner items
    expected, _ = result.make_policy(result.params, deterministic=True)(
        jnp.ones((1, 2)), jax.random.PRNGKey(0)
    )
    np.testing.assert_allclose(policy(jnp.ones((1, 2))), expected, rtol=1e-5, atol=1e-6)
    # A PPO-style step (params and normalizer only) has no learner.
    checkpoint.save(run, step + 1, params)
    assert checkpoint.restore_learner(run, step + 1) is None
    assert checkpoint.load_policy(run).step == step + 1
    with pytest.raises(CheckpointError, match="expected"):
        checkpoint.save(run, step + 2, params, {"disc_params": learner["disc_params"]})


def test_a_step_missing_some_learner_items_is_refused(tmp_path, saved):
    step, params, learner = saved[1][0]
    run = _toy_run(tmp_path / "run")
    checkpoint.save(run, step, params, learner)
    shutil.rmtree(run / "checkpoints" / str(step) / "disc_optimizer")
    with pytest.raises(CheckpointError, match=r"lacks the AMP learner items \['disc_optimizer'\]"):
        checkpoint.restore_learner(run, step)
    # Both optimisers gone, as a release leaves the step: what judges style comes back.
    shutil.rmtree(run / "checkpoints" / str(step) / "ppo_optimizer")
    back = checkpoint.restore_learner(run, step)
    assert set(back) == set(DISCRIMINATOR_ITEMS)
    assert _same(back["disc_params"], learner["disc_params"])


def test_a_kneel_release_keeps_the_policy_and_discriminator_not_the_optimisers(tmp_path, saved):
    result, calls = saved
    step, params, learner = calls[0]
    run = _toy_run(tmp_path / "run")
    checkpoint.save(run, step, params, learner)
    to = tmp_path / "ckpts" / "compact" / "kneel"
    release.release(run, to)
    kept = to / "checkpoints" / str(step)
    assert not any((kept / name).exists() for name in OPTIMIZER_ITEMS)
    assert all((run / "checkpoints" / str(step) / name).is_dir() for name in LEARNER_ITEMS)
    meta = json.loads((kept / release.ORBAX_METADATA).read_text())
    assert set(meta["item_handlers"]) == {"params", "normalizer", *DISCRIMINATOR_ITEMS}
    back = checkpoint.restore_learner(to, step)
    assert set(back) == set(DISCRIMINATOR_ITEMS) and _same(
        back["disc_params"], learner["disc_params"]
    )
    policy = checkpoint.load_policy(to, skill="kneel")
    expected, _ = result.make_policy(result.params, deterministic=True)(
        jnp.ones((1, 2)), jax.random.PRNGKey(0)
    )
    np.testing.assert_allclose(policy(jnp.ones((1, 2))), expected, rtol=1e-5, atol=1e-6)


# --- domain randomisation ------------------------------------------------------------------------
class GainedVelocity(VelocityImitation):
    """VelocityImitation whose velocity is ``sys * action``: ``sys`` is the model brax's DR
    wrapper swaps per env, here one gain."""

    def __init__(self):
        self.sys = jnp.ones(())

    def step(self, state, action):
        state = super().step(state, action)
        vel = self.sys * state.obs
        return state.replace(obs=vel, info={**state.info, "amp_features": vel})


def _gains(sys, rng):
    """A (sys, rng) randomization_fn: one gain per key, in [1, 3)."""
    return 1.0 + 2.0 * jax.vmap(lambda k: jax.random.uniform(k))(rng), 0


def test_wrap_env_gives_every_env_its_own_model():
    env = amp_train.wrap_env(GainedVelocity(), PPO, 3, _gains, jax.random.PRNGKey(2))
    gains = np.asarray(env.env.env._sys_v)  # Episode(AutoReset(DR(env))): the batched model
    state = env.step(env.reset(jax.random.split(jax.random.PRNGKey(0), 3)), jnp.ones((3, 2)))
    np.testing.assert_allclose(state.obs[:, 0], gains, rtol=1e-6)
    assert gains.shape == (3,) and len(set(gains.round(6))) == 3
    plain = amp_train.wrap_env(GainedVelocity(), PPO, 3)
    state = plain.step(plain.reset(jax.random.split(jax.random.PRNGKey(0), 3)), jnp.ones((3, 2)))
    np.testing.assert_allclose(state.obs, 1.0)
    with pytest.raises(ConfigError, match="key"):
        amp_train.wrap_env(GainedVelocity(), PPO, 3, _gains)


def test_train_amp_randomises_its_envs_and_checkpoints_at_each_evaluation(expert):
    def train(ppo_changes: dict):
        keys, steps = [], []

        def spy(sys, rng):
            keys.append(rng.shape)
            return _gains(sys, rng)

        cfg = _with_steps(AMP, 4 * STEPS)
        cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, **ppo_changes))
        result = train_amp(
            GainedVelocity(),
            expert,
            cfg,
            randomization_fn=spy,
            checkpoint_fn=lambda step, params, learner: steps.append(step),
        )
        evaluated = [h["step"] for h in result.history if "eval/episode_reward" in h]
        return keys, steps, evaluated

    keys, steps, evaluated = train(dict(num_evals=2, num_eval_envs=2))
    assert keys == [(4, 2), (2, 2)]  # one key per training env, then per evaluation env
    assert steps == [2 * STEPS, 4 * STEPS]
    assert evaluated == steps
    # run_evals off: the same checkpoints, no evaluation (and no evaluation envs drawn).
    keys, steps, evaluated = train(dict(num_evals=2, num_eval_envs=2, run_evals=False))
    assert keys == [(4, 2)] and steps == [2 * STEPS, 4 * STEPS] and evaluated == []


def test_kneel_env_wrapped_for_amp_gets_a_model_per_env():
    emb = embodiment.load("compact")
    env = KneelEnv(emb, [kneel_clip(emb)])
    cfg = RandomizeConfig(friction=(0.3, 1.5), mass_scale=(0.5, 1.5))
    wrapped = amp_train.wrap_env(env, PPO, 3, domain_randomizer(cfg), jax.random.PRNGKey(0))
    dr = wrapped.env.env
    assert isinstance(dr, DomainRandomizationVmapWrapper)
    mass = np.asarray(dr._sys_v.body_mass)  # (3, nbody)
    assert mass.shape == (3, env.sys.body_mass.shape[0])
    assert not np.allclose(mass[0], mass[1]) and not np.allclose(mass[1], mass[2])
    friction = np.asarray(dr._sys_v.pair_friction)  # (3, npair, 5)
    if friction.shape[1]:
        assert not np.allclose(friction[0], friction[1])
    assert np.asarray(dr._sys_v.dof_damping).ndim == 1  # unrandomised fields stay shared
    plain = amp_train.wrap_env(env, PPO, 3)
    assert isinstance(plain.env.env, VmapWrapper)


# --- the CLI -----------------------------------------------------------------------------------
TINY = {
    "ppo.num-envs": 4,
    "ppo.batch-size": 4,
    "ppo.num-minibatches": 2,
    "ppo.unroll-length": 4,
    "ppo.episode-length": 20,
    "ppo.num-evals": 0,
    "ppo.policy-hidden-layer-sizes": 16,
    "ppo.value-hidden-layer-sizes": 16,
    "amp.disc-hidden-layer-sizes": 16,
    "amp.disc-batch-size": 8,
    "amp.replay-size": 64,
    "amp.disc-updates-per-iteration": 1,
    "eval.episodes": 2,
    "eval.seconds": 1.0,
    "eval.max-cpu-episodes": 1,
}


def _kneel_args(out: Path, motions: Path, num_timesteps: int) -> list[str]:
    flags = TINY | {"ppo.num-timesteps": num_timesteps}
    args = ["--robot", "compact", "--skill", "kneel", "--out", str(out), "--motions", str(motions)]
    for k, v in flags.items():
        args += [f"--{k}", str(v)]
    return args + ["--no-progress"]


def test_resume_help_says_what_comes_back(capsys):
    with pytest.raises(SystemExit):
        train_wbc.parse(["--skill", "kneel", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Adam state restarts" in text and "replay buffer starts empty" in text


class _CompileCounter(logging.Handler):
    """Counts jax's "Compiling <name>" log records (with ``jax.log_compiles``)."""

    def __init__(self, name: str):
        super().__init__()
        self.name, self.count = name, 0

    def emit(self, record: logging.LogRecord) -> None:
        self.count += f"Compiling {self.name} " in record.getMessage()


@pytest.mark.slow
def test_kneel_trains_then_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    motions = tmp_path / "kneel.npz"
    motion_clip.save(kneel_clip(embodiment.load("compact")), motions)
    calls = []

    def spy(*args, **kwargs):
        result = train_amp(*args, **kwargs)
        calls.append((kwargs["restore"], result))
        return result

    monkeypatch.setattr(amp_train, "train_amp", spy)
    out = tmp_path / "kneel"
    assert train_wbc.main(_kneel_args(out, motions, 64)) == 0  # 2 iterations of 32 steps
    assert checkpoint.latest_step(out) == 64 and calls[0][0] is None
    first = calls[0][1]

    assert train_wbc.main(_kneel_args(out, motions, 128) + ["--resume"]) == 0
    restore, _ = calls[1]
    assert restore.step == 64
    assert _same(restore.learner["disc_params"], jax.device_get(first.disc_params))
    assert _same(restore.params, jax.device_get(first.params))
    assert checkpoint.latest_step(out) == 128
    assert json.loads((out / "run.json").read_text())["step"] == 128
    steps = [h["step"] for h in json.loads((out / "metrics.json").read_text())]
    assert steps == [32.0, 64.0, 96.0, 128.0]
    learner = checkpoint.restore_learner(out, 128)
    assert _adam_count(learner["disc_optimizer"]) == 4  # 4 iterations x 1 step, across the resume

    # Started from another run (as the kneel recipe starts from the stand), the jitted iteration
    # compiles once: its second call must not meet inputs placed differently from the first's.
    compiles = _CompileCounter("jit(iteration)")
    logger = logging.getLogger("jax._src.interpreters.pxla")
    logger.addHandler(compiles)
    try:
        with jax.log_compiles(True):
            warm = _kneel_args(tmp_path / "warm", motions, 64) + ["--init-from", str(out)]
            assert train_wbc.main(warm) == 0
    finally:
        logger.removeHandler(compiles)
    assert compiles.count == 1
    # Started from a kneel run, it took over that run's discriminator, not its PPO optimiser.
    restore, _ = calls[2]
    assert restore.step == 0 and "ppo_optimizer" not in restore.learner
    assert _same(
        restore.learner["disc_params"], checkpoint.restore_learner(out, 128)["disc_params"]
    )
    # Started from a release of it (no optimiser states): the same discriminator, both Adams new.
    released = tmp_path / "ckpts" / "compact" / "kneel"
    release.release(out, released)
    assert (
        train_wbc.main(
            _kneel_args(tmp_path / "again", motions, 64) + ["--init-from", str(released)]
        )
        == 0
    )
    restore, _ = calls[3]
    assert restore.step == 0 and set(restore.learner) == set(DISCRIMINATOR_ITEMS)
    assert _same(restore.learner["disc_params"], calls[2][0].learner["disc_params"])


def test_train_amp_refuses_the_brax_only_ppo_options():
    for option in ({"learning_rate_schedule": "adaptive_kl"}, {"bootstrap_on_timeout": True}):
        cfg = AMPConfig(ppo=dataclasses.replace(PPOConfig(), **option))
        with pytest.raises(ConfigError, match="constant learning rate"):
            train_amp(None, np.zeros((4, 6)), cfg, lambda step, metrics: None)
