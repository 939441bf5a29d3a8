"""Recipe: the half-kneel skill (AMP), sized for one GPU call; the release is two of them.

PPO on a mix of the AMP style reward (discriminator on (s, s') pairs of the kneel clip, forwards
and backwards) and the posture task reward (kneel when commanded, stand back up when the command
flips); 4096 envs, 20 M steps at the walk recipe's physics step (``sim_dt`` 0.004),
discriminator (1024, 512) as in the AMP paper. Go on with ``--resume --ppo.num-timesteps N``.
Leg actions are residuals around the kneel clip frame a posture phase has reached
(``KneelConfig.posture_feedforward``), as the stand's are around its reference.

``ckpts/compact/kneel`` (H100 80GB HBM3, 2026-12-14, commit 4c274aa): this recipe from the
released 41.9 M stand, 20.1 M steps in 357 s of wall time (about 110 s of it set-up and
compile, then 90k env steps/s), then ``--resume --ppo.num-timesteps 40000000`` to 40.1 M
(695 s in all). MJX evaluation, 64 episodes of 20 s, kneel commanded for the first 10: at 20 M
the kneel height was reached in every episode and a third fell (kneel success 0.67); at 40 M
kneel success 0.98, one fall. In C MuJoCo (32 episodes) kneel success 0.875, 4 falls.

Two earlier runs learnt no kneel, for two reasons since fixed: with a squared height cost the
per-step reward was negative at every kneel command and the policy learnt to fall forward
(16 M steps, all 64 evaluation episodes fell within 1 s); with leg actions about the stand pose
(no feed-forward) it stood through every command, as no action could reach the half-kneel.

The release trained with the head's targets left to the policy; under the task envs the high
level drives the head, and with the head pitched down (``kneel_pick``: 0.7 rad, and already at
0.3 rad) the released kneel falls 1.5-2.2 s into the descent, in every episode, where with the
head at its stand pose it kneels and holds (CPU, 2 episodes); with head targets over the whole
range in the kneel env it falls in 92 % of 64 MJX episodes. The recipe now draws head targets
over the whole range (``CommandConfig.head_fraction``), and the kneel's reward now holds the base
in place (``position``, 0.2: the clip's base path from the episode's start; the release, trained
without it, ends its kneel 0.16 m from where the clip puts the base, and under kneel_pick with
the head pinned its hands stopped 0.3 m short of the blocks). Its next call resumes the release
with both (BUILD.md).

The policy starts from the released stand (``ckpts/{robot}/stand``; release that first, or pass
``--init-from RUN`` or ``--init-from None``): it keeps its balance while it learns to kneel. On
the compact robot, before any training (CPU, MJX, 8 episodes, kneel commanded from the start):
the released 41.9 M-step stand follows the clip's feed-forward 50-70 % of the way down, and all 8
fall 2.0-2.4 s after the command.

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
    # A checkpoint every 2 M steps, no evaluation there (the walk recipe's run_evals off: each
    # cost about 75 s of an H100, 1000 sequential steps); curves of the per-iteration rewards.
    ppo = dataclasses.replace(
        PPO, num_timesteps=20_000_000, num_envs=4096, batch_size=128, num_evals=9
    )
    amp = AMPConfig(disc_batch_size=4096, disc_updates_per_iteration=8, replay_size=500_000)
    cfg = dataclasses.replace(
        default_config("kneel"), ppo=ppo, amp=amp, init_from="ckpts/{robot}/stand"
    )
    env = dataclasses.replace(cfg.kneel.env, sim_dt=SIM_DT)
    # The head anywhere in its range (the task's high level tilts it to look down: kneel_pick
    # at 0.7 rad); the released kneel trained without this and falls with the head pitched.
    command = dataclasses.replace(cfg.kneel.command, head_fraction=1.0)
    kneel = dataclasses.replace(cfg.kneel, env=env, command=command)
    return dataclasses.replace(cfg, kneel=kneel)


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
