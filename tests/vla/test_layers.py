import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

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
