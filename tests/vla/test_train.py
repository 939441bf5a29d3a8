"""Tiny end-to-end training runs that must beat thresholds.

Toy task: the action chunk is a fixed sinusoid pattern per instruction (the policy must read the
language through the VLM), and the future states repeat the current state (the UPP must carry
each part's state to its future slots).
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

BATCH, NUM_BATCHES = 8, 16


def toy_config():
    tiny = get_config("tiny")
    return dataclasses.replace(
        tiny,
        state_dim=4,
        action_dim=2,
        vlm=dataclasses.replace(tiny.vlm, image_size=32, max_text_len=8),
        upp=dataclasses.replace(tiny.upp, horizon=4),
        action=dataclasses.replace(tiny.action, chunk_len=8),
    )


def toy_batches(cfg, seeds):
    rng = np.random.default_rng(0)
    n_instr, t, p, da = len(INSTRUCTIONS), cfg.action.chunk_len, cfg.num_parts, cfg.action_dim
    freq = rng.uniform(0.5, 2.0, (n_instr, 1, 1, 1))
    phase = rng.uniform(0, 2 * np.pi, (n_instr, 1, p, da))
    patterns = np.sin(2 * np.pi * freq * (np.arange(t) / t)[None, :, None, None] + phase)
    out = []
    for seed in seeds:
        b = cfg.fake_batch(BATCH, seed=seed)
        instruction = np.arange(BATCH) % n_instr  # fake rows cycle through the instructions
        actions = jnp.asarray(patterns[instruction], jnp.float32) * b.action_mask
        future = jnp.broadcast_to(b.obs.state[:, None], b.future_state.shape) * b.future_mask
        out.append(dataclasses.replace(b, actions=actions, future_state=future))
    return out


def train(steps):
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
    batches = toy_batches(cfg, range(NUM_BATCHES))
    rng = jax.random.key(1)
    history = []
    for i in range(steps):
        state, metrics = step(state, batches[i % NUM_BATCHES], rng)
        history.append(metrics)
    history = jax.tree.map(lambda *x: np.stack(x), *jax.device_get(history))
    return policy, state.params, history


def _zero_prediction_loss(batches, target, mask):
    num = sum(float(jnp.sum(jnp.square(getattr(b, target)) * getattr(b, mask))) for b in batches)
    return num / sum(float(jnp.sum(getattr(b, mask))) for b in batches)


def test_tiny_training_beats_thresholds():
    _, _, h = train(300)
    first = {k: v[:5].mean() for k, v in h.items()}
    last = {k: v[-30:].mean() for k, v in h.items()}
    assert np.isfinite(h["loss/total"]).all()
    state_baseline = _zero_prediction_loss(
        toy_batches(toy_config(), range(NUM_BATCHES)), "future_state", "future_mask"
    )
    print(
        {k: (round(float(first[k]), 3), round(float(last[k]), 3)) for k in first},
        "state baseline",
        state_baseline,
    )
    assert last["loss/action"] < 0.6 * first["loss/action"]
    assert last["loss/state"] < 0.9 * state_baseline
    assert last["loss/total"] < 0.3 * first["loss/total"]
    assert (h["optim/grad_norm"] > 0).all() and h["optim/lr_upp"][-1] < h["optim/lr_upp"][50]


@pytest.mark.slow
def test_longer_training_samples_the_demonstrated_actions():
    policy, params, h = train(3000)
    cfg = policy.config
    held_out = toy_batches(cfg, [999])[0]  # new images and states, same instructions
    out = jit(policy.sample_actions)(
        params, held_out.obs, policy.init_cache(BATCH), jax.random.key(2)
    )
    mask = held_out.action_mask
    err = float(jnp.sum(jnp.square(out.actions - held_out.actions) * mask) / mask.sum())
    baseline = _zero_prediction_loss([held_out], "actions", "action_mask")
    print(
        "sample mse",
        err,
        "zero-action baseline",
        baseline,
        "last losses",
        {k: float(v[-30:].mean()) for k, v in h.items() if k.startswith("loss")},
    )
    assert err < 0.5 * baseline
