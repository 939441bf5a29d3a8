"""The Pallas kernels of a fused DiT block (``hexjax.vla.fused_dit`` calls them).

``cross_kernel``: AdaLN, both cross-attentions, their output projections, the gate and the
residual, then the self-attention's LayerNorm and projections (``heads_kernel`` and
``gate_kernel`` are the same work in two kernels). ``self_kernel``: the self-attention, its
projection and residual, the FFN. Grid (batch, row block, split or head).

A program holds its row block's activations whole, (ROWS, w), and multiplies them by whole
weight slices: one product per head and projection ((ROWS, w) x (w, Dh), or (ROWS, Dh) x
(Dh, w)), and one per gate input ((ROWS, w) x (w, w)), rather than sums of 64-wide tiles, each of
which waits on its own loads (the first version: 146 us of GPU time a block on an H200, against
about 56 for XLA's kernels; BENCHMARKS.md, thirty-fifth session). The softmax and the FFN run
as loops over keys and hidden units, which Triton can pipeline (``ActionConfig.kernel_stages``).
Matrix inputs are cast to the compute dtype with float32 accumulation; norms and softmax run in
float32, as in the XLA path.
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
            s = jnp.where(idx < length, s, MASKED)
        m_new = jnp.maximum(m, s.max(axis=1))
        p = jnp.exp(s - m_new[:, None])
        corr = jnp.exp(m - m_new)
        acc = acc * corr[:, None] + _mm(p, v_ref[rows, col], dtype)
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
    split: int  # programs per row block (ActionConfig.kernel_split, see split_count)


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


def _adaln(x_ref, scale_ref, shift_ref) -> tuple[jax.Array, jax.Array]:
    """The row block x (the sum of its partials, (P, ROWS, w) in x_ref) and x^ = AdaLN(x)."""
    x = sum(_f32(x_ref[p]) for p in range(x_ref.shape[0]))
    return x, _norm(x) * (1.0 + _f32(scale_ref[...])[None]) + _f32(shift_ref[...])[None]


def _cross_head(xn, wq_ref, bq_ref, memory, n: int, h, d: Dims) -> jax.Array:
    """Head ``h`` of branch ``n``'s cross-attention (``memory``: keys, values, key bias or None,
    true length or None, padded length): (ROWS, Dh)."""
    mk, mv, mb, length, keys = memory
    dh, hd = d.head_dim, d.heads * d.head_dim
    col = pl.ds(n * hd + h * dh, dh)
    q = (_mm(xn, wq_ref[:, col], d.dtype) + _f32(bq_ref[col])[None]) / math.sqrt(dh)
    return _attend(q, mk, mv, pl.ds(h * dh, dh), keys, mb, length, d.dtype)


def _head_out(o, wo_ref, n: int, h, d: Dims) -> jax.Array:
    """Head ``h``'s share of branch ``n``'s output projection: (ROWS, w)."""
    return _mm(o, wo_ref[n, pl.ds(h * d.head_dim, d.head_dim), :], d.dtype)


def _memories(d: Dims, vk_ref, vv_ref, vb_ref, sk_ref=None, sv_ref=None) -> list[tuple]:
    out = [(vk_ref, vv_ref, vb_ref, None, d.vl_keys)]
    if d.branches == 2:
        out.append((sk_ref, sv_ref, None, d.state_len, d.state_keys))
    return out


def _gate_and_project(x, xn, h_vl, h_p, gate_refs, proj_refs, out_refs, d: Dims) -> None:
    """From both cross-attentions' outputs (``h_p`` None without the UPP): the gate and the
    residual x1 = x + h_vl + g * h_p, written; then the self-attention's LayerNorm and this split
    program's 1 / split of its heads' queries, keys and values, written."""
    dt, dh, hd, w = d.dtype, d.head_dim, d.heads * d.head_dim, d.width
    lns_ref, lnb_ref, wqkv_ref, bqs_ref, bvs_ref = proj_refs
    x1_ref, q_ref, k_ref, v_ref = out_refs
    if h_p is None:
        x1 = x + h_vl
    else:
        wg_ref, bg_ref = gate_refs
        parts = (h_vl, h_p, xn)  # [h_vl; h_p; x^] as the gate's three row blocks of W_g
        if d.gate == "paper":  # per channel: W_g (3w, w)
            z = _f32(bg_ref[...])[None]
            for i, y in enumerate(parts):
                z = z + _mm(y, wg_ref[pl.ds(i * w, w), :], dt)
            g = 1.0 / (1.0 + jnp.exp(-z))
        else:  # one gate per token, W_g (3w,) here, times linspace(0, 1, T) over the chunk
            z = _f32(bg_ref[0]) + sum(
                (y * _f32(wg_ref[pl.ds(i * w, w)])[None]).sum(axis=1) for i, y in enumerate(parts)
            )
            row = pl.program_id(1) * ROWS + jax.lax.broadcasted_iota(jnp.int32, (ROWS,), 0)
            ramp = row.astype(jnp.float32) / max(d.t_len - 1, 1)
            g = (ramp / (1.0 + jnp.exp(-z)))[:, None]
        x1 = x + h_vl + g * h_p

    valid = _valid_rows(d.t_len)
    x1 = jnp.where(valid, x1, 0.0).astype(x1_ref.dtype)
    x1_ref[...] = x1
    # the self-attention's LayerNorm (affine) and projections; its keys and values feed the
    # last kernel, which needs every row's
    xs = _norm(_f32(x1)) * _f32(lns_ref[...])[None] + _f32(lnb_ref[...])[None]
    per_split = d.heads // d.split
    for part, (out_ref, bias_ref) in enumerate(((q_ref, bqs_ref), (k_ref, None), (v_ref, bvs_ref))):
        for j in range(per_split):
            h = pl.program_id(2) * per_split + j
            col = pl.ds(h * dh, dh)
            y = _mm(xs, wqkv_ref[:, pl.ds(part * hd + h * dh, dh)], dt)
            if bias_ref is not None:
                y = y + _f32(bias_ref[col])[None]
            out_ref[:, col] = jnp.where(valid, y, 0.0).astype(out_ref.dtype)


def cross_kernel(*refs, d: Dims):
    """Grid (batch, row block, split): every split program runs the cross-attentions, the gate
    and the residual of its row block (and writes the same x1), then projects its 1 / split of
    the self-attention's heads. x comes in as partial sums (P, ROWS, w), as the previous block's
    last kernel leaves it."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref = take(), layer(), layer()
    wq_ref, bq_ref, wo_ref, bo_ref = layer(), layer(), layer(), layer()
    memory = [layer(), layer(), take()]
    gate_refs = None
    if d.branches == 2:
        gate_refs = (layer(), layer())
        memory += [layer(), layer()]
    proj_refs = tuple(layer() for _ in range(5))
    out_refs = tuple(take() for _ in range(4))

    x, xn = _adaln(x_ref, scale_ref, shift_ref)
    h = [  # each branch's output, (ROWS, w)
        sum(
            _head_out(_cross_head(xn, wq_ref, bq_ref, mem, n, i, d), wo_ref, n, i, d)
            for i in range(d.heads)
        )
        + _f32(bo_ref[n, :])[None]
        for n, mem in enumerate(_memories(d, *memory))
    ]
    h_p = h[1] if d.branches == 2 else None
    _gate_and_project(x, xn, h[0], h_p, gate_refs, proj_refs, out_refs, d)


