"""The functional policy on the tiny preset: shapes, masks, jit / vmap, bfloat16, the loss."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jit

from hexjax.vla import HexPolicy, PolicyOutput, cast_params, get_config


@pytest.fixture(scope="module")
def obs(tiny_cfg):
    return tiny_cfg.fake_obs(2)


@pytest.fixture(scope="module")
def out(sample, tiny_params, tiny_policy, obs):
    return sample(tiny_params, obs, tiny_policy.init_cache(2), jax.random.key(1))


def test_sample_actions_shapes_and_masks(out, obs, tiny_cfg):
    cfg = tiny_cfg
    assert isinstance(out, PolicyOutput)
    p, t = cfg.num_parts, cfg.action.chunk_len
    assert out.actions.shape == (2, t, p, cfg.action_dim) and out.actions.dtype == jnp.float32
    assert out.future_states.shape == (2, cfg.upp.predicted_steps, p, cfg.state_dim)
    assert np.isfinite(out.actions).all() and np.isfinite(out.future_states).all()
    # padded / undriven dims are exactly zero, driven ones are not
    dim_mask = np.asarray(obs.action_dim_mask)
    assert not np.asarray(out.actions)[:, :, ~dim_mask[0]][0].any()
    assert np.abs(np.asarray(out.actions)[0][:, dim_mask[0]]).min() > 0
    state_mask = np.asarray(obs.state_mask)
    assert not np.asarray(out.future_states).transpose(0, 2, 3, 1)[~state_mask].any()
    r = out.routing
    slots = cfg.upp.time_slots
    assert r.moe_in_expert.shape == r.moe_out_weight.shape == (2, p, slots)
    assert 0 <= r.moe_in_expert.min() and r.moe_out_expert.max() < cfg.upp.moe.num_experts
    assert ((0 < r.moe_in_weight) & (r.moe_in_weight <= 1)).all()


def test_cache_fills_over_an_episode(sample, tiny_params, out, obs):
    assert out.cache.valid.tolist() == [[False, False, True]] * 2
    cache = out.cache
    for i in range(2):
        cache = sample(tiny_params, obs, cache, jax.random.key(i)).cache
    assert cache.valid.all()


def test_invalid_cache_slots_are_masked_out(sample, tiny_params, tiny_policy, obs):
    """At the first steps of an episode, whatever the empty slots hold changes nothing."""
    empty = tiny_policy.init_cache(2)
    garbage = dataclasses.replace(empty, queries=jnp.full_like(empty.queries, 1e3))
    a = sample(tiny_params, obs, empty, jax.random.key(3))
    b = sample(tiny_params, obs, garbage, jax.random.key(3))
    np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)
    np.testing.assert_allclose(a.future_states, b.future_states, atol=1e-5)
    # ... while a valid slot with the same content does change the output
    valid = dataclasses.replace(garbage, valid=jnp.ones_like(garbage.valid))
    c = sample(tiny_params, obs, valid, jax.random.key(3))
    assert not np.allclose(a.future_states, c.future_states, atol=1e-3)
    # and reset() turns a filled cache back into an empty one
    again = sample(tiny_params, obs, valid.reset(jnp.array([True, True])), jax.random.key(3))
    np.testing.assert_allclose(a.actions, again.actions, atol=1e-5)


def test_mixed_embodiment_rows_match_single_row_calls(tiny_policy, tiny_params, obs, out):
    """One jitted call for a mixed batch: each row uses its own banks, as if run alone."""
    assert obs.embodiment_id.tolist() == [0, 1]
    single = jit(jax.vmap(tiny_policy.sample_actions, in_axes=(None, 0, 0, 0)))
    rows = jax.tree.map(lambda x: x[:, None], obs)  # (2, 1, ...): two one-row batches
    cache = jax.tree.map(lambda x: x[:, None], tiny_policy.init_cache(2))
    res = single(tiny_params, rows, cache, jax.random.split(jax.random.key(1), 2))
    assert res.actions.shape == (2, 1) + out.actions.shape[1:]
    # the noise differs per call, the deterministic parts must not
    np.testing.assert_allclose(res.future_states[:, 0], out.future_states, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(res.routing.moe_out_expert[:, 0], out.routing.moe_out_expert)


def test_bfloat16_inference_stays_close(tiny_cfg, tiny_params, obs, out):
    policy = HexPolicy(dataclasses.replace(tiny_cfg, compute_dtype="bfloat16"))
    res = jit(policy.sample_actions)(
        cast_params(tiny_params), obs, policy.init_cache(2), jax.random.key(1)
    )
    assert res.actions.dtype == jnp.float32 and np.isfinite(res.actions).all()
    scale = float(jnp.abs(out.future_states).max())
    assert float(jnp.abs(res.future_states - out.future_states).max()) < 0.1 * scale
    assert float(jnp.abs(res.actions - out.actions).mean()) < 0.1 * float(
        jnp.abs(out.actions).mean()
    )


def test_loss_terms_and_stages(tiny_policy, tiny_params, tiny_cfg):
    batch = tiny_cfg.fake_batch(2)
    loss = jit(tiny_policy.loss, static_argnames=("stage", "deterministic"))
    total, m = loss(tiny_params, batch, jax.random.key(0), deterministic=True)
    cfg = tiny_cfg
    want = (
        m["loss/action"]
        + cfg.state_loss_weight * m["loss/state"]
        + cfg.upp.moe.aux_weight * m["loss/moe_balance"]
    )
    np.testing.assert_allclose(total, want, rtol=1e-6)
    assert np.isfinite(total) and m["loss/action"] > 0 and m["loss/state"] > 0
    warm, mw = loss(tiny_params, batch, jax.random.key(0), stage="upp_warmup", deterministic=True)
    assert "loss/action" not in mw
    np.testing.assert_allclose(warm, total - m["loss/action"], rtol=1e-5)


def test_masked_entries_contribute_nothing_to_loss_or_gradient(tiny_policy, tiny_params, tiny_cfg):
    """Absent parts, padded dims and steps past the episode end: neither their values change the
    loss nor does the loss have a gradient with respect to them."""
    batch = tiny_cfg.fake_batch(2)

    def loss_of(state, future, actions):
        obs = dataclasses.replace(batch.obs, state=state)
        b = dataclasses.replace(batch, obs=obs, future_state=future, actions=actions)
        return tiny_policy.loss(tiny_params, b, jax.random.key(0), deterministic=True)[0]

    value_and_grad = jit(jax.value_and_grad(loss_of, argnums=(0, 1, 2)))
    arrays = (batch.obs.state, batch.future_state, batch.actions)
    masks = (batch.obs.state_mask, batch.future_mask, batch.action_mask)
    base, grads = value_and_grad(*arrays)
    for g, mask in zip(grads, masks, strict=True):
        assert not np.asarray(g)[~np.asarray(mask)].any()
        assert np.abs(np.asarray(g)[np.asarray(mask)]).max() > 0
    poisoned = [jnp.where(mask, x, 77.0) for x, mask in zip(arrays, masks, strict=True)]
    np.testing.assert_allclose(value_and_grad(*poisoned)[0], base, rtol=1e-6)


def test_same_seed_same_output(tiny_policy, tiny_params, sample, obs, out):
    again = tiny_policy.init(jax.random.key(0))
    assert all(
        np.array_equal(a, b)
        for a, b in zip(jax.tree.leaves(tiny_params), jax.tree.leaves(again), strict=True)
    )
    twice = sample(again, obs, tiny_policy.init_cache(2), jax.random.key(1))
    np.testing.assert_array_equal(twice.actions, out.actions)
    other = sample(again, obs, tiny_policy.init_cache(2), jax.random.key(2))
    assert not np.allclose(other.actions, out.actions)


@pytest.mark.parametrize("name", ["small", "paper"])
def test_larger_presets_run_abstractly(name):
    """small and the 2.4B paper model trace inference with the contract's shapes (no compute)."""
    cfg = get_config(name)
    policy = HexPolicy(cfg)
    params = policy.abstract_params()
    out = jax.eval_shape(
        policy.sample_actions, params, cfg.fake_obs(1), policy.init_cache(1), jax.random.key(0)
    )
    assert out.actions.shape == (1, 100, cfg.num_parts, cfg.action_dim)
    assert out.actions.dtype == jnp.float32
    assert out.future_states.shape == (1, 50, cfg.num_parts, cfg.state_dim)
    assert out.cache.queries.shape == (1, 3, 8, cfg.vlm.width)
    assert out.routing.moe_out_expert.shape == (1, cfg.num_parts, 51)
