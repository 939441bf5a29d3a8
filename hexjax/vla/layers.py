"""Building blocks shared by the VLM, the UPP and the action expert.

Every learned layer computes in ``dtype`` (float32 or bfloat16) from float32 parameters; norms and
softmax run in float32. Dropout is functional: a layer given ``key=None`` is deterministic.

Initialisation: every random parameter comes from ``normal_init``. Built outside any trace (the
default ``HexPolicy.init``) it draws with NumPy on the host, seeded from the JAX key, because on a
CPU compiling one XLA random kernel per parameter costs far more than the model's whole test
suite; inside ``jit`` (``HexPolicy.init(key, jit=True)``, for big models on an accelerator) or
``eval_shape`` it draws with ``jax.random``. Both are deterministic in the key; they differ from
each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct
from jaxtyping import Array, Bool, Float, Int

from hexjax.errors import ConfigError


def normal_init(std: float | None = None) -> Callable:
    """Normal(0, std^2) initialiser; ``std=None`` scales by fan-in, 1 / sqrt(shape[-2]) (LeCun),
    which suits every kernel here: (in, out), stacked (E, [P,] in, out) and experts (E, in, out)."""

    def init(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
        scale = std if std is not None else 1.0 / math.sqrt(shape[-2])
        if isinstance(key, jax.core.Tracer):
            return (scale * jax.random.normal(key, shape)).astype(dtype)
        seed = np.asarray(jax.random.key_data(key)).ravel()
        sample = np.random.default_rng(seed).standard_normal(shape, dtype=np.float32)
        return jnp.asarray(sample * np.float32(scale), dtype)

    return init


def param(rngs: nnx.Rngs, shape: tuple[int, ...], std: float | None = 0.02) -> nnx.Param:
    """A randomly initialised parameter (embeddings, learned tokens: std 0.02)."""
    return nnx.Param(normal_init(std)(rngs.params(), shape))


def dropout(x: jax.Array, rate: float, key: jax.Array | None) -> jax.Array:
    """Inverted dropout; the identity when ``key`` is None or ``rate`` is 0."""
    if key is None or rate == 0.0:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), 0.0).astype(x.dtype)


def sub_key(key: jax.Array | None, i: int) -> jax.Array | None:
    """The ``i``-th independent key derived from ``key`` (None stays None)."""
    return None if key is None else jax.random.fold_in(key, i)


def sinusoidal(t: Float[Array, "*B"], dim: int, max_period: float = 10_000.0) -> jax.Array:
    """[cos, sin] features of ``t`` at geometric frequencies, shape (*B, dim)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    angles = t.astype(jnp.float32)[..., None] * freqs  # (*B, half)
    emb = jnp.concatenate([jnp.cos(angles), jnp.sin(angles)], axis=-1)
    return jnp.pad(emb, [(0, 0)] * (emb.ndim - 1) + [(0, dim - 2 * half)])


def apply_rope(
    x: Float[Array, "B T N Dh"], positions: Int[Array, "B T"], theta: float
) -> jax.Array:
    """Rotary position embedding on the two halves of the head dimension."""
    half = x.shape[-1] // 2
    freqs = theta ** (-jnp.arange(half, dtype=jnp.float32) / half)
    angles = positions.astype(jnp.float32)[..., None, None] * freqs  # (B, T, 1, half)
    cos, sin = jnp.cos(angles), jnp.sin(angles)
    x1, x2 = jnp.split(x.astype(jnp.float32), 2, axis=-1)
    return jnp.concatenate([x1 * cos - x2 * sin, x2 * cos + x1 * sin], -1).astype(x.dtype)


