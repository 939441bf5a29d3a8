"""The HEX network as one ``nnx.Module``: VLM (+ query projection), UPP, action expert.

Its three top-level children are also the optimiser's parameter groups (``hexjax.vla.optim``):
``vlm`` and ``query_proj`` train at the VLM rate, ``upp`` and ``action`` at theirs.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from flax import nnx
from jaxtyping import Array, Bool, Float

from hexjax.errors import ConfigError
from hexjax.vla.action_expert import ActionExpert
from hexjax.vla.batch import HistoryCache
from hexjax.vla.config import HexConfig, VLMConfig
from hexjax.vla.layers import linear
from hexjax.vla.upp import UPP
from hexjax.vla.vlm import TransformerVLM, VLMBackbone, VLMOutput

VLMFactory = Callable[..., VLMBackbone]  # (VLMConfig, *, dtype, remat, rngs) -> VLMBackbone


def default_vlm(cfg: VLMConfig, *, dtype, remat: bool, rngs: nnx.Rngs) -> VLMBackbone:
    return TransformerVLM(cfg, dtype=dtype, remat=remat, rngs=rngs)


class HexModel(nnx.Module):
    def __init__(self, cfg: HexConfig, *, rngs: nnx.Rngs, vlm_factory: VLMFactory | None = None):
        dtype = jnp.dtype(cfg.compute_dtype)
        self.vlm = (vlm_factory or default_vlm)(cfg.vlm, dtype=dtype, remat=cfg.remat, rngs=rngs)
        if not isinstance(self.vlm, VLMBackbone):
            raise ConfigError(f"{type(self.vlm).__name__} does not implement VLMBackbone")
        if (self.vlm.width, self.vlm.num_query_tokens) != (cfg.vlm.width, cfg.vlm.num_query_tokens):
            raise ConfigError(
                f"the VLM gives width {self.vlm.width} and {self.vlm.num_query_tokens} query "
                f"tokens; config.vlm says {cfg.vlm.width} and {cfg.vlm.num_query_tokens}"
            )
        # The release projects the cached query features before they join the memory.
        self.query_proj = linear(cfg.vlm.width, cfg.vlm.width, dtype=dtype, rngs=rngs)
        self.use_history = cfg.use_history
        self.upp = UPP(cfg, dtype=dtype, remat=cfg.remat, rngs=rngs) if cfg.use_upp else None
        self.action = ActionExpert(cfg, dtype=dtype, remat=cfg.remat, rngs=rngs)

    def memory(
        self, vl: VLMOutput, cache: HistoryCache
    ) -> tuple[Float[Array, "B M D"], Bool[Array, "B M"]]:
        """H_vl = [L'; V'; M_vl] and its key mask; invalid cache slots are masked out (and, in
        the no-history ablation, every slot but the newest)."""
        b, s, nq, d = cache.queries.shape
        hist = self.query_proj(cache.queries.reshape(b, s * nq, d))  # (B, S*Nq, D)
        valid = cache.valid if self.use_history else cache.valid & (jnp.arange(s) == s - 1)
        hist_mask = jnp.repeat(valid, nq, axis=1)  # (B, S*Nq)
        memory = jnp.concatenate([vl.features, hist.astype(vl.features.dtype)], axis=1)
        return memory, jnp.concatenate([vl.mask, hist_mask], axis=1)
