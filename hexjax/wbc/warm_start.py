"""Start a PPO skill from another skill's trained policy (``TrainConfig.init_from``).

The stand and walk policies read the same observation vector, but each skill holds some of its
entries fixed: the walk's mode one-hot always says "walk" and its torso-height command never
moves. The source's observation normaliser learnt a standard deviation of zero there (brax clips
it to 1e-6), so a value the source never saw comes out a million standard deviations wide and the
policy falls within a few control steps. :func:`adapt` makes the source fit the new skill:

- for every input the source saw (almost) constant, its normaliser takes the mean and standard
  deviation of the new skill's observations (1 where those are constant too), consistently in
  brax's Welford state, so that its next updates keep it sane;
- the rows of those inputs in the policy's and value's first layers become zero: their weights
  were never trained (a normalised input of zero carries no gradient), and with them at zero the
  adapted networks compute exactly what the source computed on the inputs it knew. Training then
  learns what the new inputs mean.

On the compact robot (2026-12-13, CPU, 16 episodes of 10 s in the stand env, no training): the
released walk falls after 8-24 control steps in every episode; adapted, it falls after 101-391
steps (2-7.8 s) in 14 and stays up in 2.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme.running_statistics import RunningStatisticsState
from jaxtyping import Array, Float

from hexjax.errors import CheckpointError

MIN_STD = 1e-3  # an input whose source standard deviation is below this was never seen to move


def _count(normalizer: RunningStatisticsState) -> float:
    count = normalizer.count
    return float(count.to_numpy() if hasattr(count, "to_numpy") else count)  # brax's UInt64


def unseen_inputs(normalizer: RunningStatisticsState, min_std: float = MIN_STD) -> np.ndarray:
    """Indices of the observation entries the source's normaliser saw (almost) constant."""
    return np.flatnonzero(np.asarray(normalizer.std) < min_std)


def _zero_input_rows(params: Any, rows: np.ndarray, size: int) -> Any:
    """``params`` of a brax MLP with the first layer's kernel rows ``rows`` set to zero."""
    layers = params["params"]
    first = "hidden_0" if "hidden_0" in layers else min(layers)  # brax's MLP names hidden_<i>
    kernel = layers[first].get("kernel")
    if kernel is None or kernel.ndim != 2 or kernel.shape[0] != size:
        raise CheckpointError(
            f"the source network's first layer {first!r} is not a ({size}, width) kernel; "
            "start from a run with brax's MLP policy, or from scratch (--init-from None)"
        )
    kernel = kernel.at[jnp.asarray(rows)].set(0.0)
    return {**params, "params": {**layers, first: {**layers[first], "kernel": kernel}}}


def adapt(
    params: tuple[RunningStatisticsState, Any, Any],
    observations: Float[Array, "N O"],
    min_std: float = MIN_STD,
) -> tuple[tuple[RunningStatisticsState, Any, Any], list[int]]:
    """The source's ``(normalizer, policy, value)`` fitted to a new skill whose observations
    ``observations`` (a batch from its reset states) come from; returns them and the indices of
    the inputs it changed."""
    normalizer, policy, value = params
    obs = np.asarray(observations, np.float64)
    size = int(np.asarray(normalizer.mean).shape[0])
    if obs.ndim != 2 or obs.shape[1] != size:
        raise CheckpointError(
            f"observations of shape {obs.shape} do not fit the source's normaliser of {size} "
            "inputs; the run started from must observe what this one does"
        )
    rows = unseen_inputs(normalizer, min_std)
    if rows.size == 0:
        return params, []
    mean, std = obs.mean(0), obs.std(0)
    new_std = np.where(std > min_std, std, 1.0)
    unseen = np.zeros(size, bool)
    unseen[rows] = True

    def fit(source, new):
        source = np.asarray(source)
        return jnp.asarray(np.where(unseen, new, source), dtype=source.dtype)

    normalizer = normalizer.replace(
        mean=fit(normalizer.mean, mean),
        std=fit(normalizer.std, new_std),
        # brax's Welford state: std = sqrt(summed_variance / count)
        summed_variance=fit(normalizer.summed_variance, new_std**2 * _count(normalizer)),
    )
    policy = _zero_input_rows(policy, rows, size)
    value = _zero_input_rows(value, rows, size)
    return (normalizer, policy, value), [int(r) for r in rows]


def sample_observations(env, n: int = 256, seed: int = 0) -> jax.Array:
    """Observations of ``n`` reset states of ``env`` (randomised commands and references)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.jit(jax.vmap(env.reset))(keys).obs