class LayerNorm(nnx.Module):
    """LayerNorm in float32; ``affine=False`` gives the parameter-free norm AdaLN modulates."""

    def __init__(self, dim: int, *, affine: bool = True, eps: float = 1e-5):
        self.eps = eps
        self.scale = nnx.Param(jnp.ones((dim,))) if affine else None
        self.bias = nnx.Param(jnp.zeros((dim,))) if affine else None

    def __call__(self, x: jax.Array) -> jax.Array:
        y = x.astype(jnp.float32)
        y = (y - y.mean(-1, keepdims=True)) * jax.lax.rsqrt(y.var(-1, keepdims=True) + self.eps)
        if self.scale is not None:
            y = y * self.scale[...] + self.bias[...]
        return y.astype(x.dtype)


class RMSNorm(nnx.Module):
    def __init__(self, dim: int, *, eps: float = 1e-6):
        self.eps = eps
        self.scale = nnx.Param(jnp.ones((dim,)))

    def __call__(self, x: jax.Array) -> jax.Array:
        y = x.astype(jnp.float32)
        y = y * jax.lax.rsqrt(jnp.mean(y * y, -1, keepdims=True) + self.eps)
        return (y * self.scale[...]).astype(x.dtype)


def linear(din: int, dout: int, *, dtype, rngs: nnx.Rngs, bias: bool = True) -> nnx.Linear:
    return nnx.Linear(din, dout, use_bias=bias, dtype=dtype, kernel_init=normal_init(), rngs=rngs)


@struct.dataclass
class MemoryKV:
    """Keys and values of one attention over one context, as ``Attention.memory_kv`` gives."""

    k: Float[Array, "B S Nk Dh"]  # projected (and QK-normed), before any RoPE
    v: Float[Array, "B S Nk Dh"]


def attend(
    q: Float[Array, "B T N Dh"],
    kv: MemoryKV,
    mask: Bool[Array, "B 1 T S"] | None = None,
    implementation: str | None = None,
) -> Float[Array, "B T NDh"]:
    """Softmax attention of projected queries over projected keys and values (GQA when the key
    heads are fewer), heads merged: the part of an attention between its projections.
    ``implementation`` goes to ``jax.nn.dot_product_attention`` (None or "xla": XLA's;
    "cudnn": cuDNN's fused kernel, NVIDIA GPU and 16-bit inputs only)."""
    b, t, h, dh = q.shape
    s = kv.k.shape[1]
    if implementation == "cudnn":
        if q.dtype not in (jnp.bfloat16, jnp.float16) or jax.default_backend() != "gpu":
            raise ConfigError(
                f"attention 'cudnn' needs an NVIDIA GPU and bfloat16 compute (here: "
                f"{jax.default_backend()}, {q.dtype}); set the config's attention to 'xla'"
            )
        if mask is not None:  # cuDNN takes the mask as a bias of the full (T, S)
            mask = jnp.broadcast_to(mask, (mask.shape[0], mask.shape[1], t, s))
    out = jax.nn.dot_product_attention(
        q, kv.k.astype(q.dtype), kv.v.astype(q.dtype), mask=mask, implementation=implementation
    )  # (B, T, N, Dh)
    return out.reshape(b, t, h * dh)


def key_mask_4d(key_mask: Bool[Array, "B S"] | None) -> Bool[Array, "B 1 1 S"] | None:
    return None if key_mask is None else key_mask[:, None, None, :]


