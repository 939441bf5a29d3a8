"""Recipe: the walk skill as released: 75 M env steps, about 14 minutes on an H100 in two calls.

DeepMimic tracking of the walk library with command-velocity tracking, upper-body targets,
pushes, latency and domain randomisation (the defaults of ``hexjax.wbc.skills.registry``: leg
actions as residuals around the reference, the reference in the observation); 8192 envs,
20-step unrolls, 5 MJX physics steps per 20 ms control step (``sim_dt`` 0.004, as MuJoCo
Playground's humanoids: 2.2 x the env steps/s of the 0.002 default, and PD tracking of the
reference behaves the same at both). Training runs no evaluation of its own
(``PPOConfig.run_evals`` off): its curves are the training episodes', with a checkpoint every
2.5 M steps; ``train_wbc`` closes with the MJX evaluation of the last one (``eval.json``).

Measured on an H100 80GB HBM3 (2026-12-13, ``train/gpu_wbc.sh`` with ``TRAIN_S``): the first call
reached 41.9 M steps in 482 s of wall time (set-up and compile about 80 s, then 107k env
steps/s), ``--resume`` in a second call 73.9 M steps at 852 s. Training episodes lasted 143
control steps (of 1000) at 18 M, 675 at 39 M and 894 at 74 M. The 73.9 M checkpoint, where
call 2's time limit stopped it (``ckpts/compact/walk``), meets the walking criteria in MJX: 64
episodes of 20 s under random commands, arm targets and pushes, fall rate 0.016, forward-velocity
error 0.088 m/s; in C MuJoCo (32 episodes) no fall, 0.084 m/s. One call holds about 42 M steps:
go on with ``--resume --ppo.num-timesteps N``.

    python train/wbc_walk.py --robot compact --out runs/compact_walk [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.registry import TrainConfig, default_config

PPO = PPOConfig(
    num_timesteps=75_000_000,
    num_envs=8192,
    episode_length=1000,
    unroll_length=20,
    batch_size=256,
    num_minibatches=32,
    num_updates_per_batch=4,
    learning_rate=3e-4,
    entropy_cost=5e-3,
    discounting=0.97,
    # brax's evaluator is off: each evaluation is 1000 sequential control steps (~54 s on an
    # H100, whatever the batch). Checkpoints and progress (training-episode metrics) still come
    # at every point: num_evals - 1 = 30 of them, one every 2.5 M steps.
    num_evals=31,
    run_evals=False,
    num_eval_envs=256,
)


SIM_DT = 0.004


def coarse_physics(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the tracking env stepping physics at :data:`SIM_DT`."""
    env = dataclasses.replace(cfg.tracking.env, sim_dt=SIM_DT)
    return dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, env=env))


def recipe() -> TrainConfig:
    # 12 checkpoints (30 M steps, ~23 MB) for bench_time_to_walk to find where the criteria are met
    cfg = dataclasses.replace(default_config("walk"), ppo=PPO, keep_checkpoints=12)
    return coarse_physics(cfg)


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
