"""``python -m hexjax.release RUN --to ckpts/ROBOT/SKILL``: a trained run, ready to commit.

A run folder (``train_wbc`` or ``train_vla``, usually unpacked from a GPU call's ``$OUT``) holds
every checkpoint it saved; a release keeps the newest one and everything needed to use it again
(sidecar, motions, normalisation statistics, metrics, evaluations, curves), and adds
``manifest.json``: kind, robot and skill (or embodiments), the full training config, the commit
that trained it, its metrics, the card, wall time, env steps/s and the date. The released folder
is itself a run: ``hexjax.wbc.checkpoint.load_policy``, ``eval_wbc --ckpt`` and the viewers
take it as they take the run. Of a kneel's AMP learner it keeps what judges style (the
discriminator and its feature statistics, which ``--init-from`` the release takes over), not the
two optimisers' states, which only going on with that run's training would use and which are
most of its size (8 of 12.5 MB for G1); a run started from or resumed on a release begins them
afresh (``hexjax.wbc.amp_state.AMPRestore``).

    python -m hexjax.release /tmp/out/compact_walk --to ckpts/compact/walk
"""

from __future__ import annotations

import datetime
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

from hexjax.errors import CheckpointError, ConfigError, command
from hexjax.runs import CHECKPOINTS, SIDECAR

MANIFEST = "manifest.json"
ORBAX_METADATA = "_CHECKPOINT_METADATA"  # orbax's per-step record of the items it saved
EVALS = ("eval.json", "eval_mujoco.json")  # train_wbc's closing MJX and C MuJoCo evaluations


@dataclass(frozen=True)
class ReleaseArgs:
    run: Annotated[Path, tyro.conf.Positional]
    """The trained run folder (holds run.json and checkpoints/)."""
    to: Path
    """Where the release goes, e.g. ckpts/compact/walk."""
    overwrite: bool = False
    """Replace an existing release at --to."""


def _steps(run: Path) -> list[int]:
    folder = run / CHECKPOINTS
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(
            f"{path} is unreadable ({err}); is {path.parent} a whole run?"
        ) from err


def _copy_step(src: Path, dst: Path) -> None:
    """One orbax step folder without the optimiser items (see the module docstring); orbax's
    metadata file then lists only the items that are there."""
    from hexjax.wbc.amp_state import OPTIMIZER_ITEMS  # imports brax: only when releasing

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(*OPTIMIZER_ITEMS))
    meta = dst / ORBAX_METADATA
    if meta.is_file():
        data = _read_json(meta)
        handlers = data.get("item_handlers")
        if isinstance(handlers, dict):
            data["item_handlers"] = {k: v for k, v in handlers.items() if k not in OPTIMIZER_ITEMS}
        meta.write_text(json.dumps(data))


def _evaluation(run: Path, name: str, step: int) -> dict:
    """``run``'s evaluation file ``name``, refused if it is of another step than ``step``: a
    resumed run keeps the last call's ``eval.json`` until the newest checkpoint is evaluated, and
    its numbers would go into the manifest as this step's."""
    path = run / name
    evaluation = _read_json(path)
    evaluated = evaluation.get("step")
    if evaluated is not None and int(evaluated) != step:
        backend = " --backend mujoco" if name == "eval_mujoco.json" else ""
        raise CheckpointError(
            f"{path} evaluates step {int(evaluated)}, but the newest checkpoint of {run} is "
            f"step {step}: evaluate it first (`python -m hexjax.eval_wbc --ckpt {run}"
            f"{backend}` rewrites {name}), or delete {name} to release without it"
        )
    return evaluation


def manifest(run: Path, sidecar: dict, step: int) -> dict:
    """The manifest of a release of ``run`` at ``step`` (see the module docstring); raises if an
    evaluation in ``run`` is of another step."""
    kind = "wbc" if "skill" in sidecar else "vla"
    metrics: dict[str, Any] = {"training": sidecar.get("metrics", {})}
    for name in EVALS:
        if (run / name).is_file():
            metrics[name.removesuffix(".json")] = _evaluation(run, name, step)
    entry = {
        "kind": kind,
        "step": step,
        "config": sidecar.get("config", {k: sidecar.get(k) for k in ("model", "optim")}),
        "git_commit": sidecar.get("git_commit", "unknown"),
        "metrics": metrics,
        "card": sidecar.get("device_kind", "unknown"),
        "wall_time_s": sidecar.get("wall_time_s"),
        "env_steps_per_s": sidecar.get("env_steps_per_s"),
        "date": datetime.date.today().isoformat(),
    }
    if kind == "wbc":
        entry |= {"robot": sidecar["robot"], "skill": sidecar["skill"]}
    else:
        entry |= {"embodiments": sidecar.get("embodiments")}
    return entry


def release(run: Path, to: Path, overwrite: bool = False) -> dict:
    """Copy ``run``'s newest checkpoint and its companions to ``to``; write the manifest.

    The run is only read. Returns the manifest.
    """
    run, to = Path(run), Path(to)
    if not (run / SIDECAR).is_file():
        raise CheckpointError(
            f"{run} is not a run folder (no {SIDECAR}); pass the --out of train_wbc or train_vla"
        )
    sidecar = _read_json(run / SIDECAR)
    steps = _steps(run) if (run / CHECKPOINTS).is_dir() else []
    if not steps:
        raise CheckpointError(f"{run} has no checkpoint yet; train it (or --resume) first")
    step = steps[-1]
    entry = manifest(run, sidecar, step)  # before anything is touched: it may refuse the run
    if to.exists() and not to.is_dir():
        raise ConfigError(f"--to {to} is a file; pass a folder such as ckpts/ROBOT/SKILL")
    if to.exists() and any(to.iterdir()):
        if not overwrite:
            raise ConfigError(f"{to} already holds a release; pass --overwrite to replace it")
        shutil.rmtree(to)
    to.mkdir(parents=True, exist_ok=True)
    for item in run.iterdir():
        if item.name == CHECKPOINTS:
            _copy_step(item / str(step), to / CHECKPOINTS / str(step))
        elif item.is_dir():
            shutil.copytree(item, to / item.name)
        else:
            shutil.copy2(item, to / item.name)
    (to / MANIFEST).write_text(json.dumps(entry, indent=2) + "\n")
    return entry


@command
def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(ReleaseArgs, args=sys.argv[1:] if argv is None else argv)
    entry = release(args.run, args.to, args.overwrite)
    print(f"released step {entry['step']} of {args.run} to {args.to} ({entry['card']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
