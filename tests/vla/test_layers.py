import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from hexjax.errors import ConfigError
from hexjax.vla import HexPolicy, get_config
from hexjax.vla.action_expert import DiTBlock
from hexjax.vla.layers import Attention, BankLinear, dropout


def test_bank_gathers_each_samples_own_weights():
    bank = BankLinear(3, 4, 5, parts=2, dtype=jnp.float32, rngs=nnx.Rngs(0))
    bank.bias[...] = jax.random.normal(jax.random.key(9), bank.bias.shape)
    x = jax.random.normal(jax.random.key(1), (4, 2, 4))
    ids = jnp.array([2, 0, 1, 2])
    y = bank(x, ids)
    for b in range(4):
        for p in range(2):
            want = x[b, p] @ bank.kernel[...][ids[b], p] + bank.bias[...][ids[b], p]
            np.testing.assert_allclose(y[b, p], want, rtol=1e-5, atol=1e-6)
    # extra token axes broadcast: (B, T, din) without parts
    flat = BankLinear(3, 4, 5, dtype=jnp.float32, rngs=nnx.Rngs(0))
    z = flat(jnp.ones((4, 7, 4)), ids)
    np.testing.assert_allclose(z[1, 3], jnp.ones(4) @ flat.kernel[...][0], rtol=1e-5)


def test_masked_keys_do_not_change_attention():
    attn = Attention(8, num_heads=2, head_dim=4, kv_dim=6, dtype=jnp.float32, rngs=nnx.Rngs(0))
    x = jax.random.normal(jax.random.key(0), (2, 3, 8))
    ctx = jax.random.normal(jax.random.key(1), (2, 5, 6))
    mask = jnp.array([[True, True, False, True, False]] * 2)
    garbage = ctx.at[:, 2].set(1e3).at[:, 4].set(-7.0)
    np.testing.assert_allclose(
        attn(x, ctx, key_mask=mask), attn(x, garbage, key_mask=mask), rtol=1e-5, atol=1e-5
    )
    assert not np.allclose(attn(x, ctx), attn(x, garbage))


def test_causal_self_attention_ignores_the_future():
    attn = Attention(
        8,
        num_heads=2,
        head_dim=4,
        num_kv_heads=1,
        qk_norm=True,
        dtype=jnp.float32,
        rngs=nnx.Rngs(0),
    )
    x = jax.random.normal(jax.random.key(0), (1, 4, 8))
    pos = jnp.arange(4)[None]
    y = attn(x, causal=True, positions=pos)
    y2 = attn(x.at[:, 3].set(5.0), causal=True, positions=pos)
    np.testing.assert_allclose(y[:, :3], y2[:, :3], rtol=1e-5, atol=1e-6)


def test_dropout_is_inverted_and_off_without_a_key():
    x = jnp.ones((10000,))
    assert dropout(x, 0.5, None) is x
    y = dropout(x, 0.25, jax.random.key(0))
    np.testing.assert_allclose(np.unique(y), [0.0, 1 / 0.75], rtol=1e-6)
    assert abs(float(y.mean()) - 1.0) < 0.03


def _reference_attention(x, ctx, wq, bq, wk, wv, bv, wo, bo, heads, kv_heads):
    """Textbook multi-head attention, one head at a time, from split weights."""
    dh = wq.shape[1] // heads
    q = (x @ wq + bq).reshape(x.shape[0], heads, dh)
    k = (ctx @ wk).reshape(ctx.shape[0], kv_heads, dh)
    v = (ctx @ wv + bv).reshape(ctx.shape[0], kv_heads, dh)
    outs = []
    for i in range(heads):
        j = i // (heads // kv_heads)  # the key/value head this query head shares
        logits = q[:, i] @ k[:, j].T / np.sqrt(dh)
        p = np.exp(logits - logits.max(-1, keepdims=True))
        outs.append((p / p.sum(-1, keepdims=True)) @ v[:, j])
    return np.concatenate(outs, -1) @ wo + bo


