"""Data parallelism for hexjax's own trainer (AMP): the env batch laid out over local devices.

brax's ``ppo.train`` (stand, walk) already runs on every local device (it ``pmap``s its epoch
and splits ``num_envs`` across devices). The AMP trainer is a single ``jax.jit``; here its env
batch is sharded along the env axis over a one-axis mesh and everything else (parameters,
optimiser and normaliser states, replay buffer, expert pairs) is replicated. XLA's partitioner
(GSPMD) then splits the unrolls across devices and reduces the means of the losses, gradients
and statistics across them: the same program on one device and on many, no code of ours per
device. One device: these functions leave a tree as it is (``train_amp`` commits it to that
device before its first iteration).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hexjax.errors import ConfigError

AXIS = "envs"


def env_mesh(num_envs: int, devices: Sequence[jax.Device] | None = None) -> Mesh | None:
    """A one-axis mesh over ``devices`` (default: every local device), or None for one device.

    ``num_envs`` must split evenly: a clear error names the multiples that would.
    """
    devices = list(jax.local_devices() if devices is None else devices)
    if len(devices) <= 1:
        return None
    n = len(devices)
    if num_envs % n:
        raise ConfigError(
            f"ppo.num_envs = {num_envs} does not split over the {n} local devices; use a "
            f"multiple of {n} (e.g. --ppo.num-envs {n * max(1, round(num_envs / n))})"
        )
    return Mesh(np.asarray(devices), (AXIS,))


def shard_envs(tree: Any, mesh: Mesh | None, num_envs: int) -> Any:
    """Leaves with a leading env axis split over the mesh; other leaves replicated."""
    if mesh is None:
        return tree
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())

    def place(x):
        batched = getattr(x, "ndim", 0) > 0 and x.shape[0] == num_envs
        return jax.device_put(x, split if batched else whole)

    return jax.tree.map(place, tree)


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """Every leaf on every device of the mesh (unchanged without one)."""
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))
