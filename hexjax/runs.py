"""Run folders shared by the WBC and VLA trainers (``hexjax.wbc.checkpoint``,
``hexjax.vla.checkpoint``): the overwrite/resume policy, the provenance facts a sidecar records
(git commit, device kind), JSON sidecars written atomically, and the orbax checkpoint folder
(``checkpoint_manager``, ``latest_step``).

The policy for ``--out``: a missing or empty folder is created; an existing non-empty one is
refused unless ``--overwrite`` (then it is replaced) or ``--resume`` (then it is reused, and must
hold a sidecar); the two flags exclude each other. :func:`check_run_folder` decides without
touching anything, so a trainer can check every input before :func:`prepare_run` replaces a run.

This module sits above the subpackages: it imports neither ``hexjax.wbc`` nor ``hexjax.vla``
(nor jax or orbax, until a function needs them).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from hexjax.errors import CheckpointError, ConfigError

SIDECAR = "run.json"
CHECKPOINTS = "checkpoints"  # the orbax folder inside a run, one sub-folder per saved step


# --- checkpoints --------------------------------------------------------------------------------
def checkpoint_manager(
    run: str | Path, item_names: tuple[str, ...], *, keep: int | None = None, create: bool = True
):
    """The orbax ``CheckpointManager`` of ``run/checkpoints`` for these items."""
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=create)
    return ocp.CheckpointManager(
        Path(run).absolute() / CHECKPOINTS, options=options, item_names=item_names
    )


def latest_step(run: str | Path, item_names: tuple[str, ...]) -> int | None:
    """The newest saved step of ``run`` (None when it has no checkpoint folder or no step)."""
    steps = saved_steps(run, item_names)
    return steps[-1] if steps else None


def saved_steps(run: str | Path, item_names: tuple[str, ...]) -> list[int]:
    """Every saved step of ``run``, oldest first (empty without a checkpoint folder)."""
    if not (Path(run) / CHECKPOINTS).is_dir():
        return []
    manager = checkpoint_manager(run, item_names, create=False)
    try:
        return sorted(int(s) for s in manager.all_steps())
    finally:
        manager.close()


def step_to_restore(run: str | Path, item_names: tuple[str, ...], step: int | None) -> int:
    """``step``, or the newest saved one when None; a ``CheckpointError`` naming the fix when the
    run saved none, or lists the saved steps when ``step`` is not one of them."""
    folder = Path(run) / CHECKPOINTS
    saved = saved_steps(run, item_names)
    if not saved:
        raise CheckpointError(
            f"no checkpoint under {folder}; the run never saved one: retrain with --overwrite"
        )
    if step is None:
        return saved[-1]
    if step not in saved:
        raise CheckpointError(f"{folder} has no step {step}; its saved steps are {saved}")
    return step


# --- run folders --------------------------------------------------------------------------------
def check_run_folder(
    out: str | Path, overwrite: bool, resume: bool, sidecar: str = SIDECAR
) -> Path:
    """Raise unless ``out`` may be used as asked; touches nothing. Returns ``out`` absolute.

    :class:`ConfigError` for both flags at once or an existing run without either;
    :class:`CheckpointError` for ``resume`` of a folder without ``sidecar``.
    """
    out = Path(out).absolute()
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume exclude each other: pick one")
    if resume:
        if not (out / sidecar).is_file():
            raise CheckpointError(
                f"cannot resume: {out / sidecar} does not exist; train without --resume first"
            )
        return out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder; choose another --out")
    if not overwrite and out.exists() and any(out.iterdir()):
        raise ConfigError(
            f"run folder {out} already exists; pass --overwrite to replace it, --resume to "
            "continue it, or choose another --out"
        )
    return out


def prepare_run(out: str | Path, overwrite: bool, resume: bool, sidecar: str = SIDECAR) -> Path:
    """Create (or, resuming, reuse) a run folder; replace an existing one only if ``overwrite``.

    Returns the folder's absolute path; raises as :func:`check_run_folder` does.
    """
    out = check_run_folder(out, overwrite, resume, sidecar)
    if not resume:
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
    return out


# --- provenance ---------------------------------------------------------------------------------
GIT_COMMIT_ENV = "HEXJAX_GIT_COMMIT"


def git_commit(cwd: str | Path | None = None) -> str:
    """``HEAD``'s commit hash of the git checkout holding ``cwd`` (default: this package's
    source), or ``"unknown"`` where there is none (no git, not a checkout, no commit yet).

    ``$HEXJAX_GIT_COMMIT``, when set, wins: the GPU machine runs on a copy of the working tree
    whose own git history is not the one the run came from, so the call passes the commit.
    """
    if os.environ.get(GIT_COMMIT_ENV):
        return os.environ[GIT_COMMIT_ENV]
    where = Path(__file__).resolve().parent if cwd is None else Path(cwd)
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=where,
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def device_kind(count: bool = False) -> str:
    """The default backend's first device kind (e.g. ``"NVIDIA H100 80GB HBM3"``, ``"cpu"``);
    with ``count``, prefixed by the number of devices: ``"8 x NVIDIA H100 80GB HBM3"``."""
    import jax

    kind = jax.devices()[0].device_kind
    return f"{jax.device_count()} x {kind}" if count else kind


# --- JSON sidecars ------------------------------------------------------------------------------
def write_json(path: str | Path, data: Any, *, indent: int = 2, sort_keys: bool = True) -> Path:
    """Write ``data`` as JSON to ``path`` atomically: readers see the old file or the new one,
    never a partial one. The text is serialised before anything is written, and the hidden
    temporary file beside ``path`` is removed if writing fails."""
    path = Path(path)
    text = json.dumps(data, indent=indent, sort_keys=sort_keys)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_sidecar(run: str | Path, sidecar: Mapping[str, Any], name: str = SIDECAR) -> Path:
    """Write a run's sidecar ``run/name`` atomically (see :func:`write_json`)."""
    return write_json(Path(run) / name, dict(sidecar))


