"""The evaluation's ablations: no history cache, no UPP, no MoE (paper Table 4)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from conftest import jit

from hexjax.vla import HexPolicy, get_config

TINY = get_config("tiny")


def _policy(**switches):
    return HexPolicy(dataclasses.replace(TINY, **switches))


def _keys(params, prefix):
    return {
        "/".join(str(getattr(k, "key", k)) for k in path)
        for path, _ in jax.tree_util.tree_flatten_with_path(params)[0]
        if str(getattr(path[0], "key", "")) == prefix
    }


def test_no_upp_drops_the_predictor_and_the_state_branch():
    full, ablated = _policy().abstract_params(), _policy(use_upp=False).abstract_params()
    assert "upp" in full and "upp" not in ablated
    assert any("kv_state" in k for k in _keys(full, "action"))
    assert not any("kv_state" in k or "gate" in k for k in _keys(ablated, "action"))
    policy = _policy(use_upp=False)
    params = policy.init(jax.random.key(0))
    out = jit(policy.sample_actions)(
        params, TINY.fake_obs(2), policy.init_cache(2), jax.random.key(1)
    )
    assert out.actions.shape == (2, 100, TINY.num_parts, TINY.action_dim)
    assert not out.future_states.any() and not out.routing.moe_in_expert.any()
    _, metrics = jit(policy.loss)(params, TINY.fake_batch(2), jax.random.key(0))
    assert set(metrics) == {"loss/action", "loss/total"}


def test_no_moe_puts_a_dense_ffn_in_place():
    ablated = _keys(_policy(use_moe=False).abstract_params(), "upp")
    assert not any("router" in k or "w_gate" in k for k in ablated)
    assert any(k.startswith("upp/moe_in/ffn") for k in ablated)


def test_no_history_ignores_the_past_slots():
    policy = _policy(use_history=False)
    params = policy.init(jax.random.key(0))
    assert jax.tree.structure(params) == jax.tree.structure(_policy().abstract_params())
    sample = jit(policy.sample_actions)
    obs = TINY.fake_obs(2)
    empty = policy.init_cache(2)
    full = dataclasses.replace(
        empty, queries=jnp.full_like(empty.queries, 3.0), valid=jnp.ones_like(empty.valid)
    )
    a = sample(params, obs, empty, jax.random.key(1))
    b = sample(params, obs, full, jax.random.key(1))
    np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)
    assert b.cache.valid.all()  # the cache itself still runs as a FIFO
