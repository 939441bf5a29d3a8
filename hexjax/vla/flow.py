"""Flow matching as HEX uses it (Sec. 3.5), as pure functions.

Path: ``x_lambda = (1 - lambda) * noise + lambda * data`` so lambda = 0 is noise and lambda = 1 is
data; target velocity ``data - noise``. Sampling integrates dx/dlambda = v(x, lambda) with Euler
steps from lambda = 0 to 1.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

BETA_ALPHA, BETA_BETA, BETA_S = 1.5, 1.0, 0.999  # release (GR00T) time distribution


def sample_time(key: jax.Array, shape: tuple[int, ...], kind: str) -> jax.Array:
    """lambda ~ U(0, 1) (``"uniform"``, paper) or (0.999 - Beta(1.5, 1)) / 0.999 (``"beta"``,
    release: more weight near the noise end), clipped at 0 (the release lets the 0.1% of draws
    above 0.999 go slightly negative)."""
    if kind == "uniform":
        return jax.random.uniform(key, shape)
    if kind == "beta":
        beta = jax.random.beta(key, BETA_ALPHA, BETA_BETA, shape)
        return jnp.maximum((BETA_S - beta) / BETA_S, 0.0)
    raise ValueError(f"unknown time sampling {kind!r}; valid: 'uniform', 'beta'")


def interpolate(noise: jax.Array, data: jax.Array, lam: Float[Array, " B"]) -> jax.Array:
    """x_lambda = (1 - lambda) noise + lambda data, lambda broadcast over trailing axes."""
    lam = lam.reshape(lam.shape + (1,) * (data.ndim - lam.ndim))
    return (1.0 - lam) * noise + lam * data


def target_velocity(noise: jax.Array, data: jax.Array) -> jax.Array:
    return data - noise


def euler_sample(
    velocity: Callable[..., jax.Array],
    x0: jax.Array,
    num_steps: int,
    *,
    unroll: bool = False,
    per_step: Any = None,
) -> jax.Array:
    """Integrate ``x' = velocity(x, lambda)`` from ``x0`` at lambda = 0 to lambda = 1.

    ``velocity`` gets lambda as a (B,) array (B = x0.shape[0]); with ``per_step`` (a pytree whose
    leaves have a leading axis ``num_steps``: what depends on the step's lambda alone, computed
    for all steps before the loop, see :func:`step_times`) it is called as
    ``velocity(x, lambda, per_step_i)``. The loop is a ``lax.scan``, so the model is compiled once
    whatever ``num_steps``. ``unroll`` writes the steps out one after the other instead: a program
    ``num_steps`` times longer to compile, but with no device-side loop between the steps, so
    that at batch 1 (where the GPU waits on kernel launches, not on arithmetic) the whole denoise
    can be captured and launched as one command buffer.
    """
    dt = 1.0 / num_steps
    lams = step_times(num_steps, x0.shape[0])

    def step(x, xs):
        lam, extra = xs
        v = velocity(x, lam) if per_step is None else velocity(x, lam, extra)
        return x + dt * v, None

    if unroll:
        x = x0
        for i in range(num_steps):
            extra = None if per_step is None else jax.tree.map(lambda a, i=i: a[i], per_step)
            x, _ = step(x, (lams[i], extra))
        return x
    x, _ = jax.lax.scan(step, x0, (lams, per_step))
    return x


def step_times(num_steps: int, batch: int) -> Float[Array, "S B"]:
    """The lambda of each Euler step of :func:`euler_sample`, (num_steps, batch)."""
    lam = jnp.arange(num_steps, dtype=jnp.float32) * (1.0 / num_steps)
    return jnp.broadcast_to(lam[:, None], (num_steps, batch))
