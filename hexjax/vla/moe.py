"""Morphology-aware mixture of experts (HEX Sec. 3.3): top-1 routed SwiGLU experts plus a shared
expert, applied token-wise to the flattened (part, time) token grid of the UPP.

``y = w_top(x) * E_top(x)(x) + Shared(x)`` where ``w_top`` is the softmax probability of the chosen
expert (so the router gets gradients). As in the release, the MoE output replaces its input
(no residual around it); the shared expert keeps a common transformation for every token.

The balance loss is the release's per-sequence form (DeepSeek-MoE ``seq_aux``): for each sequence,
``sum_e f_e * p_e`` with ``f_e`` the fraction of its tokens routed to e times E and ``p_e`` the mean
router probability of e; it is 1 under uniform routing. Its weight (0.01) is applied by the loss.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx, struct
from jaxtyping import Array, Float, Int

from hexjax.vla.config import MoEConfig
from hexjax.vla.layers import SwiGLU, param


@struct.dataclass
class MoEOutput:
    y: Float[Array, "B S D"]
    expert: Int[Array, "B S"]  # chosen expert per token
    weight: Float[Array, "B S"]  # its router probability
    aux_loss: Float[Array, ""]  # per-sequence balance loss (unweighted)


def balance_loss(probs: Float[Array, "B S E"], expert: Int[Array, "B S"]) -> jax.Array:
    """Mean over sequences of ``sum_e (E * count_e / S) * mean_s probs[..., e]`` (top-1)."""
    num_experts = probs.shape[-1]
    frac = jax.nn.one_hot(expert, num_experts, dtype=jnp.float32).mean(axis=1)  # (B, E)
    return jnp.mean(jnp.sum(frac * num_experts * probs.mean(axis=1), axis=-1))


def _swiglu_experts_dense(x, w_gate, w_up, w_down, expert):
    """Every expert on every token, then the chosen one kept: (N, D) -> (N, D)."""
    h = jax.nn.silu(jnp.einsum("nd,edm->nem", x, w_gate)) * jnp.einsum("nd,edm->nem", x, w_up)
    y = jnp.einsum("nem,emd->ned", h, w_down)  # (N, E, D)
    return jnp.take_along_axis(y, expert[:, None, None], axis=1)[:, 0]


def _swiglu_experts_sorted(x, w_gate, w_up, w_down, expert):
    """Tokens grouped by expert and multiplied with ``ragged_dot``: top-1 FLOPs only."""
    num_experts = w_gate.shape[0]
    order = jnp.argsort(expert)  # (N,)
    xs = x[order]
    sizes = jnp.bincount(expert, length=num_experts).astype(jnp.int32)
    h = jax.nn.silu(jax.lax.ragged_dot(xs, w_gate, sizes)) * jax.lax.ragged_dot(xs, w_up, sizes)
    ys = jax.lax.ragged_dot(h, w_down, sizes)
    return jnp.zeros_like(ys).at[order].set(ys)


class MorphologyMoE(nnx.Module):
    def __init__(self, dim: int, cfg: MoEConfig, *, dtype, rngs: nnx.Rngs):
        self.cfg, self.dtype = cfg, dtype
        e, m = cfg.num_experts, cfg.expert_mlp_dim
        self.router = param(rngs, (dim, e), std=None)
        self.w_gate = param(rngs, (e, dim, m), std=None)
        self.w_up = param(rngs, (e, dim, m), std=None)
        self.w_down = param(rngs, (e, m, dim), std=None)
        self.shared = (
            SwiGLU(dim, m * cfg.num_shared_experts, dtype=dtype, rngs=rngs)
            if cfg.num_shared_experts
            else None
        )

    def route(self, x: Float[Array, "B S D"]) -> Float[Array, "B S E"]:
        logits = jnp.einsum("bsd,de->bse", x.astype(jnp.float32), self.router[...])
        return jax.nn.softmax(logits, axis=-1)

    def __call__(self, x: Float[Array, "B S D"]) -> MoEOutput:
        b, s, d = x.shape
        probs = self.route(x)  # (B, S, E), float32
        expert = jnp.argmax(probs, axis=-1)  # (B, S)
        weight = jnp.take_along_axis(probs, expert[..., None], axis=-1)[..., 0]
        xd = x.astype(self.dtype).reshape(b * s, d)
        weights = [self.w_gate[...], self.w_up[...], self.w_down[...]]
        weights = [w.astype(self.dtype) for w in weights]
        experts = _swiglu_experts_sorted if self.cfg.dispatch == "sort" else _swiglu_experts_dense
        y = experts(xd, *weights, expert.reshape(-1)).reshape(b, s, d)
        y = y * weight[..., None].astype(self.dtype)
        if self.shared is not None:
            y = y + self.shared(x.astype(self.dtype))
        return MoEOutput(
            y=y,
            expert=expert.astype(jnp.int32),
            weight=weight,
            aux_loss=balance_loss(probs, expert),
        )


class DenseFFN(nnx.Module):
    """The no-MoE ablation: one SwiGLU with the active width of the MoE (a routed expert plus the
    shared ones); its "routing" sends every token to expert 0 with weight 1."""

    def __init__(self, dim: int, cfg: MoEConfig, *, dtype, rngs: nnx.Rngs):
        width = cfg.expert_mlp_dim * (1 + cfg.num_shared_experts)
        self.ffn = SwiGLU(dim, width, dtype=dtype, rngs=rngs)
        self.dtype = dtype

    def __call__(self, x: Float[Array, "B S D"]) -> MoEOutput:
        b, s, _ = x.shape
        return MoEOutput(
            y=self.ffn(x.astype(self.dtype)),
            expert=jnp.zeros((b, s), jnp.int32),
            weight=jnp.ones((b, s)),
            aux_loss=jnp.zeros(()),
        )
