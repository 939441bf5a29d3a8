"""``python -m hexjax.vla --config paper``: a preset's parameters per module, built abstractly
(``jax.eval_shape``: nothing is allocated)."""

from __future__ import annotations

import argparse

from hexjax.vla.config import get_config, names
from hexjax.vla.params import param_breakdown, param_count
from hexjax.vla.policy import HexPolicy


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="paper", choices=names())
    parser.add_argument("--depth", type=int, default=1, help="path keys per row")
    args = parser.parse_args(argv)
    abstract = HexPolicy(get_config(args.config)).abstract_params()
    for name, n in sorted(param_breakdown(abstract, args.depth).items()):
        print(f"{name:40s} {n:>15,d}")
    print(f"{'total':40s} {param_count(abstract):>15,d}")


if __name__ == "__main__":
    main()
