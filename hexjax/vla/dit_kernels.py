"""The Pallas kernels of a fused DiT block (``hexjax.vla.fused_dit`` calls them), five a block:

1. ``heads_kernel``, a program per branch and head: AdaLN, that head of the branch's
   cross-attention and its share of the branch's output projection;
2. ``gate_kernel``, a program per block of ``Dims.cols`` columns: the heads' shares added up,
   the gate and those columns of the fused residual x1 = x + h_vl + g * h_p;
3. ``qkv_kernel``, a program per head of the queries, keys and values: the self-attention's
   LayerNorm and that head's projection;
4. ``attn_kernel``, a program per head: that head of the self-attention and its share of the
   output projection;
5. ``ffn_kernel``, ``Dims.split`` programs: the self-attention's residual and 1 / split of the
   FFN.

Every grid is (batch, row block of ``ROWS`` action tokens, the axis above). A program holds its
row block whole, (ROWS, w), and multiplies it by whole weight slices: (ROWS, w) x (w, Dh) per head
and projection, (ROWS, w) x (w, cols) per gate input, rather than sums of 64-wide tiles, each of
which waits on its own loads (the first version: 146 us of GPU time a block on an H200, against
about 56 for XLA's kernels; BENCHMARKS.md, thirty-fifth session). The softmax and the FFN run as
loops over keys and hidden units, which Triton can pipeline (``ActionConfig.kernel_stages``). What
a program may hold is bounded by an H100's 227 KB of shared memory and 255 registers a thread: the
gate's (w, w) weight whole (128 KB at w = 256, twice that with Triton's buffering), or the
cross-attentions, the gate and the projections in one program, spill or exceed it when Triton
compiles them for sm_90 (``bench/kernel_resources.py`` compiles each kernel on the CPU and reports
both). And each product a program waits on costs about 1-2 us on an H200 (a one-product kernel
runs in 3.5 us, one of some ten chained products in 18-24 us; BENCHMARKS.md, thirty-sixth
session): the kernels are cut where that keeps each program's chain short. Matrix inputs are cast
to the compute dtype with float32 accumulation; norms and softmax run in float32, as in the XLA
path.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

ROWS = 16  # action tokens per program (a Triton matrix product needs >= 16 rows)
KEYS = 64  # keys per step of the online softmax
HIDDEN = 64  # FFN hidden units per loop step
COLS = 64  # residual columns per program of the gate kernel
MASKED = -1e30  # logit of a masked key (finite: a fully masked chunk stays free of NaN)
_GELU = math.sqrt(2.0 / math.pi)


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


def _f32(ref_value: jax.Array) -> jax.Array:
    return ref_value.astype(jnp.float32)


def _norm(x: jax.Array) -> jax.Array:
    """LayerNorm without affine over the last axis (float32)."""
    mean = x.mean(axis=1, keepdims=True)
    var = ((x - mean) ** 2).mean(axis=1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + 1e-5)


def _attend(q: jax.Array, k_ref, v_ref, cols, keys: int, bias_ref, length, dtype):
    """Softmax attention of scaled queries q (ROWS, Dh) over the ``keys`` rows of k_ref[:, kc]
    and v_ref[:, vc], ``cols`` = (kc, vc), ``KEYS`` at a time (online softmax). Keys at or past
    ``length`` (static) are masked; so are those whose ``bias_ref`` entry is -1e30, where
    given."""
    kc, vc = cols

    def step(j, carry):
        m, l, acc = carry
        rows = pl.ds(j * KEYS, KEYS)
        s = _mm_t(q, k_ref[rows, kc], dtype)  # (ROWS, KEYS)
        if bias_ref is not None:
            s = s + bias_ref[rows][None, :]
        if length is not None:
            idx = j * KEYS + jax.lax.broadcasted_iota(jnp.int32, s.shape, 1)
            s = jnp.where(idx < length, s, MASKED)
        m_new = jnp.maximum(m, s.max(axis=1))
        p = jnp.exp(s - m_new[:, None])
        corr = jnp.exp(m - m_new)
        acc = acc * corr[:, None] + _mm(p, v_ref[rows, vc], dtype)
        return m_new, l * corr + p.sum(axis=1), acc

    rows, dh = q.shape
    init = (
        jnp.full((rows,), MASKED, jnp.float32),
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


@dataclasses.dataclass(frozen=True)
class Dims:
    """What a kernel is compiled for (static)."""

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
    split: int  # programs per row block of the FFN kernel (ActionConfig.kernel_split)
    cols: int  # the gate kernel's columns per program


class _Layer:
    """A stacked (L, ...) ref seen as its slice at the layer index the kernel reads at run time,
    so that every layer runs the same compiled kernel."""

    def __init__(self, ref, layer):
        self.ref, self.layer = ref, layer

    def __getitem__(self, idx):
        return self.ref[(self.layer, *(idx if isinstance(idx, tuple) else (idx,)))]


def _reader(refs):
    """Takes the kernel's refs in order: ``take()`` the next as it is, ``layer()`` the next
    stacked one at the layer index (the first ref)."""
    it = iter(refs)
    index = next(it)[0]
    return (lambda: next(it)), (lambda: _Layer(next(it), index))


def _total(ref, col=slice(None), first: int = 0, count: int | None = None) -> jax.Array:
    """The float32 sum of a (N, ROWS, w) ref's entries ``first`` to ``first + count`` (all N by
    default) along its leading axis, at columns ``col``: partial sums, or heads' shares."""
    count = ref.shape[0] - first if count is None else count
    return sum(_f32(ref[first + p, :, col]) for p in range(count))


