"""The data contract between the HEX policy and the layers around it.

The dataset reader (``hexjax.data``) produces ``Batch``; the jitted rollout (``hexjax.rollout``)
produces ``Observation`` and consumes ``PolicyOutput``. Every array is batched; one batch may mix
embodiments (``embodiment_id`` picks each sample's encoder and decoder from stacked banks).

Shape letters (the legend of ``hexjax.embodiment.parts``, plus):
    B batch      P = 9 canonical parts (``CANONICAL_PARTS`` order)
    Ds = MAX_PART_STATE_DIM (32)   Da = MAX_PART_ACTION_DIM (16)   padded per-part widths
    T = action chunk (``config.action.chunk_len``, 100)
    H = future-state horizon (``config.upp.horizon``, 50)
    K = tau_v = ``config.history`` (2) past frames; K + 1 cache slots
    Hi = Wi = ``config.vlm.image_size`` (96 for tiny/small, 224 for paper); L = text tokens

Observation (one control step):
    image           (B, Hi, Wi, 3) uint8   head camera, RGB
    tokens          (B, L) int32           ``ByteTokenizer`` ids of the instruction
    token_mask      (B, L) bool            True on real tokens (padding is False)
    state           (B, P, Ds) float32     normalised proprioception, padded per part
    state_mask      (B, P, Ds) bool        True on the dims the embodiment has
    part_present    (B, P) bool            False -> the learned missing-part token replaces the part
    embodiment_id   (B,) int32             in [0, config.num_embodiments)
    action_dim_mask (B, P, Da) bool        True on the action dims the embodiment drives; the
                                           sampler keeps every other dim at zero

Batch (one training sample per row) adds, for the step of ``obs``:
    history_image   (B, K, Hi, Wi, 3) uint8  frames t-K .. t-1, oldest first
    history_valid   (B, K) bool              False before the episode start (slot masked out)
    actions         (B, T, P, Da) float32    normalised action chunk a_t .. a_{t+T-1}
    action_mask     (B, T, P, Da) bool       dim driven AND step inside the episode
    future_state    (B, H, P, Ds) float32    s_{t+1} .. s_{t+H} for L_s
    future_mask     (B, H, P, Ds) bool       dim present AND step inside the episode

PolicyOutput (from ``sample_actions``):
    actions         (B, T, P, Da) float32    zero outside ``action_dim_mask``
    future_states   (B, H', P, Ds) float32   UPP forecast, H' = ``config.upp.predicted_steps``
    routing         ``Routing``              top-1 expert and weight per (part, time slot)
    cache           ``HistoryCache``         pass it to the next call of the same episode
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Bool, Float, Int, UInt8


@struct.dataclass
class Observation:
    """What the policy sees at one control step (see the module docstring for shapes)."""

    image: UInt8[Array, "B Hi Wi 3"]
    tokens: Int[Array, "B L"]
    token_mask: Bool[Array, "B L"]
    state: Float[Array, "B P Ds"]
    state_mask: Bool[Array, "B P Ds"]
    part_present: Bool[Array, "B P"]
    embodiment_id: Int[Array, " B"]
    action_dim_mask: Bool[Array, "B P Da"]

    @property
    def batch_size(self) -> int:
        return self.state.shape[0]


@struct.dataclass
class Batch:
    """One training batch: an observation, its history frames and its supervision targets."""

    obs: Observation
    history_image: UInt8[Array, "B K Hi Wi 3"]
    history_valid: Bool[Array, "B K"]
    actions: Float[Array, "B T P Da"]
    action_mask: Bool[Array, "B T P Da"]
    future_state: Float[Array, "B H P Ds"]
    future_mask: Bool[Array, "B H P Ds"]


@struct.dataclass
class Routing:
    """Top-1 routing of the two UPP MoE layers, per part and time slot (S = H' + 1 slots)."""

    moe_in_expert: Int[Array, "B P S"]
    moe_in_weight: Float[Array, "B P S"]
    moe_out_expert: Int[Array, "B P S"]
    moe_out_weight: Float[Array, "B P S"]


@struct.dataclass
class HistoryCache:
    """FIFO of the last K + 1 query features Q'_{t-K} .. Q'_t (slot K is the newest).

    ``valid[b, k]`` is False for slots not yet filled in the episode; the VL memory masks those
    slots out of every attention, so what an invalid slot holds never changes the output.
    """

    queries: Float[Array, "B S Nq D"]
    valid: Bool[Array, "B S"]

    @classmethod
    def empty(
        cls, batch_size: int, slots: int, num_queries: int, width: int, dtype=jnp.float32
    ) -> HistoryCache:
        return cls(
            queries=jnp.zeros((batch_size, slots, num_queries, width), dtype),
            valid=jnp.zeros((batch_size, slots), bool),
        )

    def push(self, query: Float[Array, "B Nq D"]) -> HistoryCache:
        """Drop the oldest slot, append ``query`` as the newest (valid) one."""
        queries = jnp.concatenate(
            [self.queries[:, 1:], query[:, None].astype(self.queries.dtype)], axis=1
        )
        valid = jnp.concatenate([self.valid[:, 1:], jnp.ones_like(self.valid[:, :1])], axis=1)
        return HistoryCache(queries=queries, valid=valid)

    def reset(self, done: Bool[Array, " B"]) -> HistoryCache:
        """Invalidate every slot of the rows where ``done`` (a new episode starts there)."""
        return HistoryCache(queries=self.queries, valid=self.valid & ~done[:, None])


@struct.dataclass
class PolicyOutput:
    """What ``sample_actions`` returns (see the module docstring for shapes)."""

    actions: Float[Array, "B T P Da"]
    future_states: Float[Array, "B H P Ds"]
    routing: Routing
    cache: HistoryCache


def image_to_float(image: UInt8[Array, "*B Hi Wi 3"], dtype=jnp.float32) -> jax.Array:
    """uint8 RGB in [0, 255] -> floats in [-1, 1]."""
    return (image.astype(jnp.float32) / 127.5 - 1.0).astype(dtype)
