"""The AMP learner's state: what one iteration updates, what a checkpoint keeps, how it comes back.

:class:`AMPTrainingState` is the carry of ``hexjax.wbc.amp_train``'s jitted iteration.
:func:`learner_state` is the part of it besides the policy params that a resumed run needs
(discriminator params, both optimiser states, the discriminator's feature statistics), as plain
state dicts that orbax saves item by item (``hexjax.wbc.checkpoint``). :func:`restored` puts an
:class:`AMPRestore` back into a freshly built state, refusing shapes the config does not build
(a run resumed with other network sizes). The replay buffer is not part of a checkpoint.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from flax import serialization, struct

from hexjax.errors import ConfigError
from hexjax.wbc import amp

LEARNER_ITEMS = ("disc_params", "disc_optimizer", "ppo_optimizer", "feature_stats")
# What judges style: a new kneel run started from another kneel run takes these over (it sees the
# same AMP features), with the discriminator's optimiser state where the source kept it, never the
# PPO optimiser state (its policy may read other inputs).
DISCRIMINATOR_ITEMS = ("disc_params", "feature_stats")
# What only training goes on with: a release (``hexjax.release``) leaves both out, and a run
# resumed or started from it begins them afresh.
OPTIMIZER_ITEMS = ("disc_optimizer", "ppo_optimizer")


@struct.dataclass
class AMPTrainingState:
    """Everything one AMP iteration updates, besides the env state."""

    ppo_params: ppo_losses.PPONetworkParams
    ppo_optimizer_state: optax.OptState
    obs_normalizer: running_statistics.RunningStatisticsState
    disc_params: Any
    disc_optimizer_state: optax.OptState
    feature_stats: amp.FeatureStats
    replay: amp.ReplayBuffer


@dataclasses.dataclass(frozen=True)
class AMPRestore:
    """Where a resumed run starts: its step, ``(normalizer, policy, value)`` and the learner.

    ``learner`` is :func:`learner_state` of the saved run (state dicts, as a checkpoint returns
    them); ``None`` (a run saved before the learner was kept) restarts the discriminator, its
    statistics and both optimisers from their initial values. It must hold
    ``DISCRIMINATOR_ITEMS``; each of ``OPTIMIZER_ITEMS`` it lacks starts afresh (the PPO
    optimiser of a new run started from another kneel run; both of a run from a release).
    """

    step: int
    params: tuple[Any, Any, Any]
    learner: Mapping[str, Any] | None = None


def host_copy(tree: Any) -> Any:
    """Every leaf copied to a numpy array. ``jax.device_get`` leaves some leaves (the ``UInt64``
    counts of running statistics) as device arrays, which the trainer's next, donating iteration
    would delete under the caller."""
    return jax.tree.map(np.array, tree)


def learner_state(ts: AMPTrainingState) -> dict[str, Any]:
    """The parts of ``ts`` besides the policy params that a resumed run needs, as state dicts."""
    items = (ts.disc_params, ts.disc_optimizer_state, ts.ppo_optimizer_state, ts.feature_stats)
    return {
        name: serialization.to_state_dict(host_copy(item))
        for name, item in zip(LEARNER_ITEMS, items, strict=True)
    }


def _onto(template: Any, saved: Any, name: str) -> Any:
    """``saved`` (state dict or typed) in the structure of ``template``; refuses other shapes."""
    try:
        out = serialization.from_state_dict(template, serialization.to_state_dict(saved))
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(
            f"the restored {name} does not fit this config's networks ({err}); resume with the "
            "run's own network sizes, or retrain with --overwrite"
        ) from err
    want = [jnp.shape(x) for x in jax.tree.leaves(template)]
    got = [jnp.shape(x) for x in jax.tree.leaves(out)]
    if jax.tree.structure(template) != jax.tree.structure(out) or want != got:
        raise ConfigError(
            f"the restored {name} has shapes {got}, this config builds {want}; resume with the "
            "run's own network sizes, or retrain with --overwrite"
        )
    # Copies: the trainer donates its state, and must not delete the caller's arrays.
    return jax.tree.map(lambda t, x: jnp.array(x, jnp.asarray(t).dtype, copy=True), template, out)


def restored(ts: AMPTrainingState, restore: AMPRestore) -> AMPTrainingState:
    """``ts`` (freshly built by the trainer) with ``restore``'s params and learner put in.

    ``ts`` supplies the structure and shapes, so a checkpoint's plain state dicts become typed
    optax and running-statistics states again; the replay buffer stays as ``ts`` has it (empty).
    """
    normalizer, policy, value = restore.params
    ts = ts.replace(
        obs_normalizer=_onto(ts.obs_normalizer, normalizer, "observation normalizer"),
        ppo_params=_onto(ts.ppo_params, ts.ppo_params.replace(policy=policy, value=value), "PPO"),
    )
    if restore.learner is None:
        return ts
    missing = sorted(set(DISCRIMINATOR_ITEMS) - set(restore.learner))
    if missing:
        raise ConfigError(
            f"AMPRestore.learner lacks {missing}; it needs {list(DISCRIMINATOR_ITEMS)} and may "
            f"hold {list(OPTIMIZER_ITEMS)}"
        )
    saved = restore.learner
    ts = ts.replace(
        disc_params=_onto(ts.disc_params, saved["disc_params"], "discriminator"),
        feature_stats=_onto(ts.feature_stats, saved["feature_stats"], "AMP feature statistics"),
    )
    if "disc_optimizer" in saved:
        ts = ts.replace(
            disc_optimizer_state=_onto(
                ts.disc_optimizer_state, saved["disc_optimizer"], "discriminator optimiser state"
            )
        )
    if "ppo_optimizer" in saved:  # absent for a new run started from another: its nets are new
        ts = ts.replace(
            ppo_optimizer_state=_onto(
                ts.ppo_optimizer_state, saved["ppo_optimizer"], "PPO optimiser state"
            )
        )
    return ts


__all__ = [
    "DISCRIMINATOR_ITEMS",
    "LEARNER_ITEMS",
    "OPTIMIZER_ITEMS",
    "AMPRestore",
    "AMPTrainingState",
    "host_copy",
    "learner_state",
    "restored",
]