def _adaln(x_ref, scale_ref, shift_ref) -> tuple[jax.Array, jax.Array]:
    """The row block x (the sum of its partials, (P, ROWS, w) in x_ref) and x^ = AdaLN(x)."""
    x = _total(x_ref)
    return x, _norm(x) * (1.0 + _f32(scale_ref[...])[None]) + _f32(shift_ref[...])[None]


def _cross_head(xn, wq_ref, bq_ref, memory, n: int, h, d: Dims) -> jax.Array:
    """Head ``h`` of branch ``n``'s cross-attention (``memory``: keys, values, key bias or None,
    true length or None, padded length): (ROWS, Dh)."""
    mk, mv, mb, length, keys = memory
    dh, hd = d.head_dim, d.heads * d.head_dim
    col = pl.ds(n * hd + h * dh, dh)
    q = (_mm(xn, wq_ref[:, col], d.dtype) + _f32(bq_ref[col])[None]) / math.sqrt(dh)
    head = pl.ds(h * dh, dh)
    return _attend(q, mk, mv, (head, head), keys, mb, length, d.dtype)


def _head_out(o, wo_ref, n: int, h, d: Dims) -> jax.Array:
    """Head ``h``'s share of branch ``n``'s output projection: (ROWS, w)."""
    return _mm(o, wo_ref[n, pl.ds(h * d.head_dim, d.head_dim), :], d.dtype)


def _memories(d: Dims, vk_ref, vv_ref, vb_ref, sk_ref=None, sv_ref=None) -> list[tuple]:
    out = [(vk_ref, vv_ref, vb_ref, None, d.vl_keys)]
    if d.branches == 2:
        out.append((sk_ref, sv_ref, None, d.state_len, d.state_keys))
    return out


def heads_kernel(*refs, d: Dims):
    """Grid (batch, row block, branch x head): program j runs head j % H of branch j // H's
    cross-attention and writes that head's share of the branch's output projection, (ROWS, w),
    for ``gate_kernel`` to add up."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref = take(), layer(), layer()
    wq_ref, bq_ref, wo_ref = layer(), layer(), layer()
    memory = [layer(), layer(), take()] + ([layer(), layer()] if d.branches == 2 else [])
    part_ref = take()

    j = pl.program_id(2)
    h, valid = j % d.heads, _valid_rows(d.t_len)
    for n, mem in enumerate(_memories(d, *memory)):

        @pl.when(j // d.heads == n)
        def _(n=n, mem=mem):  # the branches' memories differ in shape: one body each
            _, xn = _adaln(x_ref, scale_ref, shift_ref)
            y = _head_out(_cross_head(xn, wq_ref, bq_ref, mem, n, h, d), wo_ref, n, h, d)
            part_ref[...] = jnp.where(valid, y, 0.0).astype(part_ref.dtype)


def gate_kernel(*refs, d: Dims):
    """Grid (batch, row block, column block of ``d.cols``): adds up the heads' shares of the
    cross-attentions' outputs and writes its columns of the residual x1 = x + h_vl + g * h_p.
    The gate's inputs are whole rows, [h_vl; h_p; x^] (each (ROWS, w)), and its weight slice
    (w, cols) per input: a (w, w) operand would not fit a program's shared memory at w = 256."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref, bo_ref = take(), layer(), layer(), layer()
    parts = take()  # (n H, ROWS, w): each branch's heads' shares
    wg_ref, bg_ref = (layer(), layer()) if d.branches == 2 else (None, None)
    x1_ref = take()
    dt, w = d.dtype, d.width
    cols = pl.ds(pl.program_id(2) * d.cols, d.cols)

    def branch(n, col=slice(None)):
        return _total(parts, col, n * d.heads, d.heads) + _f32(bo_ref[n, col])[None]

    x1 = _total(x_ref, cols) + branch(0, cols)
    if d.branches == 2:
        # the gate's three row blocks of W_g take [h_vl; h_p; x^], each branch's sum made as
        # its product needs it
        _, xn = _adaln(x_ref, scale_ref, shift_ref)
        inputs = (lambda: branch(0), lambda: branch(1), lambda: xn)
        if d.gate == "paper":  # per channel: W_g (3w, w)
            z = _f32(bg_ref[cols])[None]
            for i, y in enumerate(inputs):
                z = z + _mm(y(), wg_ref[pl.ds(i * w, w), cols], dt)
            g = 1.0 / (1.0 + jnp.exp(-z))
        else:  # one gate per token, W_g (3w,) here, times linspace(0, 1, T) over the chunk
            z = _f32(bg_ref[0])
            for i, y in enumerate(inputs):
                z = z + (y() * _f32(wg_ref[pl.ds(i * w, w)])[None]).sum(axis=1)
            row = pl.program_id(1) * ROWS + jax.lax.broadcasted_iota(jnp.int32, (ROWS,), 0)
            ramp = row.astype(jnp.float32) / max(d.t_len - 1, 1)
            g = (ramp / (1.0 + jnp.exp(-z)))[:, None]
        x1 = x1 + g * branch(1, cols)
    x1_ref[...] = jnp.where(_valid_rows(d.t_len), x1, 0.0).astype(x1_ref.dtype)


