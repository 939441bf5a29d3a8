"""Counting and casting parameters (``python -m hexjax.vla --config paper`` prints a preset's)."""

from __future__ import annotations

from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np


def param_count(params) -> int:
    """Number of scalars in a parameter tree (arrays or ``jax.ShapeDtypeStruct`` leaves)."""
    return int(sum(np.prod(leaf.shape, dtype=np.int64) for leaf in jax.tree.leaves(params)))


def param_breakdown(params, depth: int = 1) -> dict[str, int]:
    """Scalars per path prefix of ``depth`` keys, e.g. {"vlm": ..., "upp": ..., "action": ...}."""
    counts: dict[str, int] = defaultdict(int)
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = [str(getattr(k, "key", getattr(k, "name", k))) for k in path][:depth]
        counts["/".join(names)] += int(np.prod(leaf.shape, dtype=np.int64))
    return dict(counts)


def cast_params(params, dtype=jnp.bfloat16):
    """Floating-point parameters stored in ``dtype`` (halves inference memory for bfloat16)."""
    return jax.tree.map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, params
    )
