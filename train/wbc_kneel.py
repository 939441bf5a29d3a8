"""Recipe: the half-kneel skill as released (AMP), sized for one GPU call.

PPO on a mix of the AMP style reward (discriminator on (s, s') pairs of the kneel clip, forwards
and backwards) and the posture task reward (kneel when commanded, stand back up when the command
flips); 4096 envs, 16 M steps at the walk recipe's physics step (``sim_dt`` 0.004),
discriminator (1024, 512) as in the AMP paper. Go on with ``--resume --ppo.num-timesteps N``.

The policy starts from the released stand (``ckpts/{robot}/stand``; release that first, or pass
``--init-from RUN`` or ``--init-from None``): it keeps its balance while it learns to kneel. On
the compact robot, before any training (CPU, MJX, 16 episodes of 20 s, kneel commanded for the
first 10): from the 18.4 M-step stand, 11.9 s up on average and 3 of 16 never fell; untrained,
3.0 s and all fell.

    python train/wbc_kneel.py --robot compact --out runs/compact_kneel [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.amp_train import AMPConfig
from hexjax.wbc.skills.registry import TrainConfig, default_config

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from wbc_walk import PPO, SIM_DT  # noqa: E402


def recipe() -> TrainConfig:
    # num_evals: the AMP trainer evaluates at each point (the walk recipe's 31 are checkpoints only)
    ppo = dataclasses.replace(
        PPO, num_timesteps=16_000_000, num_envs=4096, batch_size=128, num_evals=7
    )
    amp = AMPConfig(disc_batch_size=4096, disc_updates_per_iteration=8, replay_size=500_000)
    cfg = dataclasses.replace(
        default_config("kneel"), ppo=ppo, amp=amp, init_from="ckpts/{robot}/stand"
    )
    env = dataclasses.replace(cfg.kneel.env, sim_dt=SIM_DT)
    return dataclasses.replace(cfg, kneel=dataclasses.replace(cfg.kneel, env=env))


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
