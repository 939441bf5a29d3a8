"""Recipe: the walk skill as released, sized for one GPU call (about 6 minutes on an H100).

DeepMimic tracking of the walk library with command-velocity tracking, upper-body targets,
pushes, latency and domain randomisation (the defaults of ``hexjax.wbc.skills.registry``, leg
actions as residuals around the reference); 8192 envs, 20-step unrolls, 24 M env steps with
5 MJX physics steps per 20 ms control step (``sim_dt`` 0.004, as MuJoCo Playground's humanoids:
90k env steps/s on an H100, 2.2 x the 0.002 default, and PD tracking of the reference behaves
the same at both). Training runs no evaluation of its own (``PPOConfig.run_evals`` off): its
curves are the training episodes', with six checkpoints; ``train_wbc`` closes with the MJX
evaluation of the last one (``eval.json``). Measured on an H100 (2026-12-12): 98.6k env steps/s
in training, 20.3 M steps after 431 s of wall time, of which about 100 s were set-up and 75 s
the training epoch's compile (it was compiled twice then, 45 s more: fixed in hexjax.compat).
Go on with ``--resume --ppo.num-timesteps N``.
Target: >= 95 % of 20 s episodes without a fall and forward-velocity error <= 0.1 m/s.

    python train/wbc_walk.py --robot compact --out runs/compact_walk [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.registry import TrainConfig, default_config

PPO = PPOConfig(
    num_timesteps=24_000_000,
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
    # at every point: num_evals - 1 = 6 of them, one every sixth of training.
    num_evals=7,
    run_evals=False,
    num_eval_envs=256,
)


SIM_DT = 0.004


def coarse_physics(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the tracking env stepping physics at :data:`SIM_DT`."""
    env = dataclasses.replace(cfg.tracking.env, sim_dt=SIM_DT)
    return dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, env=env))


def recipe() -> TrainConfig:
    return coarse_physics(dataclasses.replace(default_config("walk"), ppo=PPO))


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
