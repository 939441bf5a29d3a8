"""The two Pallas kernels of a fused DiT block (``hexjax.vla.fused_dit`` calls them).

``cross_kernel``: AdaLN, both cross-attentions, their output projections, the gate and the
residual, then the self-attention's LayerNorm and projections. ``self_kernel``: the
self-attention, its projection and residual, the FFN. Grid (batch, row block, split); a row
block's activations are lists of (ROWS, CHUNK) column chunks, every product a sum of tiles with
float32 accumulation, norms and softmax in float32 (see ``hexjax.vla.fused_dit`` for the layout
and what each split program does).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

ROWS = 16  # action tokens per program (a Triton matrix product needs >= 16 rows)
CHUNK = 64  # channels per column chunk of an activation
KEYS = 64  # keys per step of the online softmax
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


def _adaln(x_ref, scale_ref, shift_ref, d: Dims) -> tuple[list, list]:
    """The row block x (the sum of its partials, (P, ROWS, w) in x_ref) and x^ = AdaLN(x), as
    column chunks."""
    x = [
        sum(x_ref[p, :, _cols(c)].astype(jnp.float32) for p in range(x_ref.shape[0]))
        for c in range(d.chunks)
    ]
    xn = [
        y * (1.0 + scale_ref[_cols(c)].astype(jnp.float32)[None])
        + shift_ref[_cols(c)].astype(jnp.float32)[None]
        for c, y in enumerate(_norm(x, d.width))
    ]
    return x, xn


def _cross_head(xn, wq_ref, bq_ref, memory, n: int, h, d: Dims) -> jax.Array:
    """Head ``h`` of branch ``n``'s cross-attention (``memory``: keys, values, key bias or None,
    true length or None, padded length): (ROWS, Dh)."""
    mk, mv, mb, length, keys = memory
    dh, hd = d.head_dim, d.heads * d.head_dim
    col = pl.ds(n * hd + h * dh, dh)
    q = _project(xn, wq_ref, col, d.dtype) + bq_ref[col].astype(jnp.float32)[None]
    q = q / math.sqrt(dh)
    return _attend(q, mk, mv, pl.ds(h * dh, dh), keys, mb, length, d.dtype)


def _memories(d: Dims, vk_ref, vv_ref, vb_ref, sk_ref=None, sv_ref=None) -> list[tuple]:
    out = [(vk_ref, vv_ref, vb_ref, None, d.vl_keys)]
    if d.branches == 2:
        out.append((sk_ref, sv_ref, None, d.state_len, d.state_keys))
    return out


def _gate_and_project(x, xn, h_vl, h_p, gate_refs, proj_refs, out_refs, d: Dims) -> None:
    """From both cross-attentions' outputs (column chunks; ``h_p`` None without the UPP): the
    gate and the residual x1 = x + h_vl + g * h_p, written; then the self-attention's LayerNorm
    and this split program's 1 / split of its heads' queries, keys and values, written."""
    dt, dh, hd, nc = d.dtype, d.head_dim, d.heads * d.head_dim, d.chunks
    lns_ref, lnb_ref, wqkv_ref, bqs_ref, bvs_ref = proj_refs
    x1_ref, q_ref, k_ref, v_ref = out_refs
    if h_p is None:
        x1 = [a + b for a, b in zip(x, h_vl, strict=True)]
    else:
        wg_ref, bg_ref = gate_refs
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
    # last kernel, which needs every row's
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


def _reader(refs):
    """Takes the kernel's refs in order: ``take()`` the next as it is, ``layer()`` the next
    stacked one at the layer index (the first ref)."""
    it = iter(refs)
    index = next(it)[0]
    return (lambda: next(it)), (lambda: _Layer(next(it), index))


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

    x, xn = _adaln(x_ref, scale_ref, shift_ref, d)
    branch_out = []  # per branch, per output chunk: (ROWS, CHUNK)
    for n, mem in enumerate(_memories(d, *memory)):
        heads = [_cross_head(xn, wq_ref, bq_ref, mem, n, h, d) for h in range(d.heads)]
        branch_out.append(
            [
                sum(
                    _mm(o, wo_ref[n, pl.ds(h * d.head_dim, d.head_dim), _cols(c)], d.dtype)
                    for h, o in enumerate(heads)
                )
                + bo_ref[n, _cols(c)].astype(jnp.float32)[None]
                for c in range(d.chunks)
            ]
        )
    h_p = branch_out[1] if d.branches == 2 else None
    _gate_and_project(x, xn, branch_out[0], h_p, gate_refs, proj_refs, out_refs, d)


def heads_kernel(*refs, d: Dims):
    """The cross-attentions apart (``ActionConfig.kernel_cross_apart``), grid (batch, row block,
    head): each program runs its head of both branches and writes that head's share of each
    branch's output projection, (ROWS, w) per branch, for ``gate_kernel`` to add up."""
    take, layer = _reader(refs)
    x_ref, scale_ref, shift_ref = take(), layer(), layer()
    wq_ref, bq_ref, wo_ref = layer(), layer(), layer()
    memory = [layer(), layer(), take()] + ([layer(), layer()] if d.branches == 2 else [])
    parts = [take() for _ in range(d.branches)]

    _, xn = _adaln(x_ref, scale_ref, shift_ref, d)
    h, dh = pl.program_id(2), d.head_dim
    for n, mem in enumerate(_memories(d, *memory)):
        o = _cross_head(xn, wq_ref, bq_ref, mem, n, h, d)
        valid = _valid_rows(d.t_len)
        for c in range(d.chunks):
            y = _mm(o, wo_ref[n, pl.ds(h * dh, dh), _cols(c)], d.dtype)
            parts[n][:, _cols(c)] = jnp.where(valid, y, 0.0).astype(parts[n].dtype)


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

    x, xn = _adaln(x_ref, scale_ref, shift_ref, d)
    h = [
        [
            sum(part[g, :, _cols(c)].astype(jnp.float32) for g in range(d.heads))
            + bo_ref[n, _cols(c)].astype(jnp.float32)[None]
            for c in range(d.chunks)
        ]
        for n, part in enumerate(parts)
    ]
    _gate_and_project(
        x, xn, h[0], h[1] if d.branches == 2 else None, gate_refs, proj_refs, out_refs, d
    )


def self_kernel(*refs, d: Dims):
    """Grid (batch, row block, split): every split program runs the self-attention and its
    residual, then 1 / split of the FFN's hidden units; it writes its partial sum of the block's
    output (split 0 adds the residual stream), which the next block's first kernel adds up."""
    take, layer = _reader(refs)
    x1_ref, q_ref, k_ref, v_ref = take(), take(), take(), take()
    wo_ref, bo_ref, w1_ref, b1_ref, w2_ref, b2_ref = (layer() for _ in range(6))
    out_ref = take()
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
