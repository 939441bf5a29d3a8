"""The DiT blocks' inference path as two fused GPU kernels per block (Pallas, Triton backend).

At batch 1 the action expert is bound by kernel launches, not arithmetic: written out by XLA,
each block is some 28 kernels (13 matrix products, the norms, softmaxes and element-wise fusions
between them, and copies of the stacked layer weights), most of them running for 1-3 us.
``action.kernel = "pallas"`` runs each block as two kernels instead:

* ``cross``: AdaLN, both cross-attentions (flash-style over the precomputed memory keys and
  values), their output projections, the gate and the fused residual x + h_vl + g * h_p, then
  the self-attention's LayerNorm and its query, key and value projections;
* ``self``: the self-attention over all the chunk's tokens, its output projection and residual,
  the FFN's norm, both of its products and its residual.

With ``action.kernel_cross_apart`` the first kernel is two: ``heads`` (a program per head runs
that head of both cross-attentions and its share of their output projections) and ``gate``
(the rest of ``cross``).

Each kernel's grid is (batch, row blocks of ``ROWS`` action tokens, S split programs;
``ActionConfig.kernel_split``). The split programs of a row block share the heaviest work: each
projects 1 / S of the self-attention's heads (first kernel) and runs 1 / S of the FFN's hidden
units (second kernel), repeating the rest; the second kernel leaves the block's output as S
partial sums, which the next block's first kernel (or the expert, after the last block) adds
up. A program holds its row block whole and multiplies it by whole weight slices
(``hexjax.vla.dit_kernels``), so the DiT's width must be a power of two up to 256 (the gate's
(w, w) weight is one product's operand). The layers
are written out, each the same two kernels given the stacked weights, memories and AdaLN
modulations whole and the layer's index (read at run time): no copies of layer slices, and two
kernels to compile whatever the depth.

The action chunk is padded to a multiple of ``KEYS`` (and ``ROWS``) tokens: padded rows are kept
at zero and masked out as keys; the memories are padded to a multiple of ``KEYS`` positions with
masked keys. Same math as ``DiTBlock.__call__`` without dropout, except where every VL memory
position of a row is masked (never in a policy call: the image tokens are always valid), which
XLA's attention averages over the valid length and this one over the padded one.

Measured (BENCHMARKS.md, thirty-fifth session, H200, ``small``, bf16), the first version, which
multiplied 64-wide column chunks one tile at a time: the kernels compiled and cut the call's
kernels from 1,239 to 395-427, but were slow, 146 us of GPU time a block at best against about
56 for XLA's, so the call took 6.5-9.7 ms against XLA's 3.0, each tile product waiting on its
own loads. This version makes a few whole-width products instead and lets Triton pipeline its
loops (``ActionConfig.kernel_stages``); it has not run on a GPU yet. "xla" stays the default.

Forward only (no gradient): ``loss`` keeps XLA's path whatever the switch. On any backend other
than an NVIDIA GPU the kernels run in Pallas' interpreter (the CPU tests), the same numbers but
slowly. JAX marks its Triton backend deprecated in favour of Mosaic GPU; the pinned jax (0.11.2)
ships it, and ``tests/vla/test_fused_dit.py`` lowers both kernels for an H100 on the CPU, so a
jax upgrade that drops it fails there first.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt
from jaxtyping import Array, Bool, Float

from hexjax.vla.dit_kernels import (
    HIDDEN,
    KEYS,
    MASKED,
    ROWS,
    Dims,
    cross_kernel,
    gate_kernel,
    heads_kernel,
    self_kernel,
)


@struct.dataclass
class FusedMemory:
    """Every block's memories as the fused kernels read them, leaves stacked over the L blocks:
    keys and values with heads merged and positions padded to a multiple of ``KEYS``
    (L, B, S, H Dh), the VL memory's key bias (0 valid, -1e30 masked or padding; B, S_vl) and the
    UPP tokens' true count (padding is masked in the kernel)."""

    vl_k: Float[Array, "L B M HD"]
    vl_v: Float[Array, "L B M HD"]
    vl_bias: Float[Array, "B M"]
    state_k: Float[Array, "L B N HD"] | None
    state_v: Float[Array, "L B N HD"] | None
    state_len: int = struct.field(pytree_node=False, default=0)


def _pad_to(x: jax.Array, axis: int, multiple: int) -> jax.Array:
    pad = -x.shape[axis] % multiple
    if pad == 0:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, pad)
    return jnp.pad(x, widths)


