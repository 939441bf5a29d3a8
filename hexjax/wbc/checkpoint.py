"""WBC run folders: orbax checkpoints, a JSON sidecar, and ``load_policy(path)``.

A run folder written by ``python -m hexjax.train_wbc`` holds::

    run.json              the sidecar: robot, skill, the full TrainConfig, git commit, metrics,
                          wall time, device kind, observation/action sizes, latest step
    checkpoints/<step>/   orbax, one folder per step, items ``params`` (policy and value networks)
                          and ``normalizer`` (the observation statistics) saved separately; AMP
                          runs add the learner items ``disc_params``, ``disc_optimizer``,
                          ``ppo_optimizer`` and ``feature_stats`` (``hexjax.wbc.amp_state``),
                          which a resumed kneel run restores and ``load_policy`` ignores (a
                          release keeps ``disc_params`` and ``feature_stats`` only)
    motions/              the reference motions the env was built from (.npz)
    metrics.json, curves.png, eval.json

Nothing is pickled. Every failure to read a run is a :class:`hexjax.errors.CheckpointError` that
names the file and the fix.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks
from flax import serialization
from jaxtyping import Array, Float

from hexjax import runs
from hexjax.errors import CheckpointError, UnknownNameError
from hexjax.wbc.amp_state import DISCRIMINATOR_ITEMS, LEARNER_ITEMS

SIDECAR = "run.json"
CHECKPOINTS = runs.CHECKPOINTS
# 2: tracking actions are residuals around the reference (feed-forward); 3: tracking policies
# observe the reference (TrackingConfig.observe_reference); 4: kneel actions are residuals around
# the kneel clip (KneelConfig.posture_feedforward); 5: kneel policies observe their base's offset
# from the clip's base path (KneelConfig.observe_position); 6: and their heading's from the clip's
# (KneelConfig.observe_heading)
FORMAT_VERSION = 6
# Switches that change what a policy's inputs or outputs mean, per config section, each with the
# sidecar format that introduced it: older runs were trained with it off (``_upgrade``), and a run
# resumes only with the values it was trained with (``hexjax.train_wbc``).
POLICY_SWITCHES = {
    "tracking": {"reference_feedforward": 2, "observe_reference": 3},
    "kneel": {"posture_feedforward": 4, "observe_position": 5, "observe_heading": 6},
}


# --- run folders (the policy lives in hexjax.runs) ---
def prepare_run(out: str | Path, overwrite: bool, resume: bool) -> Path:
    """Create (or reuse, when resuming) a run folder. Refuses to overwrite without being asked."""
    return runs.prepare_run(out, overwrite, resume, SIDECAR)


git_commit = runs.git_commit  # HEAD of hexjax's checkout, or "unknown"


def device_kind() -> str:
    """The first device's kind, e.g. ``"NVIDIA H100 80GB HBM3"``."""
    return runs.device_kind()


