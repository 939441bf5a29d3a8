import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from hexjax.vla.config import MoEConfig
from hexjax.vla.moe import MorphologyMoE, balance_loss

CFG = MoEConfig(num_experts=4, num_shared_experts=2, expert_mlp_dim=8)


def _moe(cfg=CFG, dim=6):
    return MorphologyMoE(dim, cfg, dtype=jnp.float32, rngs=nnx.Rngs(0))


def test_balance_loss_hand_checked():
    e = 4
    uniform = jnp.full((2, 8, e), 1 / e)
    spread = jnp.tile(jnp.arange(e), (2, 2))  # every expert gets 2 of 8 tokens
    assert np.isclose(balance_loss(uniform, spread), 1.0)
    # every token to expert 0 with probability 1: f_0 = E, p_0 = 1 -> E
    collapsed = jax.nn.one_hot(jnp.zeros((2, 8), int), e)
    assert np.isclose(balance_loss(collapsed, jnp.zeros((2, 8), int)), e)
    # one sequence: 3 tokens to expert 1, 1 to expert 0; mean probs (.25, .5, .25, 0)
    probs = jnp.array([[[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]])
    expert = jnp.array([[0, 1, 1, 1]])
    # f = (1/4, 3/4, 0, 0) * 4 = (1, 3, 0, 0); sum f * p = .25 + 1.5 = 1.75
    assert np.isclose(balance_loss(probs, expert), 1.75)


def test_top1_routing_output_matches_a_per_token_loop():
    moe = _moe()
    x = jax.random.normal(jax.random.key(1), (2, 5, 6))
    out = moe(x)
    probs = moe.route(x)
    assert np.array_equal(out.expert, jnp.argmax(probs, -1))
    assert np.allclose(out.weight, probs.max(-1))

    def expert_fn(i, v):  # SwiGLU of expert i on one token
        h = jax.nn.silu(v @ moe.w_gate[...][i]) * (v @ moe.w_up[...][i])
        return h @ moe.w_down[...][i]

    for b in range(2):
        for s in range(5):
            v = x[b, s]
            want = out.weight[b, s] * expert_fn(int(out.expert[b, s]), v) + moe.shared(v)
            np.testing.assert_allclose(out.y[b, s], want, rtol=1e-5, atol=1e-5)


def test_sorted_dispatch_equals_dense_in_values_and_gradients():
    sort = _moe(dataclasses.replace(CFG, dispatch="sort"))
    dense = _moe(dataclasses.replace(CFG, dispatch="dense"))  # same seed, same parameters
    graphdef, params = nnx.split(sort)
    dense_graphdef = nnx.graphdef(dense)
    x = jax.random.normal(jax.random.key(2), (3, 7, 6))

    def loss(p, gd):
        out = nnx.merge(gd, p)(x)
        return jnp.sum(out.y**2) + out.aux_loss

    for a, b in zip(
        jax.tree.leaves(jax.grad(loss)(params, graphdef)),
        jax.tree.leaves(jax.grad(loss)(params, dense_graphdef)),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(sort(x).y, dense(x).y, rtol=1e-5, atol=1e-5)


def test_two_shared_experts_are_one_of_double_width():
    # sum of two SwiGLUs == one SwiGLU with the intermediate weights concatenated
    moe = _moe()
    assert moe.shared.gate.kernel.shape == (6, 2 * CFG.expert_mlp_dim)
