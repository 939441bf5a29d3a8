"""The DiT blocks as fused Pallas kernels (``action.kernel = "pallas"``): the same velocity as
XLA's blocks (here in Pallas' interpreter), and kernels that lower to Triton for an H100."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jit
from jax.experimental import pallas as pl

from hexjax.errors import ConfigError
from hexjax.vla import HexPolicy, fused_dit, get_config
from hexjax.vla.fused_dit import FusedMemory
from hexjax.vla.program import executed_dots

TINY = get_config("tiny")
# jax 0.11 warns that its Triton backend is to give way to Mosaic GPU (see hexjax.vla.fused_dit)
pytestmark = pytest.mark.filterwarnings("ignore:The Pallas Triton backend:DeprecationWarning")


def _config(gate="paper", use_upp=True, kernel="xla", **action):
    action = dataclasses.replace(TINY.action, gate=gate, kernel=kernel, **action)
    return dataclasses.replace(TINY, use_upp=use_upp, action=action)


def _velocity(policy, params, x, lam, ids, vl, mask, state):
    """The action expert's velocity as ``sample_actions`` calls it: memories and time
    conditioning computed first, the blocks given them."""
    expert = policy.model(params).action
    kv = expert.memory_kv(vl, state, mask)
    time = expert.time_conditioning(lam)
    return expert(x, lam, ids, None, mask, None, kv=kv, time=time)


@pytest.mark.parametrize(
    ("gate", "use_upp", "split"), [("paper", True, 4), ("official", True, 2), ("paper", False, 1)]
)
def test_fused_blocks_give_the_velocity_of_xla_blocks(gate, use_upp, split, monkeypatch):
    """Every parameter is perturbed (biases, norms and gate included, which start at 0 or 1), the
    VL memory has masked positions and the UPP memory a length that pads to the key step, and
    the chunk (100 tokens) pads to 128 rows: the fused blocks must still give XLA's velocity,
    with the FFN split over 2 programs per row block (tiny's most) or in one. The VL mask must
    reach the kernels: with every position on, the velocity changes."""
    assert fused_dit.split_count(TINY.action.mlp_dim, split) == min(split, 2)
    cfg = _config(gate, use_upp)
    policy = HexPolicy(cfg)
    params = policy.init(jax.random.key(0))
    rng = np.random.default_rng(0)  # host draws: one XLA random kernel per shape costs seconds
    params = jax.tree.map(lambda p: p + 0.1 * rng.standard_normal(p.shape, np.float32), params)
    b, t, flat = 2, cfg.action.chunk_len, cfg.num_parts * cfg.action_dim
    x = rng.standard_normal((b, t, flat), np.float32)
    lam, ids = jnp.array([0.0, 0.5]), jnp.array([0, 1])
    vl = rng.standard_normal((b, 6, cfg.vlm.width), np.float32)
    mask = jnp.array([[True] * 6, [True, False, True, False, False, True]])
    state = rng.standard_normal((b, 7, cfg.upp.width), np.float32) if use_upp else None

    want = jit(functools.partial(_velocity, policy))(params, x, lam, ids, vl, mask, state)
    # the gate kernel's columns per program: two programs for tiny's 64 columns
    monkeypatch.setattr(fused_dit, "COLS", 32)
    fused_cfg = _config(gate, use_upp, kernel="pallas", kernel_split=split)
    fused_policy = HexPolicy(fused_cfg)
    fused = jit(functools.partial(_velocity, fused_policy))
    got = fused(params, x, lam, ids, vl, mask, state)
    assert got.shape == want.shape == (b, t, flat)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)
    unmasked = fused(params, x, lam, ids, vl, jnp.ones_like(mask), state)
    assert not np.allclose(unmasked[1], got[1], atol=1e-3)

    expert = fused_policy.model(params).action
    kv = expert.memory_kv(vl, state, mask)
    assert isinstance(kv, FusedMemory) and kv.vl_k.shape[2] % 64 == 0
    with pytest.raises(ValueError, match="inference only"):
        expert(x, lam, ids, None, mask, None, kv=kv, key=jax.random.key(0))


@pytest.mark.parametrize("gate", ["paper", "official"])
def test_fused_blocks_lower_to_triton_for_an_h100(gate):
    """The whole bfloat16 sampler lowers for an H100 on this CPU (an abstract GPU target), five
    Triton kernels per block, and so does a vmap of it (a fourth grid axis, which Triton folds
    into its three): a primitive or shape that Pallas' Triton backend cannot lower fails here
    rather than on the GPU machine."""
    cfg = _config(gate, kernel="pallas")
    cfg = dataclasses.replace(cfg, compute_dtype="bfloat16")
    policy = HexPolicy(cfg)
    params = policy.abstract_params()
    obs = jax.eval_shape(lambda: cfg.fake_obs(1))
    cache = jax.eval_shape(lambda: policy.init_cache(1))
    key = jax.eval_shape(lambda: jax.random.key(0))
    batched = jax.vmap(policy.sample_actions, in_axes=(None, 0, 0, 0))
    two = [
        jax.tree.map(lambda a: jax.ShapeDtypeStruct((2, *a.shape), a.dtype), t)
        for t in (obs, cache, key)
    ]
    kernels = 5 * cfg.action.num_blocks
    with jax.sharding.use_abstract_mesh(fused_dit.h100_mesh()):
        for fn, args in ((policy.sample_actions, (obs, cache, key)), (batched, two)):
            traced = jax.jit(fn).trace(params, *args)
            text = traced.lower(lowering_platforms=("cuda",)).as_text()
            assert text.count("__gpu$xla.gpu.triton") == kernels


def test_a_pallas_kernel_counts_as_one_product():
    """``executed_dots`` is the bench's launch count: a kernel is one, whatever it multiplies."""

    def kernel(x_ref, o_ref):
        o_ref[...] = jnp.dot(jnp.dot(x_ref[...], x_ref[...]), x_ref[...])

    def program(x):
        y = pl.pallas_call(kernel, out_shape=jax.ShapeDtypeStruct(x.shape, x.dtype), interpret=True)
        return jnp.dot(y(x), x)

    assert executed_dots(jax.make_jaxpr(program)(jnp.ones((16, 16))).jaxpr) == 2


def test_fused_kernel_refuses_what_it_cannot_run():
    with pytest.raises(ConfigError, match="joint_cross_attention"):
        _config(kernel="pallas", joint_cross_attention=True)
    with pytest.raises(ConfigError, match="power of two from 16 to 256.*'xla'"):
        _config(kernel="pallas", width=48)
    with pytest.raises(ConfigError, match="power of two from 16 to 256"):
        _config(kernel="pallas", width=512)  # the gate's (w, w) operand would not fit
    with pytest.raises(ConfigError, match="mlp_dim .* multiple of 64"):
        _config(kernel="pallas", mlp_dim=96)
    with pytest.raises(ConfigError, match="power of two"):
        _config(kernel="pallas", head_dim=24)