class MemoryProjection(nnx.Module):
    """A context's keys and values for a cross-attention: one fused product (kv_dim -> 2 Hk Dh),
    a value bias if ``bias`` (no key bias: it would add the same q . b to all of a query's
    logits, which the softmax ignores, unless ``qk_norm`` normalises the keys first).
    ``project=False`` leaves the product to the caller (a self-attention fuses it with the
    queries') and keeps the rest: ``heads``."""

    def __init__(
        self,
        kv_dim: int,
        num_kv_heads: int,
        head_dim: int,
        *,
        bias: bool = False,
        qk_norm: bool = False,
        project: bool = True,
        dtype,
        rngs: nnx.Rngs,
    ):
        self.num_kv_heads, self.head_dim = num_kv_heads, head_dim
        width = num_kv_heads * head_dim
        self.kv = linear(kv_dim, 2 * width, bias=False, dtype=dtype, rngs=rngs) if project else None
        self.k_bias = nnx.Param(jnp.zeros((width,))) if bias and qk_norm else None
        self.v_bias = nnx.Param(jnp.zeros((width,))) if bias else None
        self.k_norm = RMSNorm(head_dim) if qk_norm else None

    def heads(self, k: jax.Array, v: jax.Array) -> MemoryKV:
        """Projected keys and values (B, S, Hk * Dh) -> biased, QK-normed, split into heads."""
        b, s, _ = k.shape
        hk, dh = self.num_kv_heads, self.head_dim
        k = _add_bias(k, self.k_bias).reshape(b, s, hk, dh)
        if self.k_norm is not None:
            k = self.k_norm(k)
        return MemoryKV(k=k, v=_add_bias(v, self.v_bias).reshape(b, s, hk, dh))

    def __call__(self, context: Float[Array, "B S Ck"]) -> MemoryKV:
        return self.heads(*jnp.split(self.kv(context), 2, axis=-1))


class Attention(nnx.Module):
    """Multi-head attention, self (``kv_dim=None``) or cross, with optional GQA, RoPE, QK-norm.

    ``key_mask`` (B, S) marks the context positions a query may attend to; ``causal`` adds the
    lower-triangular constraint (self-attention only). A cross-attention whose context is reused
    by many queries takes ``kv=memory_kv(ctx)``, computed once, in place of the context: the call
    then runs the same math on the same keys.

    Projections are fused, one matrix product per input (at batch 1 each is a kernel launch):
    ``qkv`` (dim -> (H + 2 Hk) Dh) in a self-attention; ``q`` and a ``MemoryProjection`` in a
    cross-attention. ``qkv_bias`` gives queries and values a bias, and keys one only under
    QK-norm (see ``MemoryProjection``). ``implementation``: see ``attend``.
    """

    def __init__(
        self,
        dim: int,
        *,
        num_heads: int,
        head_dim: int,
        kv_dim: int | None = None,
        num_kv_heads: int | None = None,
        qkv_bias: bool = False,
        qk_norm: bool = False,
        implementation: str | None = None,
        dtype,
        rngs: nnx.Rngs,
    ):
        self.num_heads, self.head_dim = num_heads, head_dim
        self.num_kv_heads = hk = num_kv_heads or num_heads
        self.implementation = implementation
        q_width = num_heads * head_dim
        memory = dict(bias=qkv_bias, qk_norm=qk_norm, dtype=dtype, rngs=rngs)
        if kv_dim is None:  # self-attention: the memory projection's kernel joins the query's
            self.memory = MemoryProjection(dim, hk, head_dim, project=False, **memory)
            self.qkv = linear(dim, q_width + 2 * hk * head_dim, bias=False, dtype=dtype, rngs=rngs)
            self.q = None
        else:
            self.memory = MemoryProjection(kv_dim, hk, head_dim, **memory)
            self.qkv = None
            self.q = linear(dim, q_width, bias=False, dtype=dtype, rngs=rngs)
        self.q_bias = nnx.Param(jnp.zeros((q_width,))) if qkv_bias else None
        self.o = linear(q_width, dim, dtype=dtype, rngs=rngs)
        self.q_norm = RMSNorm(head_dim) if qk_norm else None

    def __call__(
        self,
        x: Float[Array, "B T C"],
        context: Float[Array, "B S Ck"] | None = None,
        *,
        key_mask: Bool[Array, "B S"] | None = None,
        causal: bool = False,
        positions: Int[Array, "B T"] | None = None,
        rope_theta: float = 10_000.0,
        kv: MemoryKV | None = None,
    ) -> Float[Array, "B T C"]:
        b, t, _ = x.shape
        h, dh = self.num_heads, self.head_dim
        if self.qkv is not None:
            if context is not None or kv is not None:
                raise ValueError("a self-attention takes no context; build it with kv_dim")
            q, k, v = jnp.split(self.qkv(x), [h * dh, (h + self.num_kv_heads) * dh], axis=-1)
            kv = self.memory.heads(k, v)
        else:
            if kv is None:  # else ``context`` is ignored: ``kv`` stands for it
                if context is None:
                    raise ValueError("a cross-attention needs its context (or kv=memory_kv(...))")
                kv = self.memory(context)
            q = self.q(x)
        q = _add_bias(q, self.q_bias).reshape(b, t, h, dh)
        if self.q_norm is not None:
            q = self.q_norm(q)
        if positions is not None:  # self-attention: queries and keys share positions
            q = apply_rope(q, positions, rope_theta)
            kv = MemoryKV(k=apply_rope(kv.k, positions, rope_theta), v=kv.v)
        mask = key_mask_4d(key_mask)
        if causal:
            tri = jnp.tril(jnp.ones((t, kv.k.shape[1]), bool))[None, None]
            mask = tri if mask is None else mask & tri
        return self.o(attend(q, kv, mask, self.implementation))

    def memory_kv(self, context: Float[Array, "B S Ck"]) -> MemoryKV:
        """The keys and values of ``context`` (a cross-attention's): all of the attention that
        does not depend on the queries, so a context shared by many calls is projected once."""
        if self.qkv is not None:
            raise ValueError("memory_kv is for a cross-attention (built with kv_dim)")
        return self.memory(context)


