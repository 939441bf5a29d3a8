"""Wall-clock to the walking criteria: evaluate the checkpoints of a walk run, oldest first.

    python bench/bench_time_to_walk.py runs/compact_walk                    # MJX, 64 episodes
    python bench/bench_time_to_walk.py runs/compact_walk --backend mujoco   # C MuJoCo, on a CPU
    python bench/bench_time_to_walk.py runs/compact_walk --json t2w.json

For each saved step: the run's wall time when that checkpoint was written (``wall_time_s`` of
its ``metrics.json`` record: compiles and earlier ``--resume`` calls included; runs trained
before that was recorded show brax's ``training/walltime`` plus ``eval/walltime`` instead, which
leave out compiles and earlier calls), then ``eval_wbc``'s 20 s episodes under random commands,
upper-body targets and pushes: fall rate and forward-velocity error. The first checkpoint that
meets both criteria (fall rate <= 0.05, forward-velocity error <= 0.1 m/s) gives the wall-clock
to walk; the evaluation stops there unless ``--all``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Literal

import tyro

BRAX_CLOCK_KEYS = ("training/walltime", "eval/walltime")  # older runs: brax's clocks, summed


@dataclasses.dataclass(frozen=True)
class Args:
    """Evaluate a walk run's checkpoints until one meets the walking criteria."""

    run: tyro.conf.Positional[Path]  # a run folder written by python -m hexjax.train_wbc
    backend: Literal["mjx", "mujoco"] = "mjx"
    episodes: int = 64  # MJX: parallel episodes; C MuJoCo: sequential, capped at 8 per step
    seconds: float = 20.0
    max_fall_rate: float = 0.05  # criteria: >= 95 % of episodes without a fall ...
    max_velocity_error: float = 0.1  # ... and forward-velocity error <= 0.1 m/s
    steps: tuple[int, ...] = ()  # only these checkpoints (default: every saved one)
    all: bool = False  # go on past the first checkpoint that meets the criteria
    json: Path | None = None


def wall_at(history: list[dict], step: int) -> tuple[float | None, str]:
    """The run's wall time at ``step`` and where it comes from: ``"run"`` (the run's clock) or
    ``"brax"`` (brax's training + evaluation clocks, an underestimate), ``None`` if unknown."""
    record = next((h for h in history if int(h.get("step", -1)) == step), None)
    if record is None:
        return None, "unknown"
    if "wall_time_s" in record:  # the run's own clock (train_wbc records it with every point)
        return float(record["wall_time_s"]), "run"
    if "training/walltime" in record:
        return sum(float(record.get(k, 0.0)) for k in BRAX_CLOCK_KEYS), "brax"
    return None, "unknown"


def meets(metrics: dict, max_fall_rate: float, max_velocity_error: float) -> bool:
    """Both criteria; a missing or NaN velocity error (no walking command measured) fails."""
    error = float(metrics.get("forward_velocity_error", math.nan))
    fall = float(metrics.get("fall_rate", math.nan))
    return fall <= max_fall_rate and error <= max_velocity_error


def first_meeting(rows: list[dict]) -> dict | None:
    return next((r for r in rows if r["meets"]), None)


def evaluate_step(args: Args, step: int, out: Path) -> dict:
    from hexjax.eval_wbc import EvalArgs, evaluate
    from hexjax.wbc.skills.registry import EvalConfig

    cfg = EvalConfig(episodes=args.episodes, seconds=args.seconds)
    return evaluate(EvalArgs(ckpt=args.run, backend=args.backend, step=step, eval=cfg, out=out))


def main(args: Args) -> dict:
    from hexjax.wbc import checkpoint

    saved = checkpoint.saved_steps(args.run)
    missing = sorted(set(args.steps) - set(saved))
    if not saved or missing:
        sys.exit(f"error: {args.run} has no checkpoint {missing or ''}; its saved steps: {saved}")
    metrics_file = args.run / "metrics.json"
    history = json.loads(metrics_file.read_text()) if metrics_file.is_file() else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for step in args.steps or saved:
            wall, clock = wall_at(history, step)
            metrics = evaluate_step(args, step, Path(tmp) / f"{step}.json")
            row = {"step": step, "wall_time_s": wall, "clock": clock, **metrics}
            row["meets"] = meets(metrics, args.max_fall_rate, args.max_velocity_error)
            rows.append(row)
            print(
                f"step {step:>11,d}  wall {'-' if wall is None else f'{wall:7.0f} s'} ({clock})  "
                f"fall rate {metrics['fall_rate']:.3f}  "
                f"up {metrics.get('mean_time_up_s', math.nan):5.1f} s  forward-velocity error "
                f"{metrics.get('forward_velocity_error', math.nan):.3f} m/s"
                + ("  <- meets the criteria" if row["meets"] else ""),
                flush=True,
            )
            if row["meets"] and not args.all:
                break
    hit = first_meeting(rows)
    result = {
        "run": str(args.run),
        "backend": args.backend,
        "device": checkpoint.device_kind(),
        "criteria": {
            "max_fall_rate": args.max_fall_rate,
            "max_velocity_error": args.max_velocity_error,
        },
        "rows": rows,
        "first_meeting": hit,
    }
    if hit:
        print(f"criteria met at step {hit['step']:,d}, {hit['wall_time_s']} s of wall time")
    else:
        print(f"criteria not met by step {rows[-1]['step']:,d}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
