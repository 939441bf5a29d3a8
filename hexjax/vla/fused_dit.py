"""The DiT blocks' inference path as two fused GPU kernels per block (Pallas, Triton backend).

At batch 1 the action expert is bound by kernel launches, not arithmetic: written out by XLA,
each block is some 35 kernels (13 matrix products, the norms, softmaxes and element-wise fusions
between them, and copies of the stacked layer weights), most of them running for 1-3 us.
``action.kernel = "pallas"`` runs each block as two kernels instead:

* ``cross``: AdaLN, both cross-attentions (flash-style over the precomputed memory keys and
  values), their output projections, the gate and the fused residual x + h_vl + g * h_p, then
  the self-attention's LayerNorm and its query, key and value projections;
* ``self``: the self-attention over all the chunk's tokens, its output projection and residual,
  the FFN's norm, both of its products and its residual.

Each kernel's grid is (batch, row blocks of ``ROWS`` action tokens, ``SPLIT`` programs). At batch
1 a program's time goes mostly to reading weights, so the split programs of a row block share
the heaviest: each projects 1 / SPLIT of the self-attention's heads (first kernel) and runs
1 / SPLIT of the FFN's hidden units (second kernel), repeating the rest; the second kernel
leaves the block's output as SPLIT partial sums, which the next block's first kernel (or the
expert, after the last block) adds up. An activation row block is
held as a list of column chunks of ``CHUNK`` channels (Triton slices refs, not values), so every
product is a sum of (ROWS, CHUNK) x (CHUNK, CHUNK) tiles with float32 accumulation; matrix inputs
are cast to the compute dtype, norms and softmax run in float32, as in the XLA path. The layers
are written out, each the same two kernels given the stacked weights, memories and AdaLN
modulations whole and the layer's index (read at run time): no copies of layer slices, and two
kernels to compile whatever the depth.

The action chunk is padded to a multiple of ``KEYS`` (and ``ROWS``) tokens: padded rows are kept
at zero and masked out as keys; the memories are padded to a multiple of ``KEYS`` positions with
masked keys. Same math as ``DiTBlock.__call__`` without dropout, except where every VL memory
position of a row is masked (never in a policy call: the image tokens are always valid), which
XLA's attention averages over the valid length and this one over the padded one.

Forward only (no gradient): ``loss`` keeps XLA's path whatever the switch. On any backend other
than an NVIDIA GPU the kernels run in Pallas' interpreter (the CPU tests), the same numbers but
slowly. JAX marks its Triton backend deprecated in favour of Mosaic GPU; the pinned jax (0.11.2)
ships it, and ``tests/vla/test_fused_dit.py`` lowers both kernels for an H100 on the CPU, so a
jax upgrade that drops it fails there first.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from flax import struct
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt
from jaxtyping import Array, Bool, Float

ROWS = 16  # action tokens per program (a Triton matrix product needs >= 16 rows)
CHUNK = 64  # channels per column chunk of an activation
KEYS = 64  # keys per step of the online softmax
WARPS = 4  # warps per program (bench/bench_vla.py --fused-warps tries others)
# Programs per row block (at most; the largest count that divides the heads and the FFN's
# chunks): each computes 1 / SPLIT of the self-attention's projections and of the FFN, and
# repeats the rest, so that each reads less of the block's weights (bench: --fused-split).
SPLIT = 4
_NEG = -1e30  # logit of a masked key (finite: a fully masked chunk stays free of NaN)
_GELU = math.sqrt(2.0 / math.pi)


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
    bias = _pad_to(jnp.where(valid, 0.0, _NEG).astype(jnp.float32), 1, KEYS)
    bias = jnp.where(jnp.arange(bias.shape[1]) < m, bias, _NEG)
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


# ----- shared pieces of the kernels --------------------------------------------------------------


def _mm(a: jax.Array, b: jax.Array, dtype) -> jax.Array:
    """a @ b in ``dtype`` with float32 accumulation (float32 inputs at full precision)."""
    precision = jax.lax.Precision.HIGHEST if dtype == jnp.float32 else None
    return jnp.dot(
        a.astype(dtype), b.astype(dtype), precision=precision, preferred_element_type=jnp.float32
    )


def _mm_t(a: jax.Array, b: jax.Array, dtype) -> jax.Array:
    """a @ b.T, as ``_mm``."""
    precision = jax.lax.Precision.HIGHEST if dtype == jnp.float32 else None
    return jax.lax.dot_general(
        a.astype(dtype),
        b.astype(dtype),
        (((1,), (1,)), ((), ())),
        precision=precision,
        preferred_element_type=jnp.float32,
    )


def _cols(c: int) -> pl.Slice:
    return pl.ds(c * CHUNK, CHUNK)


def _norm(chunks: list[jax.Array], width: int) -> list[jax.Array]:
    """LayerNorm without affine over a row block held as column chunks (float32)."""
    mean = sum(x.sum(axis=1) for x in chunks) / width
    var = sum(((x - mean[:, None]) ** 2).sum(axis=1) for x in chunks) / width
    rstd = jax.lax.rsqrt(var + 1e-5)
    return [(x - mean[:, None]) * rstd[:, None] for x in chunks]


def _project(chunks: list[jax.Array], w_ref, col: pl.Slice, dtype) -> jax.Array:
    """(row block) @ w_ref[:, col]: the sum over the input's column chunks."""
    return sum(_mm(x, w_ref[_cols(c), col], dtype) for c, x in enumerate(chunks))


