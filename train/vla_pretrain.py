"""Recipe: HEX pretraining as released, on a mixture of embodiments (200k steps).

AdamW betas 0.9/0.95, clip 1.0, cosine to 1e-6 after warm-ups of 5k steps (VLM, action expert)
and 2k (UPP); learning rates 1e-5 (VLM) and 2e-5 (UPP, action); the UPP trains alone on L_s for
the first 2k steps; 16 samples per device (the authors used 8 devices: global batch 128). The
``small`` model is the default for the simulated tasks; ``--config paper --fsdp 8`` is the
paper's 2.4B model with parameters and AdamW moments split over 8 GPUs.

    python train/vla_pretrain.py --data data/g1 data/h1 --weights g1 3 h1 1 --out runs/pretrain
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
        out=Path("runs/vla_pretrain"),
        optim=OptimConfig.pretrain(),
        batch_size_per_device=16,
        eval_every=2_000,
        save_every=10_000,
        log_every=100,
    )


if __name__ == "__main__":
    from hexjax import train_vla

    sys.exit(train_vla.main(sys.argv[1:], default=recipe()))
