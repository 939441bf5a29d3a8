"""Recipe: HEX fine-tuning of a pretrained run on one task (20k steps).

The released finetune schedule: learning rates 1e-5 (VLM) and 4e-5 (UPP, action), warm-ups of 5k
(VLM, action) and 1k (UPP) steps, the UPP alone on L_s for the first 1k steps, cosine to 1e-6.
The optimiser starts fresh; the parameters and the embodiment-id table come from ``--init``
(robots new to the pretraining get the next ids). Pass the same ``--config`` (and ``--model.*``
flags) as the pretraining run.

    python train/vla_finetune.py --init runs/vla_pretrain --data data/pour --out runs/pour
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from hexjax.vla.optim import OptimConfig
from hexjax.vla.train_loop import TrainConfig


def recipe() -> TrainConfig:
    return dataclasses.replace(
        TrainConfig(),
        out=Path("runs/vla_finetune"),
        optim=OptimConfig.finetune(),
        batch_size_per_device=16,
        eval_every=1_000,
        save_every=5_000,
        log_every=100,
    )


if __name__ == "__main__":
    if "--init" not in sys.argv[1:]:
        sys.exit("error: fine-tuning needs --init RUN (a pretraining run folder)")
    from hexjax import train_vla

    sys.exit(train_vla.main(sys.argv[1:], default=recipe()))
