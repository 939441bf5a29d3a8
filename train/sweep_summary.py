"""The summary of a walk sweep (``train/gpu_walk_sweep.sh``): per variant, every training point's
step, run wall time, training-episode length and reward, env steps/s, and what ended the training
episodes (the share of the ended ones per cause: fall, foot bound, pose bound). Prints a line a
point and writes the JSON.

    python train/sweep_summary.py RUNS OUT.json "NAME:FLAGS" ["NAME:FLAGS" ...]

``RUNS/NAME/metrics.json`` is each variant's run history (a variant with none, stopped before its
first point, gets an empty list).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = ("step", "wall_time_s", "episode/length", "episode/sum_reward", "training/sps")


def ends(point: dict) -> dict[str, float]:
    """What ended the training episodes at this point: the share per cause."""
    return {k: v for k, v in point.items() if k.startswith("episode/end/")}


def summarize(runs: Path, variants: list[str]) -> dict:
    result = {}
    for variant in variants:
        name, _, flags = variant.partition(":")
        metrics = runs / name / "metrics.json"
        points = json.loads(metrics.read_text()) if metrics.is_file() else []
        result[name] = {
            "flags": flags,
            "points": [{**{k: p.get(k) for k in KEYS}, **ends(p)} for p in points],
        }
    return result


def line(name: str, point: dict) -> str:
    why = " ".join(f"{k.removeprefix('episode/end/')} {v:.2f}" for k, v in ends(point).items() if v)
    return (
        f"{name:>12s} step {point['step'] or 0:>12,.0f}  wall {point['wall_time_s'] or 0:6.0f} s  "
        f"length {point['episode/length'] or 0:6.1f}  "
        f"reward {point['episode/sum_reward'] or 0:7.2f}  {why}"
    ).rstrip()


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(
            'usage: python train/sweep_summary.py RUNS OUT.json "NAME:FLAGS" ["NAME:FLAGS" ...]',
            file=sys.stderr,
        )
        return 2
    runs, out, variants = Path(argv[0]), Path(argv[1]), argv[2:]
    result = summarize(runs, variants)
    for name, variant in result.items():
        for point in variant["points"]:
            print(line(name, point))
    out.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