def heads_kernel(*refs, d: Dims):
    """The cross-attentions apart (``ActionConfig.kernel_cross_apart``), grid (batch, row block,
    head): each program runs its head of both branches and writes that head's share of each
    branch's output projection, (ROWS, w) per branch, for ``gate_kernel`` to add up."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref = take(), layer(), layer()
    wq_ref, bq_ref, wo_ref = layer(), layer(), layer()
    memory = [layer(), layer(), take()] + ([layer(), layer()] if d.branches == 2 else [])
    parts = [take() for _ in range(d.branches)]

    _, xn = _adaln(x_ref, scale_ref, shift_ref)
    h, valid = pl.program_id(2), _valid_rows(d.t_len)
    for n, mem in enumerate(_memories(d, *memory)):
        y = _head_out(_cross_head(xn, wq_ref, bq_ref, mem, n, h, d), wo_ref, n, h, d)
        parts[n][...] = jnp.where(valid, y, 0.0).astype(parts[n].dtype)


def gate_kernel(*refs, d: Dims):
    """After ``heads_kernel``, grid (batch, row block, split): adds up the heads' shares of the
    cross-attentions' outputs, then runs the gate, the residual and the projections as
    ``cross_kernel`` does."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref, bo_ref = take(), layer(), layer(), layer()
    parts = [take() for _ in range(d.branches)]  # (H, ROWS, w) each
    gate_refs = (layer(), layer()) if d.branches == 2 else None
    proj_refs = tuple(layer() for _ in range(5))
    out_refs = tuple(take() for _ in range(4))

    x, xn = _adaln(x_ref, scale_ref, shift_ref)
    h = [
        sum(_f32(part[i]) for i in range(d.heads)) + _f32(bo_ref[n, :])[None]
        for n, part in enumerate(parts)
    ]
    h_p = h[1] if d.branches == 2 else None
    _gate_and_project(x, xn, h[0], h_p, gate_refs, proj_refs, out_refs, d)


def self_kernel(*refs, d: Dims):
    """Grid (batch, row block, split): every split program runs the self-attention and its
    residual, then 1 / split of the FFN's hidden units; it writes its partial sum of the block's
    output (split 0 adds the residual stream), which the next block's first kernel adds up."""
    take, layer = _reader(refs)
    x1_ref, q_ref, k_ref, v_ref = take(), take(), take(), take()
    wo_ref, bo_ref, w1_ref, b1_ref, w2_ref, b2_ref = (layer() for _ in range(6))
    out_ref = take()
    dt, dh = d.dtype, d.head_dim
    tp = k_ref.shape[0]

    attn = _f32(bo_ref[...])[None]
    for h in range(d.heads):
        col = pl.ds(h * dh, dh)
        o = _attend(_f32(q_ref[:, col]) / math.sqrt(dh), k_ref, v_ref, col, tp, None, d.t_len, dt)
        attn = attn + _mm(o, wo_ref[col, :], dt)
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
