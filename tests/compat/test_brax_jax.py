"""The ``jax.device_put_replicated`` shim that brax 0.14.2's trainers need on jax >= 0.10."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from hexjax.compat.brax_jax import BRAX_PMAP_AXIS, device_put_replicated


def _tree():
    return {"w": jnp.arange(6.0).reshape(2, 3), "step": jnp.int32(7), "scale": 0.5}


def test_each_device_gets_a_copy_with_pmaps_own_sharding():
    devices = jax.local_devices()
    out = device_put_replicated(_tree(), devices)
    assert out["w"].shape == (len(devices), 2, 3) and out["step"].shape == (len(devices),)
    np.testing.assert_array_equal(np.asarray(out["w"][0]), np.asarray(_tree()["w"]))
    assert int(out["step"][0]) == 7
    again = jax.pmap(lambda t: jax.tree.map(lambda v: v + 1, t), axis_name=BRAX_PMAP_AXIS)(out)
    assert again["w"].sharding == out["w"].sharding


def test_a_pmapped_step_fed_its_own_outputs_compiles_once(caplog):
    """brax's training epoch: first called on the replicated state, then on its own outputs.
    Input shardings that differ between the two calls would compile the epoch twice."""
    step = jax.pmap(lambda t: jax.tree.map(lambda v: v * 2, t), axis_name=BRAX_PMAP_AXIS)
    state = device_put_replicated(_tree(), jax.local_devices())
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        for _ in range(3):
            state = step(state)
        jax.block_until_ready(state)
    compiles = [r for r in caplog.records if "Finished XLA compilation" in r.getMessage()]
    assert len(compiles) == 1, [r.getMessage() for r in compiles]
    assert int(state["step"][0]) == 7 * 8


def test_the_axis_name_is_braxs():
    from brax.training.agents.ppo import train as ppo_train

    assert ppo_train._PMAP_AXIS_NAME == BRAX_PMAP_AXIS