def _attend(q: jax.Array, k_ref, v_ref, col: pl.Slice, keys: int, bias_ref, length, dtype):
    """Softmax attention of scaled queries q (ROWS, Dh) over the ``keys`` rows of k_ref[:, col]
    and v_ref[:, col], ``KEYS`` at a time (online softmax). Keys at or past ``length`` (static)
    are masked; so are those whose ``bias_ref`` entry is -1e30, where given."""

    def step(j, carry):
        m, l, acc = carry
        rows = pl.ds(j * KEYS, KEYS)
        s = _mm_t(q, k_ref[rows, col], dtype)  # (ROWS, KEYS)
        if bias_ref is not None:
            s = s + bias_ref[rows][None, :]
        if length is not None:
            idx = j * KEYS + jax.lax.broadcasted_iota(jnp.int32, s.shape, 1)
            s = jnp.where(idx < length, s, _NEG)
        m_new = jnp.maximum(m, s.max(axis=1))
        p = jnp.exp(s - m_new[:, None])
        corr = jnp.exp(m - m_new)
        acc = acc * corr[:, None] + _mm(p, v_ref[rows, col], dtype)
        return m_new, l * corr + p.sum(axis=1), acc

    rows, dh = q.shape
    init = (
        jnp.full((rows,), _NEG, jnp.float32),
        jnp.zeros((rows,), jnp.float32),
        jnp.zeros((rows, dh), jnp.float32),
    )
    _, l, acc = jax.lax.fori_loop(0, keys // KEYS, step, init)
    return acc / l[:, None]


def _valid_rows(t_len: int) -> jax.Array:
    """(ROWS, 1): which of this program's rows are action tokens (the rest is padding)."""
    row = pl.program_id(1) * ROWS + jax.lax.broadcasted_iota(jnp.int32, (ROWS, 1), 0)
    return row < t_len


# ----- the kernels ---------------------------------------------------------------------------


@struct.dataclass
class _Dims:
    width: int
    heads: int
    head_dim: int
    t_len: int  # true chunk length (padding masked)
    branches: int  # 2 with the UPP, 1 without
    gate: str  # "paper" | "official"
    state_len: int
    vl_keys: int
    state_keys: int
    mlp_dim: int
    dtype: object
    split: int  # programs per row block (see SPLIT)

    @property
    def chunks(self) -> int:
        return self.width // CHUNK


class _Layer:
    """A stacked (L, ...) ref seen as its slice at the layer index the kernel reads at run time,
    so that every layer runs the same compiled kernel."""

    def __init__(self, ref, layer):
        self.ref, self.layer = ref, layer

    def __getitem__(self, idx):
        return self.ref[(self.layer, *(idx if isinstance(idx, tuple) else (idx,)))]


def _cross_kernel(*refs, d: _Dims):
    """Grid (batch, row block, split): every split program runs the cross-attentions, the gate
    and the residual of its row block (and writes the same x1), then projects its 1 / split of
    the self-attention's heads. x comes in as partial sums (P, ROWS, w), as the previous block's
    second kernel leaves it."""
    it = iter(refs)
    layer = next(it)[0]

    def stacked():
        return _Layer(next(it), layer)

    x_ref, scale_ref, shift_ref = next(it), stacked(), stacked()
    wq_ref, bq_ref, wo_ref, bo_ref = stacked(), stacked(), stacked(), stacked()
    vk_ref, vv_ref, vb_ref = stacked(), stacked(), next(it)
    if d.branches == 2:
        wg_ref, bg_ref, sk_ref, sv_ref = stacked(), stacked(), stacked(), stacked()
    lns_ref, lnb_ref, wqkv_ref, bqs_ref, bvs_ref = (stacked() for _ in range(5))
    x1_ref, q_ref, k_ref, v_ref = next(it), next(it), next(it), next(it)

    dt, dh, hd, nc = d.dtype, d.head_dim, d.heads * d.head_dim, d.chunks
    scale = 1.0 / math.sqrt(dh)
    x = [
        sum(x_ref[p, :, _cols(c)].astype(jnp.float32) for p in range(x_ref.shape[0]))
        for c in range(nc)
    ]
    xn = [
        y * (1.0 + scale_ref[_cols(c)].astype(jnp.float32)[None])
        + shift_ref[_cols(c)].astype(jnp.float32)[None]
        for c, y in enumerate(_norm(x, d.width))
    ]
    memories = [(vk_ref, vv_ref, vb_ref, None, d.vl_keys)]
    if d.branches == 2:
        memories.append((sk_ref, sv_ref, None, d.state_len, d.state_keys))
    branch_out = []  # per branch, per output chunk: (ROWS, CHUNK)
    for n, (mk, mv, mb, length, keys) in enumerate(memories):
        heads = []
        for h in range(d.heads):
            col = pl.ds(n * hd + h * dh, dh)
            q = _project(xn, wq_ref, col, dt) + bq_ref[col].astype(jnp.float32)[None]
            heads.append(_attend(q * scale, mk, mv, pl.ds(h * dh, dh), keys, mb, length, dt))
        branch_out.append(
            [
                sum(_mm(o, wo_ref[n, pl.ds(h * dh, dh), _cols(c)], dt) for h, o in enumerate(heads))
                + bo_ref[n, _cols(c)].astype(jnp.float32)[None]
                for c in range(nc)
            ]
        )
    h_vl = branch_out[0]
    if d.branches == 1:
        x1 = [a + b for a, b in zip(x, h_vl, strict=True)]
    else:
        h_p = branch_out[1]
        gate_in = (h_vl, h_p, xn)  # [h_vl; h_p; x^] as the gate's three row blocks
        if d.gate == "paper":  # per channel: W_g (3w, w)
            gates = []
            for c in range(nc):
                z = bg_ref[_cols(c)].astype(jnp.float32)[None]
                for part, chunks in enumerate(gate_in):
                    for c_in, y in enumerate(chunks):
                        rows = pl.ds(part * d.width + c_in * CHUNK, CHUNK)
                        z = z + _mm(y, wg_ref[rows, _cols(c)], dt)
                gates.append(1.0 / (1.0 + jnp.exp(-z)))
        else:  # one gate per token, W_g (3w,) here, times linspace(0, 1, T) over the chunk
            z = bg_ref[0].astype(jnp.float32)
            for part, chunks in enumerate(gate_in):
                for c_in, y in enumerate(chunks):
                    w = wg_ref[pl.ds(part * d.width + c_in * CHUNK, CHUNK)].astype(jnp.float32)
                    z = z + (y * w[None]).sum(axis=1)
            row = pl.program_id(1) * ROWS + jax.lax.broadcasted_iota(jnp.int32, (ROWS,), 0)
            ramp = row.astype(jnp.float32) / max(d.t_len - 1, 1)
            gates = [(ramp / (1.0 + jnp.exp(-z)))[:, None]] * nc
        x1 = [a + b + g * p for a, b, g, p in zip(x, h_vl, gates, h_p, strict=True)]

    valid = _valid_rows(d.t_len)
    x1 = [jnp.where(valid, y, 0.0).astype(x1_ref.dtype) for y in x1]
    for c, y in enumerate(x1):
        x1_ref[:, _cols(c)] = y
    # the self-attention's LayerNorm (affine) and projections; its keys and values feed the
    # second kernel, which needs every row's
    xs = [
        y * lns_ref[_cols(c)].astype(jnp.float32)[None]
        + lnb_ref[_cols(c)].astype(jnp.float32)[None]
        for c, y in enumerate(_norm([y.astype(jnp.float32) for y in x1], d.width))
    ]
    per_split = d.heads // d.split
    for part, (out_ref, bias_ref) in enumerate(((q_ref, bqs_ref), (k_ref, None), (v_ref, bvs_ref))):
        for j in range(per_split):
            h = pl.program_id(2) * per_split + j
            col = pl.ds(h * dh, dh)
            y = _project(xs, wqkv_ref, pl.ds(part * hd + h * dh, dh), dt)
            if bias_ref is not None:
                y = y + bias_ref[col].astype(jnp.float32)[None]
            out_ref[:, col] = jnp.where(valid, y, 0.0).astype(out_ref.dtype)


def _self_kernel(*refs, d: _Dims):
    """Grid (batch, row block, split): every split program runs the self-attention and its
    residual, then 1 / split of the FFN's hidden units; it writes its partial sum of the block's
    output (split 0 adds the residual stream), which the next block's first kernel adds up."""
    layer_ref, x1_ref, q_ref, k_ref, v_ref, *weights, out_ref = refs
    wo_ref, bo_ref, w1_ref, b1_ref, w2_ref, b2_ref = (_Layer(r, layer_ref[0]) for r in weights)
    dt, dh, nc = d.dtype, d.head_dim, d.chunks
    tp = k_ref.shape[0]
    heads = [
        _attend(
            q_ref[:, pl.ds(h * dh, dh)].astype(jnp.float32) / math.sqrt(dh),
            k_ref,
            v_ref,
            pl.ds(h * dh, dh),
            tp,
            None,
            d.t_len,
            dt,
        )  # fmt: skip
        for h in range(d.heads)
    ]
    x2 = [
        x1_ref[:, _cols(c)].astype(jnp.float32)
        + sum(_mm(o, wo_ref[pl.ds(h * dh, dh), _cols(c)], dt) for h, o in enumerate(heads))
        + bo_ref[_cols(c)].astype(jnp.float32)[None]
        for c in range(nc)
    ]
    x2 = [y.astype(out_ref.dtype).astype(jnp.float32) for y in x2]  # the residual stream's dtype
    xn = _norm(x2, d.width)

    per_split = d.mlp_dim // CHUNK // d.split
    first = pl.program_id(2) * per_split

    def hidden(j, acc):
        cols = pl.ds((first + j) * CHUNK, CHUNK)
        a = _project(xn, w1_ref, cols, dt) + b1_ref[cols].astype(jnp.float32)[None]
        a = 0.5 * a * (1.0 + jnp.tanh(_GELU * (a + 0.044715 * a * a * a)))  # tanh GELU
        return tuple(acc[c] + _mm(a, w2_ref[cols, _cols(c)], dt) for c in range(nc))

    zero = tuple(jnp.zeros((ROWS, CHUNK), jnp.float32) for _ in range(nc))
    ff = jax.lax.fori_loop(0, per_split, hidden, zero)
    valid = _valid_rows(d.t_len)
    keep = pl.program_id(2) == 0  # the residual stream and the bias: once over the splits
    for c in range(nc):
        y = ff[c] + jnp.where(keep, x2[c] + b2_ref[_cols(c)].astype(jnp.float32)[None], 0.0)
        out_ref[:, _cols(c)] = jnp.where(valid, y, 0.0).astype(out_ref.dtype)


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


def split_count(heads: int, mlp_dim: int, most: int | None = None) -> int:
    """Programs per row block: the largest count up to ``most`` (``SPLIT``) that divides the
    heads and the FFN's column chunks."""
    most = SPLIT if most is None else most
    return max(n for n in range(1, most + 1) if heads % n == 0 and (mlp_dim // CHUNK) % n == 0)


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
) -> Float[Array, "S B Tp w"]:
    """Block ``layer`` of the stacked DiT ``blocks`` on the padded action tokens, given and
    returned as partial sums (the tokens are ``x.sum(0)``; P = 1 for the encoder's output, S =
    ``split_count`` from a block): the same as ``DiTBlock.__call__`` without dropout (see the
    module docstring), in two kernels. Every layer's call is the same two kernels, given the
    stacked arrays and the layer's index."""
    _, b, tp, w = x.shape
    a = blocks.self_attn
    heads, dh = a.num_heads, a.head_dim
    hd = heads * dh
    branches = 1 if memory.state_k is None else 2
    n_layers, mlp = blocks.ff.fc1.kernel.shape[0], blocks.ff.fc1.kernel.shape[-1]
    d = _Dims(
        width=w, heads=heads, head_dim=dh, t_len=t_len, branches=branches, gate=gate,
        state_len=memory.state_len, vl_keys=memory.vl_k.shape[2],
        state_keys=0 if memory.state_k is None else memory.state_k.shape[2],
        mlp_dim=mlp, dtype=dtype, split=split_count(heads, mlp),
    )  # fmt: skip

    def weights(*params):  # stacked parameters, whole
        arrays = [p if isinstance(p, jax.Array) else p[...] for p in params]
        return arrays, [_full(v.shape) for v in arrays]

    index = jnp.full((1,), layer, jnp.int32)
    scale, shift = mods  # (L, B, w)
    args = [index, x, scale, shift]
    partials = pl.BlockSpec((x.shape[0], None, ROWS, w), lambda b, i, s: (0, b, i, 0))
    specs = [_full((1,)), partials, _per_batch((w,), n_layers), _per_batch((w,), n_layers)]
    more = weights(blocks.q_cross.kernel, blocks.q_cross.bias, blocks.o_cross, blocks.o_cross_bias)
    args, specs = args + more[0], specs + more[1]
    args += [memory.vl_k, memory.vl_v, memory.vl_bias]
    specs += [_per_batch((d.vl_keys, hd), n_layers)] * 2 + [_per_batch((d.vl_keys,))]
    if branches == 2:
        wg = blocks.gate.kernel[...]  # (L, 3w, gw)
        more = weights(wg[..., 0] if gate == "official" else wg, blocks.gate.bias)
        args, specs = args + more[0], specs + more[1]
        args += [memory.state_k, memory.state_v]
        specs += [_per_batch((d.state_keys, hd), n_layers)] * 2
    more = weights(
        blocks.norm_self.scale, blocks.norm_self.bias, a.qkv.kernel, a.q_bias, a.memory.v_bias
    )
    args, specs = args + more[0], specs + more[1]
    params = plt.CompilerParams(num_warps=WARPS, num_stages=1)
    grid = (b, tp // ROWS, d.split)
    x1, q, k, v = pl.pallas_call(
        functools.partial(_cross_kernel, d=d),
        out_shape=[jax.ShapeDtypeStruct((b, tp, n), x.dtype) for n in (w, hd, hd, hd)],
        grid=grid,
        in_specs=specs,
        out_specs=[_rows(w), _rows(hd), _rows(hd), _rows(hd)],
        compiler_params=params,
        interpret=_interpret(),
        name="dit_cross",
    )(*args)
    more = weights(a.o.kernel, a.o.bias, blocks.ff.fc1.kernel, blocks.ff.fc1.bias)
    more2 = weights(blocks.ff.fc2.kernel, blocks.ff.fc2.bias)
    args = [index, x1, q, k, v] + more[0] + more2[0]
    specs = [_full((1,)), _rows(w), _rows(hd), _per_batch((tp, hd)), _per_batch((tp, hd))]
    specs += more[1] + more2[1]
    return pl.pallas_call(
        functools.partial(_self_kernel, d=d),
        out_shape=jax.ShapeDtypeStruct((d.split, b, tp, w), x.dtype),
        grid=grid,
        in_specs=specs,
        out_specs=pl.BlockSpec((None, None, ROWS, w), lambda b, i, s: (s, b, i, 0)),
        compiler_params=params,
        interpret=_interpret(),
        name="dit_self",
    )(*args)


def check_sizes(width: int, head_dim: int, mlp_dim: int) -> str | None:
    """Why the fused kernels cannot run a DiT of these sizes, or None if they can."""
    if width % CHUNK or mlp_dim % CHUNK:
        return f"action.width ({width}) and action.mlp_dim ({mlp_dim}) must be multiples of {CHUNK}"
    if head_dim < 16 or head_dim & (head_dim - 1):
        return f"action.head_dim ({head_dim}) must be a power of two >= 16"
    return None