def fused_memory(
    vl_k: jax.Array,
    vl_v: jax.Array,
    vl_mask: Bool[Array, "B M"] | None,
    state_k: jax.Array | None,
    state_v: jax.Array | None,
) -> FusedMemory:
    """Stacked per-block keys and values (L, B, S, H, Dh), as ``DiTBlock.memory_kv`` gives them,
    in the fused kernels' layout."""

    def flat(x):
        return None if x is None else _pad_to(x.reshape(*x.shape[:3], -1), 2, KEYS)

    b, m = vl_k.shape[1:3]
    valid = jnp.ones((b, m), bool) if vl_mask is None else vl_mask.astype(bool)
    bias = _pad_to(jnp.where(valid, 0.0, MASKED).astype(jnp.float32), 1, KEYS)
    bias = jnp.where(jnp.arange(bias.shape[1]) < m, bias, MASKED)
    return FusedMemory(
        vl_k=flat(vl_k),
        vl_v=flat(vl_v),
        vl_bias=bias,
        state_k=flat(state_k),
        state_v=flat(state_v),
        state_len=0 if state_k is None else state_k.shape[2],
    )


def padded_len(t: int) -> int:
    """The action chunk's length inside the fused blocks."""
    step = max(ROWS, KEYS)
    return -(-t // step) * step


# ----- the block -----------------------------------------------------------------------------


def _interpret() -> bool:
    """Pallas' interpreter unless the program is for an NVIDIA GPU: the default device's, or an
    abstract mesh's device (``jax.sharding.use_abstract_mesh``, to lower for a GPU elsewhere)."""
    target = jax.sharding.get_abstract_mesh().abstract_device
    platform = target.platform if target is not None else jax.default_backend()
    return platform not in ("gpu", "cuda")


def _full(shape) -> pl.BlockSpec:
    """A whole array for every program."""
    return pl.BlockSpec(shape, lambda b, i, s: (0,) * len(shape))


def _rows(width: int) -> pl.BlockSpec:
    return pl.BlockSpec((None, ROWS, width), lambda b, i, s: (b, i, 0))


def _per_batch(shape, layers: int | None = None) -> pl.BlockSpec:
    """This program's batch element of a (B, *shape) array, or of a stacked (L, B, *shape) one
    (every layer's: the kernel picks its layer)."""
    if layers is None:
        return pl.BlockSpec((None, *shape), lambda b, i, s: (b,) + (0,) * len(shape))
    return pl.BlockSpec((layers, None, *shape), lambda b, i, s: (0, b) + (0,) * len(shape))


def split_count(heads: int, mlp_dim: int, most: int) -> int:
    """Programs per row block: the largest count up to ``most`` that divides the heads and the
    FFN's loop steps of ``HIDDEN`` units."""
    return max(n for n in range(1, most + 1) if heads % n == 0 and (mlp_dim // HIDDEN) % n == 0)


def fused_block(
    blocks,
    layer: int,
    x: Float[Array, "P B Tp w"],
    memory: FusedMemory,
    mods: tuple[jax.Array, jax.Array],
    *,
    t_len: int,
    gate: str,
    dtype,
    warps: int = 4,
    split: int = 4,
    cross_apart: bool = False,
    stages: int = 2,
) -> Float[Array, "S B Tp w"]:
    """Block ``layer`` of the stacked DiT ``blocks`` on the padded action tokens, given and
    returned as partial sums (the tokens are ``x.sum(0)``; P = 1 for the encoder's output, S =
    ``split_count`` from a block): the same as ``DiTBlock.__call__`` without dropout (see the
    module docstring), in two kernels of ``warps`` warps per program, ``stages`` of Triton's
    loop pipelining and up to ``split`` programs per row block, or in three with
    ``cross_apart`` (the cross-attentions in a kernel of their own, a program per head). Every
    layer's call is the same kernels, given the stacked arrays and the layer's index."""
    _, b, tp, w = x.shape
    a = blocks.self_attn
    heads, dh = a.num_heads, a.head_dim
    hd = heads * dh
    branches = 1 if memory.state_k is None else 2
    n_layers, mlp = blocks.ff.fc1.kernel.shape[0], blocks.ff.fc1.kernel.shape[-1]
    d = Dims(
        width=w, heads=heads, head_dim=dh, t_len=t_len, branches=branches, gate=gate,
        state_len=memory.state_len, vl_keys=memory.vl_k.shape[2],
        state_keys=0 if memory.state_k is None else memory.state_k.shape[2],
        mlp_dim=mlp, dtype=dtype, split=split_count(heads, mlp, split),
    )  # fmt: skip

    def weights(*params):  # stacked parameters, whole: (arrays, specs)
        arrays = [p if isinstance(p, jax.Array) else p[...] for p in params]
        return arrays, [_full(v.shape) for v in arrays]

    def join(*groups):
        return [v for g in groups for v in g[0]], [v for g in groups for v in g[1]]

    def call(kernel, name, grid, inputs, out_shape, out_specs):
        return pl.pallas_call(
            functools.partial(kernel, d=d),
            out_shape=out_shape,
            grid=grid,
            in_specs=inputs[1],
            out_specs=out_specs,
            compiler_params=plt.CompilerParams(num_warps=warps, num_stages=stages),
            interpret=_interpret(),
            name=name,
        )(*inputs[0])

    index = jnp.full((1,), layer, jnp.int32)
    scale, shift = mods  # (L, B, w)
    partials = pl.BlockSpec((x.shape[0], None, ROWS, w), lambda b, i, s: (0, b, i, 0))
    rows_in = (  # the layer index, the row block and its AdaLN modulation
        [index, x, scale, shift],
        [_full((1,)), partials, _per_batch((w,), n_layers), _per_batch((w,), n_layers)],
    )
    memories = (
        [memory.vl_k, memory.vl_v, memory.vl_bias],
        [_per_batch((d.vl_keys, hd), n_layers)] * 2 + [_per_batch((d.vl_keys,))],
    )
    gates, state = ([], []), ([], [])
    if branches == 2:
        wg = blocks.gate.kernel[...]  # (L, 3w, gw)
        gates = weights(wg[..., 0] if gate == "official" else wg, blocks.gate.bias)
        state = (
            [memory.state_k, memory.state_v],
            [_per_batch((d.state_keys, hd), n_layers)] * 2,
        )
    projections = weights(
        blocks.norm_self.scale, blocks.norm_self.bias, a.qkv.kernel, a.q_bias, a.memory.v_bias
    )
    grid = (b, tp // ROWS, d.split)
    qkv_shapes = [jax.ShapeDtypeStruct((b, tp, n), x.dtype) for n in (w, hd, hd, hd)]
    qkv_specs = [_rows(w), _rows(hd), _rows(hd), _rows(hd)]
    q_cross = weights(blocks.q_cross.kernel, blocks.q_cross.bias, blocks.o_cross)
    if cross_apart:
        part = jax.ShapeDtypeStruct((heads, b, tp, w), x.dtype)
        part_out = pl.BlockSpec((None, None, ROWS, w), lambda b, i, h: (h, b, i, 0))
        parts = call(
            heads_kernel, "dit_heads", (b, tp // ROWS, heads),
            join(rows_in, q_cross, memories, state), [part] * branches, [part_out] * branches,
        )  # fmt: skip
        part_in = pl.BlockSpec((heads, None, ROWS, w), lambda b, i, s: (0, b, i, 0))
        parts = (list(parts), [part_in] * branches)
        x1, q, k, v = call(
            gate_kernel, "dit_gate", grid,
            join(rows_in, weights(blocks.o_cross_bias), parts, gates, projections),
            qkv_shapes, qkv_specs,
        )  # fmt: skip
    else:
        x1, q, k, v = call(
            cross_kernel, "dit_cross", grid,
            join(rows_in, q_cross, weights(blocks.o_cross_bias), memories, gates, state,
                 projections),
            qkv_shapes, qkv_specs,
        )  # fmt: skip
    ffn = weights(
        a.o.kernel, a.o.bias,
        blocks.ff.fc1.kernel, blocks.ff.fc1.bias, blocks.ff.fc2.kernel, blocks.ff.fc2.bias,
    )  # fmt: skip
    activations = (
        [index, x1, q, k, v],
        [_full((1,)), _rows(w), _rows(hd), _per_batch((tp, hd)), _per_batch((tp, hd))],
    )
    return call(
        self_kernel, "dit_self", grid, join(activations, ffn),
        jax.ShapeDtypeStruct((d.split, b, tp, w), x.dtype),
        pl.BlockSpec((None, None, ROWS, w), lambda b, i, s: (s, b, i, 0)),
    )  # fmt: skip


def check_sizes(width: int, head_dim: int, mlp_dim: int) -> str | None:
    """Why the fused kernels cannot run a DiT of these sizes, or None if they can."""
    if width & (width - 1) or not 16 <= width <= 256:
        return f"action.width ({width}) must be a power of two from 16 to 256"
    if mlp_dim % HIDDEN:
        return f"action.mlp_dim ({mlp_dim}) must be a multiple of {HIDDEN}"
    if head_dim < 16 or head_dim & (head_dim - 1):
        return f"action.head_dim ({head_dim}) must be a power of two >= 16"
    return None