# Which trainer wrote a sidecar, from what only it writes: (kind, key, the module that writes it).
_KINDS = (("VLA", "embodiments", "hexjax.train_vla"), ("WBC", "skill", "hexjax.train_wbc"))


def _written_by(sidecar: dict) -> tuple[str, str] | None:
    """(kind, module) of the trainer that wrote ``sidecar``, or None when neither did."""
    for kind, key, script in _KINDS:
        if key in sidecar:
            return kind, script
    return None


def read_sidecar(
    run: str | Path,
    *,
    what: str,
    script: str,
    required: Iterable[str] = (),
    check: Callable[[dict], None] | None = None,
    name: str = SIDECAR,
) -> dict:
    """A run's sidecar ``run/name`` as a dict, or a :class:`CheckpointError` naming the fix.

    ``what`` names the kind of run (``"WBC"``) and ``script`` the module that writes it
    (``"hexjax.train_wbc"``), for the messages. The sidecar must be a JSON object holding the
    ``required`` keys; ``check`` may refuse it further by raising ``ValueError``, ``KeyError`` or
    ``TypeError``.
    """
    path = Path(run) / name
    if not path.is_file():
        inside = sorted(p.parent.name for p in Path(run).glob(f"*/{name}"))
        hint = f" (it holds the runs {', '.join(inside)}: pass one of them)" if inside else ""
        raise CheckpointError(
            f"{path} not found: {run} is not a hexjax {what} run folder{hint}; pass the --out "
            f"folder that python -m {script} wrote"
        )
    try:
        sidecar = json.loads(path.read_text())
        if not isinstance(sidecar, dict):
            raise TypeError(f"a JSON {type(sidecar).__name__}, not an object")
        other = _written_by(sidecar)
        if other is not None and other[0] != what:
            raise CheckpointError(
                f"{run} is a hexjax {other[0]} run (python -m {other[1]} wrote it), not a {what} "
                f"run; pass a run folder of python -m {script}"
            )
        if check is not None:
            check(sidecar)
        for key in required:
            sidecar[key]  # noqa: B018
    except (ValueError, KeyError, TypeError) as err:  # JSONDecodeError, UnicodeDecodeError
        raise CheckpointError(
            f"{path} is corrupt ({err}); retrain with python -m {script} --overwrite"
        ) from err
    return sidecar


__all__ = [
    "SIDECAR",
    "check_run_folder",
    "device_kind",
    "git_commit",
    "prepare_run",
    "read_sidecar",
    "write_json",
    "write_sidecar",
]
