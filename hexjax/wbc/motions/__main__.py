"""``python -m hexjax.wbc.motions --robot compact --out DIR``: generate, check and save a library.

Exits 0 when every clip passes its checks, 2 when some fail (they are still written, and listed)
and on bad input (one ``error:`` line: an unknown robot, a folder of motions without --overwrite).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro

from hexjax.errors import ConfigError, command
from hexjax.wbc.motions.library import MotionConfig


@dataclass(frozen=True)
class Args:
    """Generate a robot's reference motions (stand postures, walk grid, squat, half-kneel)."""

    robot: str = "compact"  # a legged robot's registry name (python -m hexjax.robots)
    out: Path | None = None  # folder for the npz files (default: library_path(robot))
    seed: int = 0  # draws the extra random stand postures (the rest is deterministic)
    overwrite: bool = False  # replace existing files in `out`
    config: MotionConfig = field(default_factory=MotionConfig)


def main(args: Args) -> int:
    from hexjax import embodiment
    from hexjax.wbc.motions import library

    folder = args.out or library.library_path(args.robot)
    if any(Path(folder).glob("*.npz")) and not args.overwrite:
        raise ConfigError(f"{folder} already holds motion files; pass --overwrite to replace them")
    emb = embodiment.load(args.robot)
    start = time.perf_counter()
    motions = library.generate(emb, args.config, args.seed)
    elapsed = time.perf_counter() - start
    reports = library.check_all(motions, emb, args.config.check)
    for path in library.save_motions(motions, folder):
        print(f"wrote {path}")
    failed = [r for r in reports if not r.ok]
    print(f"{args.robot}: {len(reports)} clips in {elapsed:.1f} s, {len(failed)} failing checks")
    for r in failed:
        print(f"  {r.clip}: {'; '.join(r.failures)}")
    return 0 if not failed else 2


@command
def cli(argv: list[str] | None = None) -> int:
    return main(tyro.cli(Args, args=argv))


if __name__ == "__main__":
    sys.exit(cli())
