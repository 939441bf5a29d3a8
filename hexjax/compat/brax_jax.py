"""brax 0.14.2 on jax >= 0.10: the one shim hexjax needs.

brax 0.14.2's training loops (``brax.training.agents.ppo.train`` and ``apg``/``sac``) call
``jax.device_put_replicated``, which jax removed in 0.10 (brax issue 671). Until brax releases a
fix, :func:`ensure_device_put_replicated` installs an equivalent built from ``jax.device_put`` with
a ``NamedSharding``: each leaf gets a new leading axis of size ``len(devices)`` and is laid out
one slice per device, which is exactly what the ``pmap``-ed training epoch of brax expects.

It is called explicitly by hexjax's trainers (never at import time), does nothing when jax still
has the function, and can be removed as soon as the pinned brax no longer calls it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """Stack ``tree`` ``len(devices)`` times along a new axis 0, one slice per device."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device")
    mesh = Mesh(np.array(devices), ("replica",))
    sharding = NamedSharding(mesh, PartitionSpec("replica"))

    def put(leaf):
        leaf = jnp.asarray(leaf)
        stacked = jnp.broadcast_to(leaf[None], (len(devices), *leaf.shape))
        return jax.device_put(stacked, sharding)

    return jax.tree.map(put, tree)


def ensure_device_put_replicated() -> bool:
    """Give jax a ``device_put_replicated`` if it lacks one. Returns True if it installed it."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
