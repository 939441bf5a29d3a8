"""Recipe: the walk skill as released, sized for one H100 (about 4 minutes of training).

DeepMimic tracking of the walk library with command-velocity tracking, upper-body targets,
pushes, latency and domain randomisation (the defaults of ``hexjax.wbc.skills.registry``);
8192 envs, 20-step unrolls, 64 M env steps. Target: >= 95 % of 20 s episodes without a fall and
forward-velocity error <= 0.1 m/s.

    python train/wbc_walk.py --robot compact --out runs/compact_walk [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.registry import TrainConfig, default_config

PPO = PPOConfig(
    num_timesteps=64_000_000,
    num_envs=8192,
    episode_length=1000,
    unroll_length=20,
    batch_size=256,
    num_minibatches=32,
    num_updates_per_batch=4,
    learning_rate=3e-4,
    entropy_cost=5e-3,
    discounting=0.97,
    num_evals=5,
    num_eval_envs=256,
)


def recipe() -> TrainConfig:
    return dataclasses.replace(default_config("walk"), ppo=PPO)


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
