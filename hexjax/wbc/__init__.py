"""Whole-body controllers: reward terms, AMP, and the PPO / AMP trainers.

The learning pieces here are environment-independent: they take brax ``Env``s and arrays, so they
are tested on toy envs and reused by every humanoid skill.
"""

from hexjax.wbc.amp import (
    ReplayBuffer,
    discriminator_loss,
    gradient_penalty,
    init_feature_stats,
    least_squares_loss,
    make_discriminator,
    mix_rewards,
    normalize_pairs,
    replay_init,
    replay_insert,
    replay_sample,
    style_reward,
    update_feature_stats,
)
from hexjax.wbc.amp_train import AMPConfig, AMPPairWrapper, AMPResult, train_amp
from hexjax.wbc.ppo import PPOConfig, make_network_factory, ppo_train_kwargs, train_ppo
from hexjax.wbc.rewards import TERM_NAMES, RewardConfig, combine_rewards, deepmimic_terms

__all__ = [
    "TERM_NAMES",
    "AMPConfig",
    "AMPPairWrapper",
    "AMPResult",
    "PPOConfig",
    "ReplayBuffer",
    "RewardConfig",
    "combine_rewards",
    "deepmimic_terms",
    "discriminator_loss",
    "gradient_penalty",
    "init_feature_stats",
    "least_squares_loss",
    "make_discriminator",
    "make_network_factory",
    "mix_rewards",
    "normalize_pairs",
    "ppo_train_kwargs",
    "replay_init",
    "replay_insert",
    "replay_sample",
    "style_reward",
    "train_amp",
    "train_ppo",
    "update_feature_stats",
]