# --- configs to and from JSON ---
def to_jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)  # "inf": JSON has no infinity
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def from_jsonable(cls: type, data: Mapping[str, Any]) -> Any:
    """Rebuild a (nested, frozen) dataclass from :func:`to_jsonable`'s output."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _convert(hints[f.name], data[f.name])
    return cls(**kwargs)


def _convert(hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if value is None:
        return None
    if dataclasses.is_dataclass(hint):
        return from_jsonable(hint, value)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return _convert(options[0], value)
    if origin is tuple:
        args = typing.get_args(hint)
        inner = args[0] if args else Any
        return tuple(_convert(inner, v) for v in value)
    if hint is float:
        return float(value)
    if hint is Path:
        return Path(value)
    return value


# --- sidecar ---
def read_sidecar(run: Path) -> dict:
    sidecar = runs.read_sidecar(
        run,
        what="WBC",
        script="hexjax.train_wbc",
        required=("robot", "skill", "config"),
        name=SIDECAR,
    )
    return _upgrade(sidecar)


def _upgrade(sidecar: dict) -> dict:
    """Sidecars of older formats, read as they were trained.

    Format 1 predates ``TrackingConfig.reference_feedforward``: its tracking policies output
    offsets from the stand pose. Formats 1 and 2 predate ``observe_reference``: their policies'
    observations end before the reference. Formats 1-3 predate ``KneelConfig.posture_feedforward``:
    their kneel policies output offsets from the stand pose. Formats 1-4 predate
    ``KneelConfig.observe_position``: their kneel observations end before the base offset; formats
    1-5 predate ``observe_heading``: they end before the heading offset. Each switch is set off
    rather than taking the new default.
    """
    version = sidecar.get("format_version", 1)
    for section, switches in POLICY_SWITCHES.items():
        if section in sidecar["config"]:
            older = {name: False for name, since in switches.items() if version < since}
            sidecar["config"][section] = older | sidecar["config"][section]
    return sidecar


def write_sidecar(run: Path, sidecar: Mapping[str, Any]) -> None:
    runs.write_sidecar(run, to_jsonable(dict(sidecar)), SIDECAR)


def check_run(sidecar: Mapping[str, Any], run: Path, robot: str | None, skill: str | None) -> None:
    """Refuse a run made for another robot or skill than the caller's (and a robot name that
    names no robot at all)."""
    from hexjax.embodiment import registry

    if robot is not None and robot not in registry.names():
        raise UnknownNameError("robot", robot, registry.names())
    for key, want in (("robot", robot), ("skill", skill)):
        if want is not None and sidecar[key] != want:
            raise CheckpointError(
                f"{Path(run) / SIDECAR}: this checkpoint was trained for {key} "
                f"{sidecar[key]!r}, not {want!r}; pass a run of {want!r} or use --{key} "
                f"{sidecar[key]}"
            )


# --- orbax ---
ITEMS = ("params", "normalizer", *LEARNER_ITEMS)


KEEP = 3  # checkpoints a run keeps by default (the newest; TrainConfig.keep_checkpoints)


def _manager(run: Path, create: bool = True, keep: int = KEEP):
    return runs.checkpoint_manager(run, ITEMS, keep=keep, create=create)


def save(
    run: Path,
    step: int,
    params: tuple[Any, Any, Any],
    learner: Mapping[str, Any] | None = None,
    keep: int = KEEP,
) -> None:
    """Save brax's ``(normalizer, policy, value)`` params at ``step``; the run keeps its newest
    ``keep`` checkpoints.

    ``learner``: the AMP trainer's ``learner_state`` (all of ``LEARNER_ITEMS``), saved as one
    orbax item each, so that PPO checkpoints keep their two-item layout.
    """
    import orbax.checkpoint as ocp

    normalizer, policy, value = jax.device_get(params)
    items = {
        "params": serialization.to_state_dict({"policy": policy, "value": value}),
        "normalizer": serialization.to_state_dict(normalizer),
    }
    if learner is not None:
        if set(learner) != set(LEARNER_ITEMS):
            raise CheckpointError(
                f"save: learner items are {sorted(learner)}, expected {sorted(LEARNER_ITEMS)} "
                "(hexjax.wbc.amp_state.learner_state)"
            )
        items |= {
            name: serialization.to_state_dict(jax.device_get(learner[name])) for name in learner
        }
    manager = _manager(run, keep=keep)
    manager.save(
        int(step),
        args=ocp.args.Composite(**{k: ocp.args.StandardSave(v) for k, v in items.items()}),
        force=True,
    )
    manager.wait_until_finished()
    manager.close()


def latest_step(run: Path) -> int | None:
    return runs.latest_step(run, ITEMS)


def saved_steps(run: Path) -> list[int]:
    return runs.saved_steps(run, ITEMS)


def restore(run: Path, sidecar: Mapping[str, Any], step: int | None = None) -> tuple[int, tuple]:
    """``(step, (normalizer, policy, value))`` from a run's latest (or given) checkpoint."""
    import orbax.checkpoint as ocp

    folder = Path(run) / CHECKPOINTS
    step = runs.step_to_restore(run, ITEMS, step)
    templates = _templates(sidecar)
    # Abstract targets on this process's first device: a checkpoint written on a GPU restores on a
    # CPU (orbax refuses a device topology it cannot see unless told where the arrays go).
    targets = {
        "normalizer": _local_target(serialization.to_state_dict(templates[0])),
        "params": _local_target(serialization.to_state_dict(templates[1])),
    }
    manager = _manager(run, create=False)
    try:
        restored = manager.restore(
            step,
            args=ocp.args.Composite(
                **{name: ocp.args.StandardRestore(t) for name, t in targets.items()}
            ),
        )
        params = serialization.from_state_dict(templates[1], restored["params"])
        normalizer = serialization.from_state_dict(templates[0], restored["normalizer"])
    except Exception as err:  # orbax raises many kinds on a damaged folder
        raise CheckpointError(
            f"checkpoint {folder / str(step)} is corrupt or incomplete ({type(err).__name__}: "
            f"{err}); delete that step folder to fall back to an earlier one, or retrain with "
            "--overwrite"
        ) from err
    finally:
        manager.close()
    return step, (normalizer, params["policy"], params["value"])


