"""Shared fixtures for the HEX policy tests: one tiny policy, its parameters and its jitted
sampler, built once per session (compiling is most of the cost on a CPU)."""

from __future__ import annotations

import jax
import pytest

from hexjax.vla import HexPolicy, get_config

# Compiling at XLA's lowest backend optimisation level is several times faster on a CPU, and the
# tiny models run about as fast: every jit in these tests uses it.
FAST = {"xla_backend_optimization_level": 0}


def jit(fun, **kwargs):
    return jax.jit(fun, compiler_options=FAST, **kwargs)


@pytest.fixture(scope="session")
def tiny_cfg():
    return get_config("tiny")


@pytest.fixture(scope="session")
def tiny_policy(tiny_cfg):
    return HexPolicy(tiny_cfg)


@pytest.fixture(scope="session")
def tiny_params(tiny_policy):
    return tiny_policy.init(jax.random.key(0))


@pytest.fixture(scope="session")
def sample(tiny_policy):
    """The tiny policy's ``sample_actions``, jitted (``num_steps`` static)."""
    return jit(tiny_policy.sample_actions, static_argnames="num_steps")
