"""``python -m hexjax.train_vla --data DIR [DIR ...] --out runs/x --config small``: train HEX.

Pretrain on a mixture of datasets and embodiments (``--weights g1 3 h1 1``), fine-tune from
another run (``--init runs/pretrain``: the optimiser's finetune preset by default), or continue a
run (``--resume``); an existing ``--out`` is refused unless ``--resume`` or ``--overwrite``.
``--config`` picks the model preset the ``--model.*`` fields start from; ``--help`` lists every
field of :class:`hexjax.vla.train_loop.TrainConfig` (recipes in ``train/vla_*.py`` hold the
released settings).

The batch is split over every local device (``--batch-size-per-device`` rows each, HEX: 16) and
``--fsdp N`` also splits large parameters over N devices (``paper``); the same command runs on one
device. Multi-host: run the same command on every host with ``--distributed``
(``jax.distributed.initialize()`` reads the coordinator from the cluster environment).

The run folder layout (orbax checkpoints, ``run.json`` sidecar, statistics, metrics, curves) is
described in ``hexjax.vla.checkpoint``; ``hexjax.vla.checkpoint.load_policy(out)`` loads it back.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from hexjax.errors import command
from hexjax.vla.config import get_config
from hexjax.vla.optim import OptimConfig
from hexjax.vla.train_loop import TrainConfig


def parse(argv: list[str], default: TrainConfig | None = None) -> TrainConfig:
    """Defaults from ``--config`` (and ``--init``: finetune optimiser), then every field by tyro."""
    import tyro

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=None)
    pre.add_argument("--init", default=None)
    known, _ = pre.parse_known_args(argv)
    base = default or TrainConfig()
    name = known.config or base.config
    if name != base.config or name != base.model.name:
        base = dataclasses.replace(base, config=name, model=get_config(name))
    if default is None and known.init is not None:
        base = dataclasses.replace(base, optim=OptimConfig.finetune())
    if not base.data:
        base = dataclasses.replace(base, data=tyro.MISSING)
    return tyro.cli(TrainConfig, default=base, args=argv, description=__doc__)


@command
def main(argv: list[str] | None = None, default: TrainConfig | None = None) -> int:
    """The CLI; ``default`` is a recipe's config (``train/vla_*.py``)."""
    from hexjax.vla.train_loop import train

    train(parse(sys.argv[1:] if argv is None else argv, default))
    return 0


if __name__ == "__main__":
    sys.exit(main())
