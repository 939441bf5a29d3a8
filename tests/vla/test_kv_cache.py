"""The action expert's memory K/V cache: ``sample_actions`` projects the VL memory and the UPP
tokens once per observation, and the result equals projecting them inside every flow step."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jit
from flax import nnx

from hexjax.vla import HexPolicy, get_config
from hexjax.vla.action_expert import DiTBlock, JointMemory
from hexjax.vla.flow import euler_sample
from hexjax.vla.layers import sinusoidal
from hexjax.vla.program import executed_dots

TINY = get_config("tiny")


def _variant(gate="paper", use_upp=True):
    return dataclasses.replace(
        TINY, use_upp=use_upp, action=dataclasses.replace(TINY.action, gate=gate)
    )


def uncached_sample_actions(policy, params, obs, cache, rng, *, num_steps=None):
    """``sample_actions`` as it ran before the cache: the action expert gets the raw memories,
    so each block projects them again at every flow step."""
    cfg = policy.config
    model = policy.model(params)
    b, t, flat = obs.batch_size, cfg.action.chunk_len, cfg.num_parts * cfg.action_dim
    vl = model.vlm(obs.image, obs.tokens, obs.token_mask)
    memory, memory_mask = model.memory(vl, cache.push(vl.queries))
    upp = policy._upp(model, obs, memory, memory_mask, None)
    dim_mask = obs.action_dim_mask.reshape(b, 1, flat)

    def velocity(x, lam):
        return model.action(x, lam, obs.embodiment_id, memory, memory_mask, upp.tokens) * dim_mask

    x0 = jax.random.normal(rng, (b, t, flat)) * dim_mask
    actions = euler_sample(velocity, x0, num_steps or cfg.action.flow_steps)
    return actions.reshape(b, t, cfg.num_parts, cfg.action_dim)


# ----- one block, eager ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("gate", "use_upp"), [("paper", True), ("official", True), ("paper", False)]
)
def test_block_with_precomputed_kv_equals_block_with_raw_memory(gate, use_upp):
    cfg = _variant(gate, use_upp)
    block = DiTBlock(cfg, dtype=jnp.float32, rngs=nnx.Rngs(0))
    keys = jax.random.split(jax.random.key(0), 5)
    x = jax.random.normal(keys[0], (2, 5, cfg.action.width))
    temb = jax.random.normal(keys[1], (2, cfg.action.width))
    vl = jax.random.normal(keys[2], (2, 6, cfg.vlm.width))
    mask = jnp.array([[True] * 6, [True, True, False, True, False, True]])
    state = jax.random.normal(keys[3], (2, 7, cfg.upp.width)) if use_upp else None
    raw = block(x, temb, vl, mask, state, None)
    cached = block(x, temb, None, mask, None, None, kv=block.memory_kv(vl, state))
    np.testing.assert_allclose(cached, raw, rtol=1e-6, atol=1e-6)
    assert (block.memory_kv(vl, state).state is None) == (not use_upp)
    # the kv really carries the memory: one projected from another memory changes the output
    other = block.memory_kv(vl + 1.0, None if state is None else state + 1.0)
    assert not np.allclose(block(x, temb, None, mask, None, None, kv=other), raw, atol=1e-3)


@pytest.mark.parametrize("gate", ["paper", "official"])
def test_joint_cross_attention_equals_the_two_attentions(gate):
    """One masked attention over both memories gives both branches' outputs; the VL mask, with
    positions off, still hides them (a mask ignored would change the output far beyond the
    tolerance, as would swapping the branches' masks)."""
    cfg = _variant(gate)
    block = DiTBlock(cfg, dtype=jnp.float32, rngs=nnx.Rngs(1))
    keys = jax.random.split(jax.random.key(1), 4)
    x = jax.random.normal(keys[0], (2, 5, cfg.action.width))
    temb = jax.random.normal(keys[1], (2, cfg.action.width))
    vl = 3.0 * jax.random.normal(keys[2], (2, 6, cfg.vlm.width))
    mask = jnp.array(
        [[True, True, True, False, False, False], [False, True, False, True, False, True]]
    )
    state = jax.random.normal(keys[3], (2, 7, cfg.upp.width))
    separate = block(x, temb, None, mask, None, None, kv=block.memory_kv(vl, state))
    joint_kv = block.memory_kv(vl, state, mask, joint=True)
    assert isinstance(joint_kv, JointMemory) and joint_kv.kv.k.shape[1] == 6 + 7
    joint = block(x, temb, None, mask, None, None, kv=joint_kv)
    np.testing.assert_allclose(joint, separate, rtol=1e-5, atol=1e-5)
    unmasked = block(
        x, temb, None, mask, None, None, kv=block.memory_kv(vl, state, None, joint=True)
    )
    assert not np.allclose(unmasked, separate, atol=1e-3)
    swapped = JointMemory(
        kv=joint_kv.kv,
        mask=joint_kv.mask.reshape(2, -1, 2, 1, 13)[:, :, ::-1].reshape(joint_kv.mask.shape),
    )
    assert not np.allclose(block(x, temb, None, mask, None, None, kv=swapped), separate, atol=1e-3)
    # the no-UPP ablation has one memory: nothing to join
    ablation = DiTBlock(_variant(use_upp=False), dtype=jnp.float32, rngs=nnx.Rngs(1))
    assert not isinstance(ablation.memory_kv(vl, None, mask, joint=True), JointMemory)


def test_expert_with_batched_modulation_equals_blocks_one_by_one(tiny_params):
    """The expert computes every block's AdaLN modulation in one product before the layer loop;
    each block must get its own: the same as running the blocks one by one, each modulating
    itself from the flow time."""
    expert = HexPolicy(TINY).model(tiny_params).action
    b, t, flat = 2, TINY.action.chunk_len, TINY.num_parts * TINY.action_dim
    keys = jax.random.split(jax.random.key(3), 3)
    x = jax.random.normal(keys[0], (b, t, flat))
    lam, ids = jnp.array([0.25, 0.75]), jnp.array([0, 1])
    vl = jax.random.normal(keys[1], (b, 6, TINY.vlm.width))
    mask = jnp.ones((b, 6), bool)
    state = jax.random.normal(keys[2], (b, 7, TINY.upp.width))
    got = expert(x, lam, ids, vl, mask, state)

    step = expert.time_step(lam)
    temb = expert.time_out(jax.nn.silu(expert.time_in(sinusoidal(step, 256))))
    w = TINY.action.width
    tau = jnp.broadcast_to(sinusoidal(step, w)[:, None], (b, t, w))
    h = expert.enc1(x, ids)
    h = jax.nn.swish(expert.enc2(jnp.concatenate([h, tau], -1), ids))
    h = expert.enc3(h, ids) + expert.pos_embed[...][:t]
    graphdef, stacked = nnx.split(expert.blocks)
    for i in range(TINY.action.num_blocks):
        block = nnx.merge(graphdef, jax.tree.map(lambda a, i=i: a[i], stacked))
        h = block(h, temb, vl, mask, state, None)  # mod=None: the block modulates itself
    shift, scale = jnp.split(expert.out_ada(jax.nn.silu(temb)), 2, axis=-1)
    h = expert.proj_out(expert.norm_out(h) * (1 + scale[:, None]) + shift[:, None])
    want = expert.dec2(jax.nn.relu(expert.dec1(h, ids)), ids)
    assert TINY.action.num_blocks >= 2
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


# ----- the whole sampler ----------------------------------------------------------------------


def test_cached_sampler_equals_uncached(sample, tiny_policy, tiny_params):
    obs = TINY.fake_obs(2)
    cache = tiny_policy.init_cache(2)
    reference = jit(
        functools.partial(uncached_sample_actions, tiny_policy), static_argnames="num_steps"
    )
    for steps in (1, 3):
        got = sample(tiny_params, obs, cache, jax.random.key(7), num_steps=steps).actions
        want = reference(tiny_params, obs, cache, jax.random.key(7), num_steps=steps)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # a tolerance the check could fail: another rng moves the actions far beyond it
    other = reference(tiny_params, obs, cache, jax.random.key(8), num_steps=3)
    assert np.abs(np.asarray(got - other)).max() > 1e-2


def _unrolled(cfg):
    """``cfg`` with the Euler loop and every layer stack written out."""
    unrolled = cfg.written_out()
    assert unrolled.vlm.unroll_layers and unrolled.action.unroll_flow
    assert unrolled.action.unroll_layers and unrolled.written_out(False) == cfg
    return unrolled


def test_unrolled_sampler_equals_the_looped_one(sample, tiny_policy, tiny_params):
    """``action.unroll_flow`` and the ``unroll_layers`` switches change the program, not the
    numbers; written out, the compiled program has no loop left."""
    unrolled = jit(HexPolicy(_unrolled(TINY)).sample_actions, static_argnames="num_steps")
    obs, cache = TINY.fake_obs(2), tiny_policy.init_cache(2)
    got = unrolled(tiny_params, obs, cache, jax.random.key(7), num_steps=3).actions
    want = sample(tiny_params, obs, cache, jax.random.key(7), num_steps=3).actions
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)

    def loops(fn):  # the model's loops; on a CPU the random number generator has one too
        hlo = fn.lower(tiny_params, obs, cache, jax.random.key(7), num_steps=3).compile()
        lines = hlo.as_text().splitlines()
        return sum(" while(" in line and "jit(_uniform)" not in line for line in lines)

    assert loops(sample) == 2  # the Euler loop and the DiT blocks in it (the tiny VLM has one
    #                           layer per stack, and XLA drops one-trip loops)
    assert loops(unrolled) == 0


