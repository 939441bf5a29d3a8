"""Tiny end-to-end training runs that must beat thresholds.

Both toys make the future states repeat the current state (the UPP must carry each part's state
to its future slots) and condition the actions on the instruction (read through the VLM):
* multimodal (default suite): every chunk is +c_k or -c_k on all driven dims, the sign drawn at
  random, c_k set by the instruction; a fitted flow samples near +-c_k, not at their average 0;
* patterns (slow): every chunk is a fixed sinusoid pattern per instruction.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FAST, jit

from hexjax.vla import HexPolicy, get_config
from hexjax.vla.fake import INSTRUCTIONS
from hexjax.vla.optim import OptimConfig, init_train_state, make_train_step

BATCH, NUM_BATCHES = 8, 32
AMPLITUDES = np.array([0.4, 0.8, 0.6, 1.0])  # c_k per instruction


def toy_config():
    tiny = get_config("tiny")
    return dataclasses.replace(
        tiny,
        state_dim=4,
        action_dim=2,
        vlm=dataclasses.replace(tiny.vlm, image_size=32, max_text_len=8),
        upp=dataclasses.replace(tiny.upp, horizon=4),
        # four (noise, time) draws per sample: steadier flow gradients for the same data
        action=dataclasses.replace(tiny.action, chunk_len=8, noise_repeats=4),
    )


def _with_targets(b, actions):
    future = jnp.broadcast_to(b.obs.state[:, None], b.future_state.shape) * b.future_mask
    return dataclasses.replace(
        b, actions=jnp.asarray(actions, jnp.float32) * b.action_mask, future_state=future
    )


def multimodal_batches(cfg, seeds):
    instruction = np.arange(BATCH) % len(INSTRUCTIONS)  # fake rows cycle through them
    out = []
    for seed in seeds:
        sign = np.random.default_rng(10_000 + seed).choice([-1.0, 1.0], BATCH)
        amp = sign * AMPLITUDES[instruction]
        out.append(_with_targets(cfg.fake_batch(BATCH, seed=seed), amp[:, None, None, None]))
    return out


def pattern_batches(cfg, seeds):
    rng = np.random.default_rng(0)
    n, t, p, da = len(INSTRUCTIONS), cfg.action.chunk_len, cfg.num_parts, cfg.action_dim
    freq = rng.uniform(0.5, 2.0, (n, 1, 1, 1))
    phase = rng.uniform(0, 2 * np.pi, (n, 1, p, da))
    patterns = np.sin(2 * np.pi * freq * (np.arange(t) / t)[None, :, None, None] + phase)
    instruction = np.arange(BATCH) % n
    return [_with_targets(cfg.fake_batch(BATCH, seed=s), patterns[instruction]) for s in seeds]


def train(make_batches, steps):
    cfg = toy_config()
    policy = HexPolicy(cfg)
    lr = 3e-3
    ocfg = OptimConfig(
        vlm_lr=lr,
        upp_lr=lr,
        action_lr=lr,
        min_lr=lr / 10,
        warmup_steps=20,
        upp_warmup_steps=20,
        total_steps=steps,
        upp_stage_steps=0,
    )
    step = make_train_step(policy, ocfg, compiler_options=FAST)
    state = init_train_state(policy.init(jax.random.key(0)), ocfg)
    batches = make_batches(cfg, range(NUM_BATCHES))
    rng = jax.random.key(1)
    history = []
    for i in range(steps):
        state, metrics = step(state, batches[i % NUM_BATCHES], rng)
        history.append(metrics)
    history = jax.tree.map(lambda *x: np.stack(x), *jax.device_get(history))
    return policy, state.params, batches, history


def _zero_prediction_loss(batches, target, mask):
    num = sum(float(jnp.sum(jnp.square(getattr(b, target)) * getattr(b, mask))) for b in batches)
    return num / sum(float(jnp.sum(getattr(b, mask))) for b in batches)


def test_tiny_training_fits_the_modes_of_a_conditional_multimodal_toy():
    policy, params, batches, h = train(multimodal_batches, 300)
    first = {k: v[:5].mean() for k, v in h.items()}
    last = {k: v[-30:].mean() for k, v in h.items()}
    assert np.isfinite(h["loss/total"]).all()
    assert last["loss/action"] < 0.6 * first["loss/action"]
    # in 300 steps the UPP's forecast goes from worse than predicting zero (its initial scale) to
    # better (over parameter seeds 0-3: 0.325-0.329 against 0.333); carrying each part's own
    # state to its future slots takes longer (asserted by the slow test below)
    zero = _zero_prediction_loss(batches, "future_state", "future_mask")
    assert last["loss/state"] < zero < first["loss/state"], (last["loss/state"], zero)
    assert (h["optim/grad_norm"] > 0).all() and h["optim/lr_upp"][-1] < h["optim/lr_upp"][50]

    cfg = policy.config
    sample = jit(policy.sample_actions)
    held_out = multimodal_batches(cfg, range(500, 504))  # new images, states and signs
    means = []
    for j, b in enumerate(held_out):
        for r in range(4):
            out = sample(params, b.obs, policy.init_cache(BATCH), jax.random.key(10 * j + r))
            mask = np.asarray(b.action_mask)
            chunk_mean = (np.asarray(out.actions) * mask).sum((1, 2, 3)) / mask.sum((1, 2, 3))
            means.append(chunk_mean / AMPLITUDES[np.arange(BATCH) % len(INSTRUCTIONS)])
    means = np.concatenate(means)  # +-1 at the modes, 0 at their average
    near_mode = np.mean(np.abs(np.abs(means) - 1.0) < 0.3)
    near_average = np.mean(np.abs(means) < 0.3)
    positive = np.mean(means > 0)
    assert near_mode > 0.6 and near_average < 0.15 and 0.25 < positive < 0.75, (
        near_mode,
        near_average,
        positive,
    )


@pytest.mark.slow
def test_longer_training_samples_the_demonstrated_actions():
    policy, params, _, h = train(pattern_batches, 3000)
    held_out = pattern_batches(policy.config, [999])[0]  # new images and states
    out = jit(policy.sample_actions)(
        params, held_out.obs, policy.init_cache(BATCH), jax.random.key(2)
    )
    mask = held_out.action_mask
    err = float(jnp.sum(jnp.square(out.actions - held_out.actions) * mask) / mask.sum())
    assert err < 0.5 * _zero_prediction_loss([held_out], "actions", "action_mask")
    assert h["loss/state"][-30:].mean() < 0.05
