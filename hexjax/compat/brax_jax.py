"""brax 0.14.2 on jax >= 0.10: the one shim hexjax needs.

brax 0.14.2's training loops (``brax.training.agents.ppo.train`` and ``apg``/``sac``) call
``jax.device_put_replicated``, which jax removed in 0.10 (brax issue 671). Until brax releases a
fix, :func:`ensure_device_put_replicated` installs an equivalent: each leaf gets a new leading
axis of size ``len(devices)``, one slice per device, placed by an identity ``pmap`` over those
devices with brax's axis name. That placement matters: the arrays then carry exactly the
sharding that the outputs of brax's pmapped training epoch carry, so the epoch sees the same
input shardings on its first call (the replicated training state) as on every later one (its
own outputs) and compiles once. Arrays placed on any other mesh (another axis name is enough)
cost a second full compile of the epoch on its second call (about 45 s on an H100 for the walk
skill).

It is called explicitly by hexjax's trainers (never at import time), does nothing when jax still
has the function, and can be removed as soon as the pinned brax no longer calls it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

# The axis name of brax's pmapped training loops (``_PMAP_AXIS_NAME`` in ppo, sac and apg): a
# pmap's outputs live on a mesh named after its axis, so the copies are placed under the same one.
BRAX_PMAP_AXIS = "i"


def device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """Stack ``tree`` ``len(devices)`` times along a new axis 0, one slice per device."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device")
    n = len(devices)

    def stack(leaf):
        leaf = leaf if isinstance(leaf, jax.Array) else jnp.asarray(leaf)  # Python scalars too
        return jnp.broadcast_to(leaf[None], (n, *leaf.shape))

    place = jax.pmap(lambda t: t, axis_name=BRAX_PMAP_AXIS, devices=devices)
    return place(jax.tree.map(stack, tree))


def ensure_device_put_replicated() -> bool:
    """Give jax a ``device_put_replicated`` if it lacks one. Returns True if it installed it."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
