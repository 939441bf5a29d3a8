"""The HEX action expert (Sec. 3.4): a DiT that predicts the flow-matching velocity of an action
chunk under dual conditioning on the VL memory and the UPP tokens.

Each block (AdaLN on the diffusion time):
    x^ = AdaLN(x, t)
    h_vl = Attn_vl(x^, H_vl),  h_p = Attn_p(x^, H_p)          (two parallel cross-attentions)
    g = sigmoid(W_g [h_vl; h_p; x^])                            (``gate``, see below)
    x = x + h_vl + g * h_p                                      (additive, as paper eq. and code)
    x = x + SelfAttn(LN(x));  x = x + FFN(LN(x))

``config.action.gate``: "paper" (default) is a per-channel gate W_g: 3w -> w; "official" is the
release's scalar gate per token, W_g: 3w -> 1, multiplied by the ramp linspace(0, 1, T) over the
chunk (so the first action step ignores the state branch).

Actions enter and leave through per-embodiment banks (GR00T's 3-layer encoder with the time
features concatenated; a 2-layer ReLU decoder of width ``output_dim``) over the flattened,
padded (P * Da) action vector.

The memories do not change while one chunk is denoised, so their keys and values
(``ActionExpert.memory_kv``, one ``BlockMemory`` per block) can be projected once per observation
and passed to every flow step as ``kv``; given the raw memories instead, each block projects them
itself. Likewise everything that depends on the flow time alone (``ActionExpert.time_conditioning``:
the time embedding, the time features of the encoder, every block's AdaLN modulation and the
output's) can be computed for all the Euler steps at once, before the loop, and passed to each
step as ``time``. Both ways run the same ops on the same numbers.

With ``config.action.joint_cross_attention`` the two memories' keys and values are also joined
(``JointMemory``), and a block's two cross-attentions run as one masked attention: half the
attention products per block and flow step, for logits twice as wide (each branch's queries meet
both memories' keys, the other branch's masked out). Same numbers again.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx, struct
from jaxtyping import Array, Bool, Float, Int

from hexjax.vla.config import HexConfig
from hexjax.vla.fused_dit import FusedMemory, fused_block, fused_memory, padded_len
from hexjax.vla.layers import (
    Attention,
    BankLinear,
    GeluMLP,
    LayerNorm,
    MemoryKV,
    MemoryProjection,
    attend,
    dropout,
    key_mask_4d,
    linear,
    map_blocks,
    param,
    scan_blocks,
    sinusoidal,
    stack_blocks,
    sub_key,
)

_TIME_FEATURES = 256


@struct.dataclass
class BlockMemory:
    """A DiT block's projected memories: keys and values of the VL memory and (None in the
    no-UPP ablation) of the UPP tokens. Stacked over blocks, every leaf has a leading axis L."""

    vl: MemoryKV
    state: MemoryKV | None


@struct.dataclass
class JointMemory:
    """A block's two memories as the context of one attention (``joint_cross_attention``): the
    VL memory's keys and values (M positions) and the UPP tokens' (N) concatenated, and ``mask``
    (B, 2 H, 1, M + N): query head 2 h (the VL branch) sees the VL memory's valid positions, query
    head 2 h + 1 (the state branch) the UPP tokens, and key head h serves both (grouped-query
    attention's layout, groups of 2). The same numbers as the two attentions, provided a row of
    the VL mask keeps at least one position (an attention with every key masked averages all of
    its context's values, and the joint context is larger)."""

    kv: MemoryKV
    mask: Bool[Array, "B N 1 S"]


def join_memories(memory: BlockMemory, vl_mask: Bool[Array, "B M"] | None) -> JointMemory:
    """``memory`` (with both branches) as a ``JointMemory``."""
    vl, state = memory.vl, memory.state
    b, m, heads, _ = vl.k.shape
    n = state.k.shape[1]
    kv = MemoryKV(k=jnp.concatenate([vl.k, state.k], 1), v=jnp.concatenate([vl.v, state.v], 1))
    sees_vl = jnp.ones((b, m), bool) if vl_mask is None else vl_mask.astype(bool)
    branches = jnp.stack(
        [
            jnp.concatenate([sees_vl, jnp.zeros((b, n), bool)], 1),
            jnp.concatenate([jnp.zeros((b, m), bool), jnp.ones((b, n), bool)], 1),
        ],
        axis=1,
    )  # (B, 2, S)
    mask = jnp.broadcast_to(branches[:, None, :, None], (b, heads, 2, 1, m + n))
    return JointMemory(kv=kv, mask=mask.reshape(b, 2 * heads, 1, m + n))


@struct.dataclass
class TimeConditioning:
    """What a flow step takes from its flow time alone (``ActionExpert.time_conditioning``)."""

    temb: Float[Array, "B w"]  # time embedding
    tau: Float[Array, "B w"]  # time features concatenated to the action encoder's input
    mods: tuple[jax.Array, jax.Array]  # every block's AdaLN (scale, shift), (L, B, w) each
    out: tuple[jax.Array, jax.Array]  # the output AdaLN's (shift, scale), (B, w) each


class DiTBlock(nnx.Module):
    """The two cross-attentions share their input x^, so their queries are one product
    (``q_cross``: w -> n H Dh, n = 2, or 1 without the UPP) and their output projections one
    batched product (``o_cross``: n stacked (H Dh, w) matrices); each memory has its own keys and
    values (``kv_vl``, ``kv_state``). Same math as two separate attention modules."""

    def __init__(self, cfg: HexConfig, *, dtype, rngs: nnx.Rngs):
        a, w = cfg.action, cfg.action.width
        self.rate, self.ramp = a.dropout, a.gate == "official"
        self.implementation = a.attention
        self.heads, self.head_dim = a.num_heads, a.head_dim
        n, hd = (2 if cfg.use_upp else 1), a.num_heads * a.head_dim
        self.ada = linear(w, 2 * w, dtype=dtype, rngs=rngs)
        self.norm_attn = LayerNorm(w, affine=False)
        self.q_cross = linear(w, n * hd, dtype=dtype, rngs=rngs)
        memory = dict(bias=True, dtype=dtype, rngs=rngs)
        self.kv_vl = MemoryProjection(cfg.vlm.width, a.num_heads, a.head_dim, **memory)
        # the no-UPP ablation has no state branch: x = x + h_vl
        self.kv_state = (
            MemoryProjection(cfg.upp.width, a.num_heads, a.head_dim, **memory)
            if cfg.use_upp
            else None
        )
        self.o_cross = param(rngs, (n, hd, w), std=None)
        self.o_cross_bias = nnx.Param(jnp.zeros((n, w)))
        self.gate = (
            linear(3 * w, 1 if self.ramp else w, dtype=dtype, rngs=rngs) if cfg.use_upp else None
        )
        self.norm_self = LayerNorm(w)
        self.self_attn = Attention(
            w, num_heads=a.num_heads, head_dim=a.head_dim, qkv_bias=True,
            implementation=a.attention, dtype=dtype, rngs=rngs,
        )  # fmt: skip
        self.norm_ff = LayerNorm(w, affine=False)
        self.ff = GeluMLP(w, a.mlp_dim, dtype=dtype, rngs=rngs)

    def cross_attend(
        self,
        xn: Float[Array, "B T w"],
        kv: BlockMemory | JointMemory,
        vl_mask: Bool[Array, "B M"],
    ) -> list[jax.Array]:
        """[h_vl] or [h_vl, h_p]: both cross-attentions of x^, (B, T, w) each."""
        b, t, _ = xn.shape
        q = self.q_cross(xn).reshape(b, t, -1, self.heads, self.head_dim)  # (B, T, n, H, Dh)
        if isinstance(kv, JointMemory):  # query head 2 h + branch, key head h
            q = q.transpose(0, 1, 3, 2, 4).reshape(b, t, 2 * self.heads, self.head_dim)
            out = attend(q, kv.kv, kv.mask, self.implementation)
            out = out.reshape(b, t, self.heads, 2, self.head_dim).transpose(3, 0, 1, 2, 4)
            outs = out.reshape(2, b, t, self.heads * self.head_dim)  # (n, B, T, H Dh)
        else:
            outs = [attend(q[:, :, 0], kv.vl, key_mask_4d(vl_mask), self.implementation)]
            if kv.state is not None:
                outs.append(attend(q[:, :, 1], kv.state, None, self.implementation))
            outs = jnp.stack(outs)
        w = self.o_cross[...].astype(xn.dtype)
        h = jnp.einsum("nbtd,ndw->nbtw", outs, w)
        h = h + self.o_cross_bias[...].astype(xn.dtype)[:, None, None]
        return list(h)

    def fuse(
        self, h_vl: Float[Array, "B T w"], h_p: Float[Array, "B T w"], xn: Float[Array, "B T w"]
    ) -> tuple[jax.Array, jax.Array]:
        """F = h_vl + g * h_p and the gate g ((B, T, w) paper, (B, T, 1) official)."""
        g = jax.nn.sigmoid(self.gate(jnp.concatenate([h_vl, h_p, xn], axis=-1)))
        if self.ramp:  # (B, T, 1) * (1, T, 1)
            g = g * jnp.linspace(0.0, 1.0, xn.shape[1], dtype=g.dtype)[None, :, None]
        return h_vl + g * h_p, g

    def memory_kv(
        self,
        vl: Float[Array, "B M D"],
        state: Float[Array, "B N d"] | None,
        vl_mask: Bool[Array, "B M"] | None = None,
        *,
        joint: bool = False,
    ) -> BlockMemory | JointMemory:
        """The keys and values this block's cross-attentions take from the memories; ``joint``
        joins them (with ``vl_mask``) for one attention, where the block has both branches."""
        memory = BlockMemory(
            vl=self.kv_vl(vl), state=None if self.kv_state is None else self.kv_state(state)
        )
        return join_memories(memory, vl_mask) if joint and memory.state is not None else memory

    def modulation(self, temb: Float[Array, "B w"]) -> tuple[jax.Array, jax.Array]:
        """AdaLN's (scale, shift) of the flow time, (B, w) each."""
        scale, shift = jnp.split(self.ada(jax.nn.silu(temb)), 2, axis=-1)
        return scale, shift

    def __call__(
        self,
        x,
        temb,
        vl,
        vl_mask,
        state,
        key,
        *,
        kv: BlockMemory | JointMemory | None = None,
        mod: tuple[jax.Array, jax.Array] | None = None,
    ):
        """One block on the action tokens x (B, T, w); ``kv`` (from ``memory_kv``) stands for
        the raw memories ``vl`` and ``state``, which may then be None, and ``mod`` (from
        ``modulation``) for ``temb``."""
        if kv is None:
            kv = self.memory_kv(vl, state)
        scale, shift = self.modulation(temb) if mod is None else mod
        xn = self.norm_attn(x) * (1 + scale[:, None]) + shift[:, None]
        h = self.cross_attend(xn, kv, vl_mask)
        h_vl = dropout(h[0], self.rate, sub_key(key, 0))
        if self.kv_state is None:
            x = x + h_vl
        else:
            h_p = dropout(h[1], self.rate, sub_key(key, 1))
            x = x + self.fuse(h_vl, h_p, xn)[0]
        x = x + dropout(self.self_attn(self.norm_self(x)), self.rate, sub_key(key, 2))
        return x + self.ff(self.norm_ff(x), sub_key(key, 3), self.rate)


class ActionExpert(nnx.Module):
    def __init__(self, cfg: HexConfig, *, dtype=jnp.float32, remat: bool = False, rngs: nnx.Rngs):
        a, w, e = cfg.action, cfg.action.width, cfg.num_embodiments
        flat = cfg.num_parts * cfg.action_dim
        self.cfg, self.dtype, self.remat = cfg, dtype, remat
        bank = dict(dtype=dtype, rngs=rngs)
        self.enc1 = BankLinear(e, flat, w, **bank)
        self.enc2 = BankLinear(e, 2 * w, w, **bank)
        self.enc3 = BankLinear(e, w, w, **bank)
        self.pos_embed = param(rngs, (a.chunk_len, w))
        self.time_in = linear(_TIME_FEATURES, w, dtype=dtype, rngs=rngs)
        self.time_out = linear(w, w, dtype=dtype, rngs=rngs)
        self.blocks = stack_blocks(lambda r: DiTBlock(cfg, dtype=dtype, rngs=r), a.num_blocks, rngs)
        self.out_ada = linear(w, 2 * w, dtype=dtype, rngs=rngs)
        self.norm_out = LayerNorm(w, affine=False, eps=1e-6)
        self.proj_out = linear(w, a.output_dim, dtype=dtype, rngs=rngs)
        self.dec1 = BankLinear(e, a.output_dim, a.output_dim, **bank)
        self.dec2 = BankLinear(e, a.output_dim, flat, **bank)

    def time_step(self, lam: Float[Array, " B"]) -> jax.Array:
        """Diffusion time as the release feeds it: the bucket index floor(lambda * buckets)."""
        return jnp.floor(lam * self.cfg.action.time_buckets)

    def memory_kv(
        self,
        vl: Float[Array, "B M D"],
        state: Float[Array, "B N d"] | None,
        vl_mask: Bool[Array, "B M"] | None = None,
    ) -> BlockMemory | JointMemory | FusedMemory:
        """Every block's keys and values of the memories (leaves (L, B, S, heads, head_dim)):
        computed once per observation, they serve all the flow steps of ``sample_actions``.
        Joined (``JointMemory``, which needs ``vl_mask``) under the config's
        ``joint_cross_attention``; laid out for the fused kernels (``FusedMemory``) under
        ``kernel = "pallas"``."""
        vl = vl.astype(self.dtype)
        state = None if state is None else state.astype(self.dtype)
        joint = self.cfg.action.joint_cross_attention
        memory = map_blocks(
            self.blocks, lambda block: block.memory_kv(vl, state, vl_mask, joint=joint)
        )
        if self.cfg.action.kernel != "pallas":
            return memory
        state_kv = memory.state
        return fused_memory(
            memory.vl.k, memory.vl.v, vl_mask,
            None if state_kv is None else state_kv.k, None if state_kv is None else state_kv.v,
        )  # fmt: skip

    def time_conditioning(self, lam: Float[Array, " B"]) -> TimeConditioning:
        """Everything a flow step computes from lambda alone. Every block's AdaLN modulation is
        one batched product for all of them instead of one per block; ``sample_actions`` goes
        further and computes this once for all its Euler steps."""
        step = self.time_step(lam)  # (B,)
        temb = self.time_out(
            jax.nn.silu(self.time_in(sinusoidal(step, _TIME_FEATURES).astype(self.dtype)))
        )  # (B, w)
        mods = map_blocks(self.blocks, lambda block: block.modulation(temb))
        shift, scale = jnp.split(self.out_ada(jax.nn.silu(temb)), 2, axis=-1)
        tau = sinusoidal(step, self.cfg.action.width)
        return TimeConditioning(temb=temb, tau=tau, mods=mods, out=(shift, scale))

    def __call__(
        self,
        x_t: Float[Array, "B T A"],
        lam: Float[Array, " B"],
        embodiment_id: Int[Array, " B"],
        vl: Float[Array, "B M D"] | None,
        vl_mask: Bool[Array, "B M"],
        state: Float[Array, "B N d"] | None,
        key: jax.Array | None = None,
        *,
        kv: BlockMemory | JointMemory | FusedMemory | None = None,
        time: TimeConditioning | None = None,
    ) -> Float[Array, "B T A"]:
        """Velocity prediction v(x_t, lambda) for the flattened, padded action chunk.

        ``kv = memory_kv(vl, state, vl_mask)`` replaces the raw memories (then pass None for them);
        without it each block projects ``vl`` and ``state`` inline (the training path).
        ``time = time_conditioning(lam)`` precomputed replaces lambda's own computation.
        A ``FusedMemory`` (``kernel = "pallas"``) runs the blocks as fused kernels, written
        out; they have no dropout, so ``key`` must then be None.
        """
        w, t_len = self.cfg.action.width, x_t.shape[1]
        time = self.time_conditioning(lam) if time is None else time
        tau = jnp.broadcast_to(time.tau[:, None], (x_t.shape[0], t_len, w))
        h = self.enc1(x_t, embodiment_id)  # (B, T, w)
        h = jax.nn.swish(self.enc2(jnp.concatenate([h, tau.astype(h.dtype)], -1), embodiment_id))
        h = self.enc3(h, embodiment_id) + self.pos_embed[...][:t_len].astype(self.dtype)
        vl = None if vl is None else vl.astype(self.dtype)
        state = None if state is None else state.astype(self.dtype)

        def body(block, x, k, per_block):  # this block's slices of ``kv`` and ``mods``
            block_kv, mod = per_block
            return block(x, time.temb, vl, vl_mask, state, k, kv=block_kv, mod=mod)

        a, n = self.cfg.action, self.cfg.action.num_blocks
        if isinstance(kv, FusedMemory):
            if key is not None:
                raise ValueError("the fused DiT blocks are inference only: pass key=None")
            h = jnp.pad(h, ((0, 0), (0, padded_len(t_len) - t_len), (0, 0)))[None]
            for layer in range(n):  # h: partial sums, (splits, B, padded T, w)
                h = fused_block(
                    self.blocks, layer, h, kv, time.mods, t_len=t_len, gate=a.gate,
                    dtype=self.dtype, warps=a.kernel_warps, split=a.kernel_split,
                    stages=a.kernel_stages,
                )  # fmt: skip
            h = h.astype(jnp.float32).sum(0)[:, :t_len].astype(self.dtype)
        else:
            h = scan_blocks(
                self.blocks, body, h, n, key, remat=self.remat, per_layer=(kv, time.mods),
                unroll=self.cfg.action.unroll_layers,
            )  # fmt: skip
        shift, scale = time.out
        h = self.norm_out(h) * (1 + scale[:, None]) + shift[:, None]
        h = self.proj_out(h)  # (B, T, output_dim)
        v = self.dec2(jax.nn.relu(self.dec1(h, embodiment_id)), embodiment_id)
        return v.astype(jnp.float32)