def qkv_kernel(*refs, d: Dims):
    """Grid (batch, row block, 3 H): the self-attention's LayerNorm (affine) of the row block and
    one head of its queries, keys or values (program j: q, k, v for j // H = 0, 1, 2), written
    to its (ROWS, Dh) block of the (B, T, 3 H Dh) projections."""
    take, layer = _reader(refs)
    x1_ref, lns_ref, lnb_ref, w_ref, bq_ref, bv_ref = take(), *(layer() for _ in range(5))
    out_ref = take()
    dh, j = d.head_dim, pl.program_id(2)
    xs = _norm(_f32(x1_ref[...])) * _f32(lns_ref[...])[None] + _f32(lnb_ref[...])[None]
    y = _mm(xs, w_ref[:, pl.ds(j * dh, dh)], d.dtype)
    part, head = j // d.heads, pl.ds((j % d.heads) * dh, dh)  # keys have no bias
    bias = (part == 0).astype(jnp.float32) * _f32(bq_ref[head])
    bias = bias + (part == 2).astype(jnp.float32) * _f32(bv_ref[head])
    out_ref[...] = jnp.where(_valid_rows(d.t_len), y + bias[None], 0.0).astype(out_ref.dtype)


def attn_kernel(*refs, d: Dims):
    """Grid (batch, row block, head): head h of the self-attention over every row's keys and
    values, and its share of the output projection, (ROWS, w), for ``ffn_kernel`` to add up."""
    take, layer = _reader(refs)
    q_ref, kv_ref = take(), take()  # q: this row block's; k, v: every row's
    wo_ref = layer()
    part_ref = take()
    dh, hd = d.head_dim, d.heads * d.head_dim
    h = pl.program_id(2)
    head = pl.ds(h * dh, dh)
    keys = (pl.ds(hd + h * dh, dh), pl.ds(2 * hd + h * dh, dh))
    q = _f32(q_ref[:, head]) / math.sqrt(dh)
    o = _attend(q, kv_ref, kv_ref, keys, kv_ref.shape[0], None, d.t_len, d.dtype)
    y = _mm(o, wo_ref[head, :], d.dtype)
    part_ref[...] = jnp.where(_valid_rows(d.t_len), y, 0.0).astype(part_ref.dtype)


def ffn_kernel(*refs, d: Dims):
    """Grid (batch, row block, split): the self-attention's residual (the heads' shares added
    up), then 1 / split of the FFN's hidden units; each program writes its partial sum of the
    block's output (split 0 adds the residual stream), which the next block's first kernels
    add up."""
    take, layer = _reader(refs)
    x1_ref, parts = take(), take()  # parts: (H, ROWS, w)
    bo_ref, w1_ref, b1_ref, w2_ref, b2_ref = (layer() for _ in range(5))
    out_ref = take()
    dt = d.dtype

    attn = _f32(bo_ref[...])[None] + _total(parts)
    # the residual stream's dtype, as XLA's blocks round it
    x2 = _f32((_f32(x1_ref[...]) + attn).astype(out_ref.dtype))
    xn = _norm(x2)

    per_split = d.mlp_dim // HIDDEN // d.split
    first = pl.program_id(2) * per_split

    def hidden(j, acc):
        cols = pl.ds((first + j) * HIDDEN, HIDDEN)
        a = _mm(xn, w1_ref[:, cols], dt) + _f32(b1_ref[cols])[None]
        a = 0.5 * a * (1.0 + jnp.tanh(_GELU * (a + 0.044715 * a * a * a)))  # tanh GELU
        return acc + _mm(a, w2_ref[cols, :], dt)

    ff = jax.lax.fori_loop(0, per_split, hidden, jnp.zeros(x2.shape, jnp.float32))
    keep = pl.program_id(2) == 0  # the residual stream and the bias: once over the splits
    y = ff + jnp.where(keep, x2 + _f32(b2_ref[...])[None], 0.0)
    out_ref[...] = jnp.where(_valid_rows(d.t_len), y, 0.0).astype(out_ref.dtype)
