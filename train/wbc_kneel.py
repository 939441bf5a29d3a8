"""Recipe: the half-kneel skill (AMP), sized for one GPU call; the release took four.

PPO on a mix of the AMP style reward (discriminator on (s, s') pairs of the kneel clip, forwards
and backwards) and the posture task reward (kneel when commanded, stand back up when the command
flips); 4096 envs, 20 M steps at the walk recipe's physics step (``sim_dt`` 0.004),
discriminator (1024, 512) as in the AMP paper. Go on with ``--resume --ppo.num-timesteps N``.
Leg actions are residuals around the kneel clip frame a posture phase has reached
(``KneelConfig.posture_feedforward``), as the stand's are around its reference.

The first release (H100 80GB HBM3, 2026-12-14, commit 4c274aa): this recipe from the
released 41.9 M stand, 20.1 M steps in 357 s of wall time (about 110 s of it set-up and
compile, then 90k env steps/s), then ``--resume --ppo.num-timesteps 40000000`` to 40.1 M
(695 s in all). MJX evaluation, 64 episodes of 20 s, kneel commanded for the first 10: at 20 M
the kneel height was reached in every episode and a third fell (kneel success 0.67); at 40 M
kneel success 0.98, one fall. In C MuJoCo (32 episodes) kneel success 0.875, 4 falls.

Two earlier runs learnt no kneel, for two reasons since fixed: with a squared height cost the
per-step reward was negative at every kneel command and the policy learnt to fall forward
(16 M steps, all 64 evaluation episodes fell within 1 s); with leg actions about the stand pose
(no feed-forward) it stood through every command, as no action could reach the half-kneel.

The 40 M release trained with the head's targets left to the policy; under the task envs the
high level drives the head, and with the head pitched down (``kneel_pick``: 0.7 rad, and already
at 0.3 rad) it fell 1.5-2.2 s into the descent, in every episode. The recipe draws head targets
over the whole range (``CommandConfig.head_fraction``) and the kneel's reward holds the base in
place (``position``: the clip's base path from the episode's start). Resumed with both to 70.0 M
steps (H100 80GB HBM3, 2026-12-14, commit 90ed22c; 30 M steps in 472 s of training at 92k env
steps/s, about 140 s of set-up): MJX (64 episodes, head targets random) kneel success 0.91 and
0.86 on two draws, C MuJoCo (32) 0.97; that is ``ckpts/compact/kneel``. Under kneel_pick it
still fell in 4 of 4 episodes: the task opens the fingers from its first step, and with the
fingers' observations pinned at the stand pose the same policy kneels and holds through the
episode (CPU, 4 of 4) but ends 0.28 m behind its start, out of the blocks' reach (0.29 m off the
clip's base path on average in the MJX evaluation). So the recipe now also drives the fingers
(``hand_fraction``) and weighs the position term 0.5 instead of 0.2, and the policy observes
its base's offset from the clip's base path (``KneelConfig.observe_position``): before, the
position term rewarded a place the policy could not see. A new run from the 70 M release with
all three (``--init-from ckpts/compact/kneel``: the new inputs' weights start at zero, the
discriminator goes on from the release) trained 30.6 M steps (H100, 2026-12-14). Compared under
the same commands (``eval_wbc --eval.hand-fraction``; each run's own evaluation draws what it
trained with), it beats the release in MJX, 64 episodes: with the fingers driven, falls 0.19
against 0.41 and drift 0.32 against 0.58 m; with the fingers its own, 0.06 against 0.14 and 0.23
against 0.29 m; in C MuJoCo (32) the two are within a few episodes of each other. Both turn
about the vertical as they kneel (MJX: 1.04 and 1.31 rad by the end of the hold; 95 deg under
kneel_pick), which nothing scored: the recipe now weighs a ``heading`` term 0.5 and the policy
observes its turn (``KneelConfig.observe_heading``). With early termination on the place and the
turn as well, that run's successor held its heading but fell more (BUILD.md).

The release now is two stages. First this recipe afresh from the released stand, 60.0 M steps in
three calls (H100, 2026-12-24, commit 1d91ee6): MJX (64) kneel success 0.72, falls 0.28, turn
0.30 rad at the hold's end, but it swings 0.47 rad round as it gets up (``kneel_rise_turn_rad``),
bringing its front foot back. Then 30.1 M more from it (``--init-from`` the 60 M release, which
keeps its discriminator; ``--kneel.max-heading-error 0.6``: a training episode ends once the
heading is 0.6 rad off the clip's), 446 s on an H100 (2026-12-25, commit 1cac2a2): over two
seeds of 64 MJX episodes the same success and falls (0.73 and 0.26 against 0.75 and 0.25), half
the turn holding (0.16-0.19 rad) and getting up (0.19-0.23 rad); C MuJoCo (32) success 0.78,
falls 0.19. Under kneel_pick on the controllers it solves 12 of 12 episodes, the first stage 9.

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

POSITION = 0.5  # weight of the kneel reward's position term
HEADING = 0.5  # and of its heading term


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
    # Head and fingers anywhere in their ranges, as a task's high level drives them (kneel_pick
    # looks down 0.7 rad and opens the hands from its first step): the 40 M release fell with
    # the head pitched, the 70 M one with the fingers open.
    command = dataclasses.replace(cfg.kneel.command, head_fraction=1.0, hand_fraction=1.0)
    # The base kept in place and facing the clip's way harder than by default (0.2 each): at
    # 70 M steps the kneel still ended 0.2-0.3 m off the clip's base path, where a task's blocks
    # are out of reach, and turned 1.0 rad (MJX evaluation; 95 deg under kneel_pick).
    reward = dataclasses.replace(cfg.kneel.reward, position=POSITION, heading=HEADING)
    kneel = dataclasses.replace(cfg.kneel, env=env, command=command, reward=reward)
    return dataclasses.replace(cfg, kneel=kneel)


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