def test_fused_projections_compute_textbook_attention():
    """The fused q|k|v (self) and k|v (cross) kernels split in the documented order, with GQA,
    query and value biases and no key bias."""
    rngs = nnx.Rngs(0)
    self_attn = Attention(
        12, num_heads=4, head_dim=3, num_kv_heads=2, qkv_bias=True, dtype=jnp.float32, rngs=rngs
    )
    cross = Attention(
        12, num_heads=4, head_dim=3, kv_dim=5, qkv_bias=True, dtype=jnp.float32, rngs=rngs
    )
    assert self_attn.memory.k_bias is None and cross.memory.k_bias is None
    for i, layer in enumerate((self_attn, cross)):  # non-zero biases, so a mix-up shows
        for j, b in enumerate((layer.q_bias, layer.memory.v_bias, layer.o.bias)):
            b[...] = jax.random.normal(jax.random.key(10 * i + j), b.shape)
    x = np.asarray(jax.random.normal(jax.random.key(1), (1, 6, 12)))
    ctx = np.asarray(jax.random.normal(jax.random.key(2), (1, 4, 5)))
    w = np.asarray(self_attn.qkv.kernel[...])
    want = _reference_attention(
        x[0], x[0], w[:, :12], self_attn.q_bias[...], w[:, 12:18], w[:, 18:],
        self_attn.memory.v_bias[...], self_attn.o.kernel[...], self_attn.o.bias[...], 4, 2,
    )  # fmt: skip
    np.testing.assert_allclose(self_attn(jnp.asarray(x))[0], want, rtol=1e-4, atol=1e-5)
    wkv = np.asarray(cross.memory.kv.kernel[...])
    want = _reference_attention(
        x[0], ctx[0], cross.q.kernel[...], cross.q_bias[...], wkv[:, :12], wkv[:, 12:],
        cross.memory.v_bias[...], cross.o.kernel[...], cross.o.bias[...], 4, 4,
    )  # fmt: skip
    np.testing.assert_allclose(
        cross(jnp.asarray(x), jnp.asarray(ctx))[0], want, rtol=1e-4, atol=1e-5
    )
    with pytest.raises(ValueError, match="kv_dim"):
        self_attn(jnp.asarray(x), jnp.asarray(ctx))


def test_cudnn_attention_off_the_gpu_names_the_fix():
    attn = Attention(
        8, num_heads=2, head_dim=4, implementation="cudnn", dtype=jnp.bfloat16, rngs=nnx.Rngs(0)
    )
    with pytest.raises(ConfigError, match="attention to 'xla'"):
        attn(jnp.ones((1, 3, 8), jnp.bfloat16))


def test_attention_switch_reaches_every_attention():
    cfg = get_config("tiny")
    cfg = dataclasses.replace(
        cfg,
        vlm=dataclasses.replace(cfg.vlm, attention="cudnn"),
        upp=dataclasses.replace(cfg.upp, attention="cudnn"),
        action=dataclasses.replace(cfg.action, attention="cudnn"),
    )
    graphdef = HexPolicy(cfg).graphdef
    model = nnx.merge(graphdef, HexPolicy(cfg).abstract_params())
    kinds = (Attention, DiTBlock)  # a DiT block runs its two cross-attentions itself
    found = [type(m) for _, m in nnx.iter_graph(model) if isinstance(m, kinds)]
    impls = {m.implementation for _, m in nnx.iter_graph(model) if isinstance(m, kinds)}
    assert DiTBlock in found and found.count(Attention) >= 5 and impls == {"cudnn"}


def test_dit_block_cross_attentions_split_their_joint_projections_in_order():
    """The DiT block's two cross-attentions share one query product and one batched output
    product: slice i of each belongs to memory i (0: VL, 1: UPP tokens)."""
    cfg = get_config("tiny")
    block = DiTBlock(cfg, dtype=jnp.float32, rngs=nnx.Rngs(0))
    for j, b in enumerate(
        (block.q_cross.bias, block.kv_vl.v_bias, block.kv_state.v_bias, block.o_cross_bias)
    ):
        b[...] = jax.random.normal(jax.random.key(j), b.shape)
    a = cfg.action
    hd = a.num_heads * a.head_dim
    xn = np.asarray(jax.random.normal(jax.random.key(5), (1, 7, a.width)))
    vl = np.asarray(jax.random.normal(jax.random.key(6), (1, 5, cfg.vlm.width)))
    state = np.asarray(jax.random.normal(jax.random.key(7), (1, 4, cfg.upp.width)))
    kv = block.memory_kv(jnp.asarray(vl), jnp.asarray(state))
    h_vl, h_p = block.cross_attend(jnp.asarray(xn), kv, jnp.ones((1, 5), bool))
    wq, bq = np.asarray(block.q_cross.kernel[...]), np.asarray(block.q_cross.bias[...])
    for i, (proj, ctx, got) in enumerate(((block.kv_vl, vl, h_vl), (block.kv_state, state, h_p))):
        wkv = np.asarray(proj.kv.kernel[...])
        want = _reference_attention(
            xn[0], ctx[0], wq[:, i * hd : (i + 1) * hd], bq[i * hd : (i + 1) * hd],
            wkv[:, :hd], wkv[:, hd:], proj.v_bias[...], block.o_cross[...][i],
            block.o_cross_bias[...][i], a.num_heads, a.num_heads,
        )  # fmt: skip
        np.testing.assert_allclose(got[0], want, rtol=1e-4, atol=1e-5)
