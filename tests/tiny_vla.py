"""Test helpers (not a test module): a tiny untrained HEX policy for rollout and viewer tests.

tests/ is on ``sys.path`` (its conftest.py sits there), so any test imports ``tiny_vla``.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from hexjax import rollout
from hexjax.data.normalize import NormStats
from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS


def stats(robots=("compact",), state_q01=None, state_q99=None) -> NormStats:
    """Statistics that map [-1, 1] onto itself (unless state quantiles are given)."""
    e = len(robots)
    ones = np.ones((e, NUM_PARTS, MAX_PART_STATE_DIM), np.float32)
    return NormStats(
        embodiments=tuple(robots),
        state_q01=-ones if state_q01 is None else state_q01,
        state_q99=ones if state_q99 is None else state_q99,
        action_q01=-np.ones((e, NUM_PARTS, MAX_PART_ACTION_DIM), np.float32),
        action_q99=np.ones((e, NUM_PARTS, MAX_PART_ACTION_DIM), np.float32),
        num_frames=(1,) * e,
    )


def vla(robots=("compact",), **rollout_cfg) -> rollout.VLA:
    """The ``tiny`` config with 32x32 images and a 6-step chunk, freshly initialised."""
    from hexjax.vla import HexPolicy, get_config

    cfg = get_config("tiny")
    cfg = dataclasses.replace(
        cfg,
        vlm=dataclasses.replace(cfg.vlm, image_size=32),
        action=dataclasses.replace(cfg.action, chunk_len=6),
    )
    policy = HexPolicy(cfg)
    config = rollout.RolloutConfig(**rollout_cfg)
    return rollout.VLA(policy, policy.init(jax.random.key(0)), stats(robots), config)
