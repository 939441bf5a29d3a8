"""UPP, action expert and VLM in isolation (small modules, eager)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from hexjax.errors import ConfigError
from hexjax.vla import HexPolicy, TransformerVLM, VLMBackbone, get_config
from hexjax.vla.action_expert import ActionExpert, DiTBlock
from hexjax.vla.upp import UPP

TINY = get_config("tiny")


def _upp(cfg=TINY):
    return UPP(cfg, rngs=nnx.Rngs(0))


def _memory(cfg, b=2):
    mem = jax.random.normal(jax.random.key(5), (b, 6, cfg.vlm.width))
    return mem, jnp.ones((b, 6), bool)


def _upp_out(upp, obs, cfg=TINY):
    return upp(obs.state, obs.state_mask, obs.part_present, obs.embodiment_id, *_memory(cfg))


def test_absent_parts_get_the_missing_part_token():
    upp, obs = _upp(), TINY.fake_obs(2)
    absent = ~obs.part_present
    assert absent.any()
    latents = upp.part_latents(obs.state, obs.state_mask, obs.part_present, obs.embodiment_id)
    missing = upp.missing_part[...]
    np.testing.assert_allclose(latents[absent], jnp.broadcast_to(missing, latents[absent].shape))
    assert not np.isclose(latents[~absent], missing, atol=1e-6).all(axis=-1).any()
    # whatever an absent part's (or a padded dim's) state holds changes nothing
    noisy = dataclasses.replace(obs, state=jnp.where(obs.state_mask, obs.state, 9.0))
    np.testing.assert_allclose(
        _upp_out(upp, obs).tokens, _upp_out(upp, noisy).tokens, rtol=1e-5, atol=1e-5
    )


def test_state_banks_are_per_embodiment():
    upp, obs = _upp(), TINY.fake_obs(2)
    other = dataclasses.replace(obs, embodiment_id=jnp.array([2, 1]))  # row 0: same layout
    a, b = _upp_out(upp, obs), _upp_out(upp, other)
    assert not np.allclose(a.future_states[0], b.future_states[0])
    np.testing.assert_allclose(a.future_states[1], b.future_states[1], rtol=1e-5, atol=1e-6)


def test_release_horizon_convention_forecasts_one_step_less():
    cfg = dataclasses.replace(
        TINY, upp=dataclasses.replace(TINY.upp, horizon_convention="official")
    )
    out = _upp_out(_upp(cfg), cfg.fake_obs(2), cfg)
    assert out.future_states.shape[1] == 49 and out.routing.moe_in_expert.shape[-1] == 50
    assert out.tokens.shape[1] == cfg.num_parts * 50


@pytest.mark.parametrize("gate", ["paper", "official"])
def test_gated_fusion(gate):
    cfg = dataclasses.replace(TINY, action=dataclasses.replace(TINY.action, gate=gate))
    block = DiTBlock(cfg, dtype=jnp.float32, rngs=nnx.Rngs(0))
    w, t = cfg.action.width, 5
    h_vl, h_p, xn = (
        jax.random.normal(k, (2, t, w)) for k in jax.random.split(jax.random.key(0), 3)
    )
    fused, g = block.fuse(h_vl, h_p, xn)
    np.testing.assert_allclose(fused, h_vl + g * h_p, rtol=1e-6)  # F = h_vl + g * h_p
    if gate == "paper":  # per-channel sigmoid gate
        assert g.shape == (2, t, w) and ((0 < g) & (g < 1)).all()
    else:  # one gate per token, ramped over the chunk: the first step takes no state branch
        assert g.shape == (2, t, 1)
        np.testing.assert_allclose(g[:, 0], 0.0)
        assert (g[:, 1:] > 0).all() and (g <= jnp.linspace(0, 1, t)[None, :, None] + 1e-6).all()


def test_action_expert_velocity_shape_and_time_buckets():
    expert = ActionExpert(TINY, rngs=nnx.Rngs(0))
    np.testing.assert_array_equal(
        expert.time_step(jnp.array([0.0, 0.0004, 0.5, 0.9999])), [0, 0, 500, 999]
    )
    t, flat = TINY.action.chunk_len, TINY.num_parts * TINY.action_dim
    mem, mask = _memory(TINY)
    state = jnp.ones((2, 7, TINY.upp.width))
    v = expert(jnp.zeros((2, t, flat)), jnp.array([0.1, 0.7]), jnp.array([0, 3]), mem, mask, state)
    assert v.shape == (2, t, flat) and v.dtype == jnp.float32


class ConstantVLM(nnx.Module):
    """A stand-in backbone: anything with this shape of output can be plugged in."""

    def __init__(self, cfg, *, dtype, remat, rngs):
        self.width, self.num_query_tokens = cfg.width, cfg.num_query_tokens
        self.bias = nnx.Param(jnp.zeros((cfg.width,)))

    def __call__(self, image, tokens, token_mask, *, key=None):
        from hexjax.vla.vlm import VLMOutput

        b, n = tokens.shape
        feats = jnp.broadcast_to(self.bias[...], (b, n, self.width))
        return VLMOutput(
            features=feats,
            mask=token_mask,
            queries=jnp.zeros((b, self.num_query_tokens, self.width)),
        )


def test_a_vlm_can_be_plugged_behind_the_interface():
    assert isinstance(TransformerVLM(TINY.vlm, rngs=nnx.Rngs(0)), VLMBackbone)
    policy = HexPolicy(TINY, vlm_factory=ConstantVLM)
    params = policy.abstract_params()
    assert set(params["vlm"]) == {"bias"}
    out = jax.eval_shape(
        policy.sample_actions, params, TINY.fake_obs(1), policy.init_cache(1), jax.random.key(0)
    )
    assert out.actions.shape == (1, TINY.action.chunk_len, TINY.num_parts, TINY.action_dim)

    def wrong_width(cfg, **kw):
        return ConstantVLM(dataclasses.replace(cfg, width=cfg.width * 2), **kw)

    with pytest.raises(ConfigError, match="width"):
        HexPolicy(TINY, vlm_factory=wrong_width).abstract_params()


def test_wrong_image_size_is_refused():
    vlm = TransformerVLM(TINY.vlm, rngs=nnx.Rngs(0))
    tokens = jnp.ones((1, 4), jnp.int32)
    with pytest.raises(ConfigError, match="image_size"):
        vlm(jnp.zeros((1, 64, 64, 3), jnp.uint8), tokens, tokens > 0)
