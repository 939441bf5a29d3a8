"""Recipe: the stand skill, started from the released walk: 40 M env steps, one call on an H100.

Tracking of the stand postures (selected by commanded torso height, retraced through the stand
pose when the posture changes) while the arms and waist follow random targets under pushes,
latency and domain randomisation; 8192 envs, the walk recipe's PPO and physics step. The arm
targets span the whole joint range and are reached in 0.4-2 s (``ARMS``). The defaults (half
way to the limits, blended over the whole 2-4 s interval) never hold an arm straight up, and
swing it over a second or more; mirror_pose's gestures do both (arms up, then down and out within
a second). A run trained on the defaults to 35.6 M steps fell in 4 of 4 mirror_pose episodes on
the CPU, 3.8-6.2 s in: three within 0.35 s of the switch to the second gesture, the fourth 2.2 s
after it (2026-12-13).

The run starts from the released walk of the same robot (``init_from``: its policy, value and
observation normaliser; the stand and walk policies read and write the same vectors), which
already balances under pushes with its arms moving: the stand has to learn the postures and the
wider arm targets, not balance from nothing. The inputs the walk never saw move (its mode and
torso-height command) are fitted first (``hexjax.wbc.warm_start``): unfitted, the walk falls in
the stand env within 24 control steps; fitted, in 2-7.8 s, or not at all in 10 s (2 of 16).
Measured on an H100 80GB HBM3 (2026-12-13, ``TRAIN_S=360``, commit 0f19248): 18.4 M steps in
289 s of wall time (set-up and compile about 110 s, then 95-100k env steps/s), training episodes
of 141 control steps at 5.2 M and 462 at 18.4 M, 2.3-2.4 times the from-scratch run's below.
A second call (``--resume``, commit 134b9af) took it to 41.9 M steps in 354 s more (102k env
steps/s once compiled; training episodes of 736 steps at the end), 642 s of wall time in all,
falling in 12.5 % of 64 MJX and 9.4 % of 32 C MuJoCo evaluation episodes of 20 s. Its curve
reads 159 steps 1.5 M steps after the resume: the resume resets every env, and 1.5 M steps are
180 control steps of each of the 8192, so no longer episode can have ended yet (313 after 360
control steps, 520 after 720, past the 462 before).
A third call, on an H200 (2026-12-25, commit 7d62fcc), went on from that run for 27.5 M steps in
443 s (``--init-from``, ``--tracking.max-ee-error 0.5``): that is ``ckpts/compact/stand``,
falling in 6.3 % of 64 MJX and 3.1 % of 32 C MuJoCo episodes.
From scratch (``--init-from None``), one call reached 35.6 M steps in 462 s of wall time on an
H100 80GB HBM3 (set-up and compile about 110 s, then 104k env steps/s), with training episodes of
62 control steps (of 1000) at 5 M, 191 at 20 M, 502 at 30 M and 711 at 36 M; that checkpoint
fell in 33 % of the 20 s MJX evaluation episodes, so from scratch needs a second call (80 M).
Training runs no evaluation of its own (a checkpoint every 2.5 M steps, curves of the
training episodes); ``train_wbc`` closes with the MJX evaluation.

    python train/wbc_stand.py --robot compact --out runs/compact_stand [any train_wbc flag]
"""

from __future__ import annotations

import dataclasses
import sys

from hexjax.wbc.skills.registry import TrainConfig, default_config

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from wbc_walk import PPO, coarse_physics  # noqa: E402  (one recipe for the tracking skills)

# Arm targets anywhere in the joint limits, reached in 0.4-2 s and held until the next (2-4 s);
# the waist keeps the default half range (its yaw alone spans 300 deg).
ARMS = dict(upper_fraction=1.0, waist_fraction=0.5, upper_move_s=(0.4, 2.0))


def recipe() -> TrainConfig:
    ppo = dataclasses.replace(PPO, num_timesteps=40_000_000, num_evals=17)
    cfg = dataclasses.replace(
        default_config("stand"), ppo=ppo, init_from="ckpts/{robot}/walk", keep_checkpoints=6
    )
    cfg = coarse_physics(cfg)
    command = dataclasses.replace(cfg.tracking.command, **ARMS)
    return dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, command=command))


if __name__ == "__main__":
    from hexjax import train_wbc

    sys.exit(train_wbc.main(sys.argv[1:], default=recipe()))
