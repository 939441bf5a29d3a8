"""The DiT blocks' inference path as five fused GPU kernels per block (Pallas, Triton backend).

At batch 1 the action expert is bound by kernel launches and latency, not arithmetic: written
out by XLA, each block is some 28 kernels (13 matrix products, the norms, softmaxes and
element-wise fusions between them, and copies of the stacked layer weights), most of them
running for 1-3 us. ``action.kernel = "pallas"`` runs each block as five kernels instead
(``hexjax.vla.dit_kernels``): the cross-attentions, a program per branch and head (flash-style
over the precomputed memory keys and values, with that head's share of the branch's output
projection); the gate and the fused residual x + h_vl + g * h_p, a program per 64 columns; the
self-attention's LayerNorm and projections, a program per head of its queries, keys and values;
the self-attention, a program per head with its share of the output projection; the residual
and the FFN, over ``kernel_split`` programs that each run 1 / S of its hidden units and leave the
block's output as S partial sums, which the next block's first kernels (or the expert, after
the last block) add up. Each grid is (batch, row blocks of ``ROWS`` action tokens, those
programs). The DiT's width must be a power of two up to 256 (a row block's activations and the
gate's (w, 64) weight slices are whole operands). The layers are written out, each the same
kernels given the stacked weights, memories and AdaLN modulations whole and the layer's index
(read at run time): no copies of layer slices, and a handful of kernels to compile whatever the
depth.

The action chunk is padded to a multiple of ``KEYS`` (and ``ROWS``) tokens: padded rows are kept
at zero and masked out as keys; the memories are padded to a multiple of ``KEYS`` positions with
masked keys. Same math as ``DiTBlock.__call__`` without dropout, except where every VL memory
position of a row is masked (never in a policy call: the image tokens are always valid), which
XLA's attention averages over the valid length and this one over the padded one.

Measured (BENCHMARKS.md, H200, ``small``, bf16): the first version, which multiplied 64-wide
column chunks one tile at a time, cut the call's kernels from 1,239 to 395-427 but took 146 us
of GPU time a block against about 56 for XLA's, so the call took 6.5-9.7 ms against XLA's 3.0
(thirty-fifth session). The second, whole-width products in two or three kernels a block, did
not fit an H100: compiled for sm_90 on the CPU (``bench/kernel_resources.py``), its first kernel
needed 256 KB of shared memory (the limit is 227 KB). The third, four kernels a block, fit and
ran at parity with XLA's blocks, 60-71 us a block, 3.39 ms a call against XLA's 2.92 with 459
kernels against 1,239 (thirty-sixth session); its heads and self-attention-and-FFN kernels,
chains of about ten products, took 18-24 us each. This version splits those two (a program per
branch and head; the self-attention apart from the FFN); it fits and has not run on a GPU yet.
"xla" stays the default.

Forward only (no gradient): ``loss`` keeps XLA's path whatever the switch. On any backend other
than an NVIDIA GPU the kernels run in Pallas' interpreter (the CPU tests), the same numbers but
slowly. JAX marks its Triton backend deprecated in favour of Mosaic GPU; the pinned jax (0.11.2)
ships it, and ``tests/vla/test_fused_dit.py`` lowers the kernels for an H100 on the CPU, so a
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
    COLS,
    HIDDEN,
    KEYS,
    MASKED,
    ROWS,
    Dims,
    attn_kernel,
    ffn_kernel,
    gate_kernel,
    heads_kernel,
    qkv_kernel,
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


def h100_mesh() -> jax.sharding.AbstractMesh:
    """A one-device abstract mesh whose device is an H100: inside
    ``jax.sharding.use_abstract_mesh(h100_mesh())``, ``jit(f).trace(...).lower(
    lowering_platforms=("cuda",))`` lowers for that GPU on any machine, the fused kernels to
    Triton (the tests and ``bench/kernel_resources.py`` do, on the CPU)."""
    h100 = jax.sharding.AbstractDevice(
        device_kind="NVIDIA H100 80GB HBM3", num_cores=None, platform="cuda"
    )
    return jax.sharding.AbstractMesh((1,), ("x",), abstract_device=h100)


def _full(shape) -> pl.BlockSpec:
    """A whole array for every program."""
    return pl.BlockSpec(shape, lambda b, i, s: (0,) * len(shape))


def _rows(width: int) -> pl.BlockSpec:
    return pl.BlockSpec((None, ROWS, width), lambda b, i, s: (b, i, 0))


def _row_columns(width: int) -> pl.BlockSpec:
    """Column block j (the program's third grid index) of ``width`` columns at this program's
    row block: what a program writes of an array split by columns."""
    return pl.BlockSpec((None, ROWS, width), lambda b, i, j: (b, i, j))


def _stacked_rows(n: int, width: int) -> pl.BlockSpec:
    """All n entries of an (n, B, T, width) array (partial sums, heads' shares) at this
    program's row block."""
    return pl.BlockSpec((n, None, ROWS, width), lambda b, i, s: (0, b, i, 0))


def _one_row_entry(width: int) -> pl.BlockSpec:
    """Entry j (the program's third grid index) of an (n, B, T, width) array at its row block:
    what the program writes of the stacked partial sums or shares."""
    return pl.BlockSpec((None, None, ROWS, width), lambda b, i, j: (j, b, i, 0))


def _per_batch(shape, layers: int | None = None) -> pl.BlockSpec:
    """This program's batch element of a (B, *shape) array, or of a stacked (L, B, *shape) one
    (every layer's: the kernel picks its layer)."""
    if layers is None:
        return pl.BlockSpec((None, *shape), lambda b, i, s: (b,) + (0,) * len(shape))
    return pl.BlockSpec((layers, None, *shape), lambda b, i, s: (0, b) + (0,) * len(shape))


def split_count(mlp_dim: int, most: int) -> int:
    """The FFN kernel's programs per row block: the largest count up to ``most`` that divides
    the FFN's loop steps of ``HIDDEN`` units."""
    return max(n for n in range(1, most + 1) if (mlp_dim // HIDDEN) % n == 0)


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
    stages: int = 2,
) -> Float[Array, "S B Tp w"]:
    """Block ``layer`` of the stacked DiT ``blocks`` on the padded action tokens, given and
    returned as partial sums (the tokens are ``x.sum(0)``; P = 1 for the encoder's output, S =
    ``split_count`` from a block): the same as ``DiTBlock.__call__`` without dropout (see the
    module docstring), in five kernels (``hexjax.vla.dit_kernels``) of ``warps`` warps per
    program and ``stages`` of Triton's loop pipelining, the FFN's with up to ``split`` programs
    per row block. Every layer's call is the same kernels, given the stacked arrays and the
    layer's index."""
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
        mlp_dim=mlp, dtype=dtype, split=split_count(mlp, split), cols=min(COLS, w),
    )  # fmt: skip

    def weights(*params):  # stacked parameters, whole: (arrays, specs)
        arrays = [p if isinstance(p, jax.Array) else p[...] for p in params]
        return arrays, [_full(v.shape) for v in arrays]

    def join(*groups):
        return [v for g in groups for v in g[0]], [v for g in groups for v in g[1]]

    def call(kernel, name, programs, inputs, out_shape, out_specs):
        return pl.pallas_call(
            functools.partial(kernel, d=d),
            out_shape=out_shape,
            grid=(b, tp // ROWS, programs),
            in_specs=inputs[1],
            out_specs=out_specs,
            compiler_params=plt.CompilerParams(num_warps=warps, num_stages=stages),
            interpret=_interpret(),
            name=name,
        )(*inputs[0])

    index = ([jnp.full((1,), layer, jnp.int32)], [_full((1,))])
    scale, shift = mods  # (L, B, w)
    rows_in = join(  # the layer index, the row block and its AdaLN modulation
        index,
        ([x, scale, shift], [_stacked_rows(x.shape[0], w)] + [_per_batch((w,), n_layers)] * 2),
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
    shares = jax.ShapeDtypeStruct((branches * heads, b, tp, w), x.dtype)
    parts = call(
        heads_kernel, "dit_heads", branches * heads,
        join(rows_in, weights(blocks.q_cross.kernel, blocks.q_cross.bias, blocks.o_cross),
             memories, state),
        shares, _one_row_entry(w),
    )  # fmt: skip
    parts = ([parts], [_stacked_rows(branches * heads, w)])
    x1 = call(
        gate_kernel, "dit_gate", w // d.cols,
        join(rows_in, weights(blocks.o_cross_bias), parts, gates),
        jax.ShapeDtypeStruct((b, tp, w), x.dtype),
        _row_columns(d.cols),
    )  # fmt: skip
    projections = weights(
        blocks.norm_self.scale, blocks.norm_self.bias, a.qkv.kernel, a.q_bias, a.memory.v_bias
    )
    qkv = call(
        qkv_kernel, "dit_qkv", 3 * heads,
        join(index, ([x1], [_rows(w)]), projections),
        jax.ShapeDtypeStruct((b, tp, 3 * hd), x.dtype),
        _row_columns(dh),
    )  # fmt: skip
    attn = call(
        attn_kernel, "dit_attn", heads,
        join(index, ([qkv, qkv], [_rows(3 * hd), _per_batch((tp, 3 * hd))]), weights(a.o.kernel)),
        jax.ShapeDtypeStruct((heads, b, tp, w), x.dtype), _one_row_entry(w),
    )  # fmt: skip
    ffn = weights(
        a.o.bias, blocks.ff.fc1.kernel, blocks.ff.fc1.bias, blocks.ff.fc2.kernel,
        blocks.ff.fc2.bias,
    )  # fmt: skip
    activations = ([x1, attn], [_rows(w), _stacked_rows(heads, w)])
    return call(
        ffn_kernel, "dit_ffn", d.split, join(index, activations, ffn),
        jax.ShapeDtypeStruct((d.split, b, tp, w), x.dtype), _one_row_entry(w),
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