def test_joint_cross_attention_sampler_equals_the_default(sample, tiny_policy, tiny_params):
    """``action.joint_cross_attention`` keeps the parameters and the numbers, masking included
    (the history cache is empty at an episode's start, so the VL memory's past frames are off),
    with the loops as scans or written out, and takes two attention products (logits, weighted
    values) off every block and flow step."""
    joint_cfg = dataclasses.replace(
        TINY, action=dataclasses.replace(TINY.action, joint_cross_attention=True)
    )
    joint_policy = HexPolicy(joint_cfg)
    obs, cache = TINY.fake_obs(2), tiny_policy.init_cache(2)
    model = tiny_policy.model(tiny_params)
    vl = model.vlm(obs.image, obs.tokens, obs.token_mask)
    _, memory_mask = model.memory(vl, cache.push(vl.queries))
    assert not bool(memory_mask.all()) and bool(memory_mask.any(axis=1).all())
    joint = jit(joint_policy.sample_actions, static_argnames="num_steps")
    got = joint(tiny_params, obs, cache, jax.random.key(7), num_steps=3).actions
    want = sample(tiny_params, obs, cache, jax.random.key(7), num_steps=3).actions
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    written_out = jit(HexPolicy(_unrolled(joint_cfg)).sample_actions, static_argnames="num_steps")
    got = written_out(tiny_params, obs, cache, jax.random.key(7), num_steps=3).actions
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)

    def dots(policy, steps):
        fn = functools.partial(policy.sample_actions, num_steps=steps)
        jaxpr = jax.make_jaxpr(fn)(tiny_params, obs, cache, jax.random.key(0))
        return executed_dots(jaxpr.jaxpr)

    saved = 2 * TINY.action.num_blocks
    assert dots(tiny_policy, 3) - dots(joint_policy, 3) == 3 * saved
    assert dots(tiny_policy, 1) - dots(joint_policy, 1) == saved