def restore_learner(run: Path, step: int) -> dict[str, Any] | None:
    """The AMP learner items saved at ``step`` (plain state dicts), or ``None`` if it has none.

    ``None`` for PPO runs and for kneel runs saved before the learner was kept. A release keeps
    ``DISCRIMINATOR_ITEMS`` without the optimiser states (``hexjax.release``): that gives those
    two. A step holding any other part of the learner is incomplete and raises.
    """
    import orbax.checkpoint as ocp

    folder = Path(run) / CHECKPOINTS / str(int(step))
    present = [name for name in LEARNER_ITEMS if (folder / name).is_dir()]
    if not present:
        return None
    if set(present) not in (set(LEARNER_ITEMS), set(DISCRIMINATOR_ITEMS)):
        missing = sorted(set(LEARNER_ITEMS) - set(present))
        raise CheckpointError(
            f"checkpoint {folder} lacks the AMP learner items {missing}; delete that step folder "
            "to fall back to an earlier one, or retrain with --overwrite"
        )
    manager = _manager(run, create=False)
    try:
        restored = manager.restore(
            int(step),
            args=ocp.args.Composite(**{k: ocp.args.StandardRestore() for k in present}),
        )
        return {name: restored[name] for name in present}
    except Exception as err:  # orbax raises many kinds on a damaged folder
        raise CheckpointError(
            f"checkpoint {folder} has corrupt AMP learner items ({type(err).__name__}: {err}); "
            "delete that step folder to fall back to an earlier one, or retrain with --overwrite"
        ) from err
    finally:
        manager.close()


def _ppo_config(sidecar: Mapping[str, Any]):
    from hexjax.wbc.ppo import PPOConfig

    return from_jsonable(PPOConfig, sidecar["config"]["ppo"])


def _network(sidecar: Mapping[str, Any]):
    from hexjax.wbc.ppo import make_network_factory

    normalize = running_statistics.normalize
    return make_network_factory(_ppo_config(sidecar))(
        int(sidecar["observation_size"]),
        int(sidecar["action_size"]),
        preprocess_observations_fn=normalize,
    )


def _local_target(tree: Any) -> Any:
    """``jax.ShapeDtypeStruct`` leaves placed on the first local device."""
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype, sharding=device), tree
    )


def _templates(sidecar: Mapping[str, Any]):
    network = _network(sidecar)
    key_policy, key_value = jax.random.split(jax.random.PRNGKey(0))
    normalizer = running_statistics.init_state(
        specs.Array((int(sidecar["observation_size"]),), jnp.dtype("float32"))
    )
    params = {
        "policy": network.policy_network.init(key_policy),
        "value": network.value_network.init(key_value),
    }
    return normalizer, params


# --- policies ---
@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A ready policy: ``policy(obs) -> action`` (deterministic, jitted), with its run's facts."""

    run: Path
    step: int
    sidecar: dict
    params: tuple[Any, Any, Any]
    apply: Callable[[Float[Array, "... O"]], Float[Array, "... A"]]

    def __call__(self, obs: Float[Array, "... O"]) -> Float[Array, "... A"]:
        return self.apply(obs)


def make_apply(sidecar: Mapping[str, Any], params) -> Callable:
    """The deterministic policy function of brax params (normalizer, policy, value)."""
    inference = ppo_networks.make_inference_fn(_network(sidecar))(
        (params[0], params[1]), deterministic=True
    )
    key = jax.random.PRNGKey(0)  # unused by a deterministic policy
    return jax.jit(lambda obs: inference(obs, key)[0])


def load_policy(
    path: str | Path, robot: str | None = None, skill: str | None = None, step: int | None = None
) -> LoadedPolicy:
    """Load a trained skill from its run folder; refuse one made for another robot or skill."""
    run = Path(path).absolute()
    sidecar = read_sidecar(run)
    check_run(sidecar, run, robot, skill)
    step, params = restore(run, sidecar, step)
    return LoadedPolicy(
        run=run, step=step, sidecar=sidecar, params=params, apply=make_apply(sidecar, params)
    )


__all__ = [
    "LoadedPolicy",
    "check_run",
    "device_kind",
    "from_jsonable",
    "git_commit",
    "latest_step",
    "load_policy",
    "make_apply",
    "prepare_run",
    "read_sidecar",
    "restore",
    "restore_learner",
    "save",
    "saved_steps",
    "to_jsonable",
    "write_sidecar",
]
