"""Recipe: the stand skill as released, sized for one GPU call (about 5 minutes on an H100:
three minutes of training at the walk recipe's ~100k env steps/s, set-up and compiles; not yet
timed as a whole).

Tracking of the stand postures (selected by commanded torso height) while the arms and waist
follow random targets under pushes, latency and domain randomisation; 8192 envs, 16 M steps,
the walk recipe's PPO and physics step. As there, training runs no evaluation of its own (six
checkpoints, curves of the training episodes); ``train_wbc`` closes with the MJX evaluation.

    python train/wbc_stand.py --robot compact --out runs/compact_stand [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.skills.registry import TrainConfig, default_config

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from wbc_walk import PPO, coarse_physics  # noqa: E402  (one recipe for the tracking skills)


def recipe() -> TrainConfig:
    ppo = dataclasses.replace(PPO, num_timesteps=16_000_000, num_evals=7)
    return coarse_physics(dataclasses.replace(default_config("stand"), ppo=ppo))


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