# ----- how often the memories are projected ---------------------------------------------------


def _memory_shapes(policy, params, obs, cache):
    def memories(params):
        model = policy.model(params)
        vl = model.vlm(obs.image, obs.tokens, obs.token_mask)
        memory, mask = model.memory(vl, cache.push(vl.queries))
        return memory, policy._upp(model, obs, memory, mask, None).tokens

    return {tuple(x.shape) for x in jax.tree.leaves(jax.eval_shape(memories, params))}


@pytest.mark.parametrize("use_upp", [True, False])
def test_memory_projections_do_not_scale_with_flow_steps(use_upp):
    """Traced (not compiled): the dots on memory-shaped operands executed per call. Cached, a
    fixed number whatever the steps; uncached, one (fused K and V) projection x cross-attentions
    x blocks more for every extra step. Removing the cache makes the first assertion fail."""
    policy = HexPolicy(_variant(use_upp=use_upp))
    params, obs = policy.abstract_params(), policy.config.fake_obs(1)
    cache = policy.init_cache(1)
    shapes = _memory_shapes(policy, params, obs, cache)
    assert len(shapes) == (2 if use_upp else 1)

    def count(fn, steps, only=shapes):
        jaxpr = jax.make_jaxpr(functools.partial(fn, num_steps=steps))(
            params, obs, cache, jax.random.key(0)
        )
        return executed_dots(jaxpr.jaxpr, only)

    cached = policy.sample_actions
    uncached = functools.partial(uncached_sample_actions, policy)
    assert count(cached, 2) == count(cached, 5) > 0
    attentions = 2 if use_upp else 1
    per_step = attentions * policy.config.action.num_blocks
    assert count(uncached, 5) - count(uncached, 2) == 3 * per_step
    # ... and the cache projects each memory once: one K-and-V dot for all blocks together
    assert count(cached, 2) == count(uncached, 2) - 2 * per_step + attentions
    # the counter does see the flow loop: the expert's other dots grow with the steps
    assert count(cached, 5, None) - count(cached, 2, None) > 3 * per_step


