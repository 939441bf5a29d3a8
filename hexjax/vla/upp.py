"""Unified Proprioceptive Predictor (HEX Sec. 3.3).

1. Each present part's padded state goes through its (embodiment, part) Linear encoder; an absent
   part gets the learned missing-part token. -> P_t, (B, P, d).
2. The P current tokens and P x (S - 1) learned future query tokens form a (part, time) grid;
   temporal and part position embeddings are added; the grid is flattened part-major (P*S tokens).
3. MoE -> transformer (even layers cross-attend to the VL memory [L'; V'; M_vl], odd layers
   self-attend; each layer has a GEGLU feed-forward) -> MoE.
4. The future latents P'_{t+1..} go through the (embodiment, part) Linear decoders D_s.

All P*S output tokens (current included, P_{t:t+tau_p}) are the proprioceptive memory H^p of
the action expert.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx, struct
from jaxtyping import Array, Bool, Float, Int

from hexjax.vla.batch import Routing
from hexjax.vla.config import HexConfig
from hexjax.vla.layers import (
    GEGLU,
    Attention,
    BankLinear,
    LayerNorm,
    call_module,
    dropout,
    param,
    sub_key,
)
from hexjax.vla.moe import DenseFFN, MorphologyMoE


@struct.dataclass
class UPPOutput:
    tokens: Float[Array, "B N d"] | None  # H^p, N = P * S (None in the no-UPP ablation)
    future_states: Float[Array, "B H P Ds"]  # D_s(P'_{t+1 .. t+H'}), zero on padded dims
    routing: Routing
    aux_loss: Float[Array, ""]  # balance loss of both MoE layers, summed (unweighted)


class UPPBlock(nnx.Module):
    """Pre-norm attention (cross to the VL memory if ``kv_dim`` is given, else self) + GEGLU."""

    def __init__(self, cfg: HexConfig, kv_dim: int | None, *, dtype, rngs: nnx.Rngs):
        u = cfg.upp
        self.cross, self.rate = kv_dim is not None, u.dropout
        self.norm1 = LayerNorm(u.width)
        self.attn = Attention(
            u.width,
            num_heads=u.num_heads,
            head_dim=u.head_dim,
            kv_dim=kv_dim,
            implementation=u.attention,
            dtype=dtype,
            rngs=rngs,
        )
        self.norm2 = LayerNorm(u.width)
        self.ff = GEGLU(u.width, u.mlp_dim, dtype=dtype, rngs=rngs)

    def __call__(self, x, memory, memory_mask, key):
        h = self.norm1(x)
        h = self.attn(h, memory, key_mask=memory_mask) if self.cross else self.attn(h)
        x = x + dropout(h, self.rate, sub_key(key, 0))
        return x + self.ff(self.norm2(x), sub_key(key, 1), self.rate)


class UPP(nnx.Module):
    def __init__(self, cfg: HexConfig, *, dtype=jnp.float32, remat: bool = False, rngs: nnx.Rngs):
        u, p, s = cfg.upp, cfg.num_parts, cfg.upp.time_slots
        self.cfg, self.dtype, self.remat = cfg, dtype, remat
        self.encoder = BankLinear(
            cfg.num_embodiments, cfg.state_dim, u.width, parts=p, dtype=dtype, rngs=rngs
        )
        self.decoder = BankLinear(
            cfg.num_embodiments, u.width, cfg.state_dim, parts=p, dtype=dtype, rngs=rngs
        )
        self.missing_part = param(rngs, (u.width,))
        self.future_queries = param(rngs, (p, s - 1, u.width))
        self.time_pos = param(rngs, (s, u.width))
        self.part_pos = param(rngs, (p, u.width))
        mixture = MorphologyMoE if cfg.use_moe else DenseFFN
        self.moe_in = mixture(u.width, u.moe, dtype=dtype, rngs=rngs)
        self.blocks = nnx.List(
            [
                UPPBlock(cfg, cfg.vlm.width if i % 2 == 0 else None, dtype=dtype, rngs=rngs)
                for i in range(u.depth)
            ]
        )
        self.moe_out = mixture(u.width, u.moe, dtype=dtype, rngs=rngs)

    def part_latents(
        self,
        state: Float[Array, "B P Ds"],
        state_mask: Bool[Array, "B P Ds"],
        part_present: Bool[Array, "B P"],
        embodiment_id: Int[Array, " B"],
    ) -> Float[Array, "B P d"]:
        """P_t: encoded present parts, the missing-part token elsewhere."""
        x = jnp.where(state_mask, state, 0.0)
        latents = self.encoder(x, embodiment_id)  # (B, P, d)
        missing = self.missing_part[...].astype(latents.dtype)
        return jnp.where(part_present[..., None], latents, missing)

    def __call__(
        self,
        state,
        state_mask,
        part_present,
        embodiment_id,
        memory: Float[Array, "B M D"],
        memory_mask: Bool[Array, "B M"],
        key: jax.Array | None = None,
    ) -> UPPOutput:
        b, p, s, d = state.shape[0], self.cfg.num_parts, self.cfg.upp.time_slots, self.cfg.upp.width
        current = self.part_latents(state, state_mask, part_present, embodiment_id)
        future = jnp.broadcast_to(self.future_queries[...].astype(current.dtype), (b, p, s - 1, d))
        grid = jnp.concatenate([current[:, :, None], future], axis=2)  # (B, P, S, d)
        grid = grid + self.time_pos[...][None, None] + self.part_pos[...][None, :, None]
        x = grid.astype(self.dtype).reshape(b, p * s, d)

        moe_in = self.moe_in(x)
        x = moe_in.y
        memory = memory.astype(self.dtype)
        for i, block in enumerate(self.blocks):
            x = call_module(block, x, memory, memory_mask, sub_key(key, i), remat=self.remat)
        moe_out = self.moe_out(x)
        tokens = moe_out.y  # (B, P*S, d)

        future_latents = tokens.reshape(b, p, s, d)[:, :, 1:]  # (B, P, H', d)
        decoded = self.decoder(future_latents, embodiment_id)  # (B, P, H', Ds)
        valid = state_mask & part_present[..., None]  # (B, P, Ds)
        decoded = jnp.where(valid[:, :, None], decoded.astype(jnp.float32), 0.0)
        routing = Routing(
            moe_in_expert=moe_in.expert.reshape(b, p, s),
            moe_in_weight=moe_in.weight.reshape(b, p, s),
            moe_out_expert=moe_out.expert.reshape(b, p, s),
            moe_out_weight=moe_out.weight.reshape(b, p, s),
        )
        return UPPOutput(
            tokens=tokens,
            future_states=decoded.transpose(0, 2, 1, 3),
            routing=routing,
            aux_loss=moe_in.aux_loss + moe_out.aux_loss,
        )


def no_upp_output(cfg: HexConfig, batch_size: int) -> UPPOutput:
    """What the no-UPP ablation reports in the UPP's place: no tokens, zero forecasts."""
    p, s = cfg.num_parts, cfg.upp.time_slots
    zeros = jnp.zeros((batch_size, p, s))
    return UPPOutput(
        tokens=None,
        future_states=jnp.zeros((batch_size, cfg.upp.predicted_steps, p, cfg.state_dim)),
        routing=Routing(
            moe_in_expert=zeros.astype(jnp.int32),
            moe_in_weight=zeros,
            moe_out_expert=zeros.astype(jnp.int32),
            moe_out_weight=zeros,
        ),
        aux_loss=jnp.zeros(()),
    )
