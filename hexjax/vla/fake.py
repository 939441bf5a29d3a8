"""Deterministic fake inputs of a config's shapes, for tests and benchmarks (openpi's fake_obs).

Rows alternate between two example embodiment layouts so every fake batch mixes embodiments:
even embodiment ids have every part but the head (arms and hands with position + velocity, legs,
waist, IMU in ``others``) and drive arms, hands, legs and waist; odd ids have no hands and no head
and drive the arms only (as the Humanoid Everyday robots, whose actions are upper-body only).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from hexjax.embodiment.parts import PART_INDEX
from hexjax.vla.batch import Batch, Observation
from hexjax.vla.config import HexConfig
from hexjax.vla.tokenizer import ByteTokenizer

# part -> (state dims, action dims) per example layout; missing parts are absent
_LAYOUTS = (
    {
        "left_arm": (14, 7),
        "right_arm": (14, 7),
        "left_hand": (14, 7),
        "right_hand": (14, 7),
        "left_leg": (12, 6),
        "right_leg": (12, 6),
        "waist": (6, 3),
        "others": (9, 0),
    },
    {
        "left_arm": (14, 7),
        "right_arm": (14, 7),
        "left_leg": (10, 0),
        "right_leg": (10, 0),
        "waist": (2, 0),
        "others": (9, 0),
    },
)
INSTRUCTIONS = (
    "pour water into the cup the person points at",
    "carry the box",
    "pick up the blocks and put them in the box",
    "tidy the table",
)


def layout_masks(cfg: HexConfig, embodiment_ids: np.ndarray):
    """(part_present (B, P), state_mask (B, P, Ds), action_dim_mask (B, P, Da)) of the layouts."""
    b = len(embodiment_ids)
    present = np.zeros((b, cfg.num_parts), bool)
    state_mask = np.zeros((b, cfg.num_parts, cfg.state_dim), bool)
    action_mask = np.zeros((b, cfg.num_parts, cfg.action_dim), bool)
    for row, emb in enumerate(embodiment_ids):
        for part, (ds, da) in _LAYOUTS[int(emb) % 2].items():
            i = PART_INDEX[part]
            if i >= cfg.num_parts:
                continue
            present[row, i] = True
            state_mask[row, i, : min(ds, cfg.state_dim)] = True
            action_mask[row, i, : min(da, cfg.action_dim)] = True
    return present, state_mask, action_mask


def _obs(cfg: HexConfig, batch_size: int, rng: np.random.Generator) -> Observation:
    emb = (np.arange(batch_size) % cfg.num_embodiments).astype(np.int32)
    present, state_mask, action_dim_mask = layout_masks(cfg, emb)
    size = cfg.vlm.image_size
    tokens, token_mask = ByteTokenizer(cfg.vlm.max_text_len).encode(
        [INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(batch_size)]
    )
    state = rng.uniform(-1, 1, (batch_size, cfg.num_parts, cfg.state_dim)).astype(np.float32)
    return Observation(
        image=jnp.asarray(rng.integers(0, 256, (batch_size, size, size, 3), np.uint8)),
        tokens=jnp.asarray(tokens),
        token_mask=jnp.asarray(token_mask),
        state=jnp.asarray(state * state_mask),
        state_mask=jnp.asarray(state_mask),
        part_present=jnp.asarray(present),
        embodiment_id=jnp.asarray(emb),
        action_dim_mask=jnp.asarray(action_dim_mask),
    )


def fake_obs(cfg: HexConfig, batch_size: int = 1, seed: int = 0) -> Observation:
    return _obs(cfg, batch_size, np.random.default_rng(seed))


def fake_batch(cfg: HexConfig, batch_size: int = 2, seed: int = 0) -> Batch:
    """Row 0 starts its episode (no valid history); the last row's episode ends mid-chunk."""
    rng = np.random.default_rng(seed)
    obs = _obs(cfg, batch_size, rng)
    k, t, h, size = cfg.history, cfg.action.chunk_len, cfg.upp.horizon, cfg.vlm.image_size
    history_valid = np.ones((batch_size, k), bool)
    history_valid[0] = False
    steps_left = np.full((batch_size,), max(t, h))
    steps_left[-1] = max(1, min(t, h) * 3 // 5)
    a_time = np.arange(t)[None] < steps_left[:, None]  # (B, T)
    s_time = np.arange(h)[None] < steps_left[:, None]  # (B, H)
    dim_mask = np.asarray(obs.action_dim_mask)
    state_mask = np.asarray(obs.state_mask)
    action_mask = a_time[:, :, None, None] & dim_mask[:, None]
    future_mask = s_time[:, :, None, None] & state_mask[:, None]
    actions = rng.uniform(-1, 1, action_mask.shape).astype(np.float32) * action_mask
    future = rng.uniform(-1, 1, future_mask.shape).astype(np.float32) * future_mask
    return Batch(
        obs=obs,
        history_image=jnp.asarray(rng.integers(0, 256, (batch_size, k, size, size, 3), np.uint8)),
        history_valid=jnp.asarray(history_valid),
        actions=jnp.asarray(actions),
        action_mask=jnp.asarray(action_mask),
        future_state=jnp.asarray(future),
        future_mask=jnp.asarray(future_mask),
    )