def test_what_depends_on_the_flow_time_alone_is_computed_before_the_loop(tiny_params):
    """``sample_actions`` computes the time conditioning of all its Euler steps in one batch:
    each extra step adds the dots of one expert call given ``time`` (and ``kv``), not those of
    the time embedding and the AdaLN modulations, and given ``time`` a call equals one without."""
    policy = HexPolicy(TINY)
    expert = policy.model(tiny_params).action
    b, t, flat = 1, TINY.action.chunk_len, TINY.num_parts * TINY.action_dim
    keys = jax.random.split(jax.random.key(5), 3)
    x, lam, ids = jax.random.normal(keys[0], (b, t, flat)), jnp.array([0.5]), jnp.array([0])
    vl = jax.random.normal(keys[1], (b, 6, TINY.vlm.width))
    mask = jnp.ones((b, 6), bool)
    kv = expert.memory_kv(vl, jax.random.normal(keys[2], (b, 7, TINY.upp.width)))
    time = expert.time_conditioning(lam)

    def dots(fn, *args):
        return executed_dots(jax.make_jaxpr(fn)(*args).jaxpr)

    def one_step(x, time=None):
        return expert(x, lam, ids, None, mask, None, kv=kv, time=time)

    given, inline = dots(one_step, x, time), dots(one_step, x)
    assert inline > given  # the time embedding and the modulations are dots of their own
    np.testing.assert_allclose(one_step(x, time), one_step(x), rtol=1e-6, atol=1e-6)
    obs, cache = TINY.fake_obs(b), policy.init_cache(b)

    def sampled(steps):
        fn = functools.partial(policy.sample_actions, num_steps=steps)
        return dots(fn, tiny_params, obs, cache, jax.random.key(0))

    assert sampled(5) - sampled(2) == 3 * given