def _add_bias(x: jax.Array, bias: nnx.Param | None) -> jax.Array:
    return x if bias is None else x + bias[...].astype(x.dtype)


class SwiGLU(nnx.Module):
    def __init__(self, dim: int, hidden: int, *, dtype, rngs: nnx.Rngs):
        self.gate = linear(dim, hidden, bias=False, dtype=dtype, rngs=rngs)
        self.up = linear(dim, hidden, bias=False, dtype=dtype, rngs=rngs)
        self.down = linear(hidden, dim, bias=False, dtype=dtype, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.down(jax.nn.silu(self.gate(x)) * self.up(x))


class GEGLU(nnx.Module):
    """GELU-gated feed-forward (the UPP's, as diffusers' ``FeedForward(activation_fn="geglu")``)."""

    def __init__(self, dim: int, hidden: int, *, dtype, rngs: nnx.Rngs):
        self.proj = linear(dim, 2 * hidden, dtype=dtype, rngs=rngs)
        self.out = linear(hidden, dim, dtype=dtype, rngs=rngs)

    def __call__(self, x: jax.Array, key: jax.Array | None = None, rate: float = 0.0):
        value, gate = jnp.split(self.proj(x), 2, axis=-1)
        return self.out(dropout(value * jax.nn.gelu(gate), rate, key))


class GeluMLP(nnx.Module):
    def __init__(self, dim: int, hidden: int, *, dtype, rngs: nnx.Rngs, dout: int | None = None):
        self.fc1 = linear(dim, hidden, dtype=dtype, rngs=rngs)
        self.fc2 = linear(hidden, dout or dim, dtype=dtype, rngs=rngs)

    def __call__(self, x: jax.Array, key: jax.Array | None = None, rate: float = 0.0):
        return self.fc2(dropout(jax.nn.gelu(self.fc1(x), approximate=True), rate, key))


class BankLinear(nnx.Module):
    """One Linear per embodiment (and per part if ``parts``), stacked; ``embodiment_id`` gathers.

    Kernel (E, [P,] din, dout). Input (B, [P,] ..., din) -> (B, [P,] ..., dout): a batch that mixes
    embodiments is one gather and one einsum, with no Python branching.
    """

    def __init__(
        self,
        num_embodiments: int,
        din: int,
        dout: int,
        *,
        parts: int | None = None,
        dtype,
        rngs: nnx.Rngs,
    ):
        lead = (num_embodiments,) if parts is None else (num_embodiments, parts)
        self.kernel = param(rngs, (*lead, din, dout), std=None)
        self.bias = nnx.Param(jnp.zeros((*lead, dout)))
        self.parts, self.dtype = parts, dtype

    def __call__(self, x: jax.Array, embodiment_id: Int[Array, " B"]) -> jax.Array:
        w = self.kernel[...][embodiment_id].astype(self.dtype)  # (B, [P,] din, dout)
        bias = self.bias[...][embodiment_id].astype(self.dtype)  # (B, [P,] dout)
        x = x.astype(self.dtype)
        if self.parts is None:
            y = jnp.einsum("b...i,bio->b...o", x, w)
            return y + bias.reshape(bias.shape[:1] + (1,) * (x.ndim - 2) + bias.shape[1:])
        y = jnp.einsum("bp...i,bpio->bp...o", x, w)
        return y + bias.reshape(bias.shape[:2] + (1,) * (x.ndim - 3) + bias.shape[2:])


def stack_blocks(make: Callable[[nnx.Rngs], nnx.Module], n: int, rngs: nnx.Rngs) -> nnx.Module:
    """``n`` copies of ``make(rngs)`` with parameters stacked on a leading axis (for ``scan``).

    Under a trace the copies are made by one ``nnx.vmap``; outside, one by one (host draws).
    """
    if isinstance(rngs.params.key[...], jax.core.Tracer):

        @nnx.split_rngs(splits=n)
        @nnx.vmap(in_axes=(0,), out_axes=0)
        def create(r: nnx.Rngs):
            return make(r)

        return create(rngs)
    graphdef, first = nnx.split(make(rngs))
    states = [first] + [nnx.split(make(rngs))[1] for _ in range(n - 1)]
    return nnx.merge(graphdef, jax.tree.map(lambda *xs: jnp.stack(xs), *states))


def map_blocks(blocks: nnx.Module, fn: Callable) -> object:
    """``fn(block_i)`` for each of the stacked ``blocks``, results stacked on a leading axis.

    A ``vmap`` over the layer parameters: work that depends on each layer's weights but not on
    the running activations (projecting a fixed memory) becomes one batched op for all layers.
    """
    graphdef, state = nnx.split(blocks)
    return jax.vmap(lambda layer_state: fn(nnx.merge(graphdef, layer_state)))(state)


def scan_blocks(
    blocks: nnx.Module,
    body: Callable,
    x: jax.Array,
    n: int,
    key: jax.Array | None,
    *,
    remat: bool = False,
    per_layer: object = None,
    unroll: bool = False,
) -> jax.Array:
    """Apply stacked ``blocks`` in sequence: ``x = body(block, x, key_i)`` for each layer i, or
    ``body(block, x, key_i, per_layer_i)`` given a pytree ``per_layer`` with a leading axis n
    (e.g. ``map_blocks``' output).

    One compiled layer whatever the depth; ``remat`` recomputes activations in the backward pass.
    ``unroll`` writes the n layers out instead: the same numbers from a program n times longer to
    compile, with no device-side loop, for batch-1 inference where each loop iteration costs a
    round of kernel launches and a loop-condition check that the arithmetic does not hide.
    Written with ``jax.lax.scan`` over the split state (not ``nnx.scan``) so that it also runs
    inside plain ``jax.vmap`` / ``jax.grad`` of a merged model.
    """
    graphdef, state = nnx.split(blocks)

    def step(h, xs):
        layer_state, k, extra = xs
        block = nnx.merge(graphdef, layer_state)
        out = body(block, h, k) if per_layer is None else body(block, h, k, extra)
        return out, None

    if remat:
        step = jax.checkpoint(step)
    keys = None if key is None else jax.random.split(key, n)
    out, _ = jax.lax.scan(step, x, (state, keys, per_layer), unroll=n if unroll else 1)
    return out


def call_module(module: nnx.Module, *args, remat: bool = False):
    """``module(*args)``, rematerialised in the backward pass if ``remat``."""
    if not remat:
        return module(*args)
    graphdef, state = nnx.split(module)
    return jax.checkpoint(lambda st, *a: nnx.merge(graphdef, st)(*a))(state, *args)
