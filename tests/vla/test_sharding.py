"""Data-parallel training equals single-device training (``hexjax.vla.sharding``).

The multi-device check runs this file as a script in a subprocess: the forced host device count
must be in ``XLA_FLAGS`` before JAX starts, and the rest of the test session keeps one device.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

DEVICES = 4
# ATOL = lr / 500: Adam divides each gradient by its own scale, so in an entry whose gradient is
# a sum that nearly cancels, the rounding of another summation order moves it by about lr / 1000
RTOL, ATOL = 1e-5, 2e-6


def _child() -> None:
    """Two training steps of the tiny config on one global batch of 8 rows, three ways:
    unsharded on one device, data-parallel over 4 devices, and 2 x 2 (data x fsdp)."""
    import jax

    from hexjax.vla import HexPolicy, get_config
    from hexjax.vla.optim import OptimConfig, init_train_state, make_train_step
    from hexjax.vla.sharding import (
        make_mesh,
        make_sharded_train_step,
        place_state,
        shard_batch,
        state_shardings,
    )

    assert jax.device_count() == DEVICES, jax.devices()
    cfg = get_config("tiny")
    policy = HexPolicy(cfg)
    # warm-up 1: the first step's learning rate is 0, the second's the peak
    ocfg = OptimConfig(
        vlm_lr=1e-3, upp_lr=1e-3, action_lr=1e-3, warmup_steps=1, upp_warmup_steps=1,
        total_steps=10, upp_stage_steps=0,
    )  # fmt: skip
    params0 = jax.device_get(policy.init(jax.random.key(0)))  # host copy: steps donate
    batch = jax.device_get(cfg.fake_batch(8, seed=3))
    rng = jax.random.key(7)
    fast = {"xla_backend_optimization_level": 0}

    def run(step, state, b):
        losses = []
        for _ in range(2):
            state, metrics = step(state, b, rng)
            losses += [float(metrics["loss/total"]), float(metrics["optim/grad_norm"])]
        return jax.tree.leaves(jax.device_get(state.params)), losses

    ref_step = make_train_step(policy, ocfg, compiler_options=fast)
    ref_state = init_train_state(jax.device_put(params0), ocfg)
    ref_params, ref_losses = run(ref_step, ref_state, batch)
    out = {"ref_losses": ref_losses}
    # Every leaf is compared: none has an exactly zero gradient, whose rounding noise Adam's
    # first steps would scale up to +-lr (a key bias would; Attention has none without QK-norm).
    init = jax.tree.leaves(params0)
    ref = ref_params
    out["moved"] = max(float(np.max(np.abs(a - b))) for a, b in zip(ref, init, strict=True))
    for fsdp, min_size in ((1, 0), (2, 64)):
        mesh = make_mesh(fsdp)
        shardings = state_shardings(policy, ocfg, mesh, min_size=min_size)
        step = make_sharded_train_step(policy, ocfg, mesh, shardings, compiler_options=fast)
        state = place_state(params0, ocfg, shardings)
        gbatch = shard_batch(batch, mesh)
        sharded = sum(len(s.sharding.device_set) > 1 for s in jax.tree.leaves(state.params))
        split = sum(not s.sharding.is_fully_replicated for s in jax.tree.leaves(state.params))
        params, losses = run(step, state, gbatch)
        got = params
        err = [
            float(np.max(np.abs(a - b) / (RTOL * np.abs(b) + ATOL)))
            for a, b in zip(got, ref, strict=True)
        ]
        out[f"fsdp{fsdp}"] = {
            "losses": losses,
            "worst": max(err),
            "leaves_on_devices": sharded,
            "leaves_split": split,
            "batch_rows_per_device": gbatch.actions.addressable_shards[0].data.shape[0],
        }
    print("RESULT " + json.dumps(out))


def test_sharded_step_equals_single_device_step():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={DEVICES}"
    ).strip()
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, __file__], env=env, capture_output=True, text=True, timeout=600
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT ") :])
    assert out["moved"] > 1e-3  # the two steps changed the parameters far beyond the tolerance
    for key, n_split in (("fsdp1", 0), ("fsdp2", None)):
        res = out[key]
        assert res["batch_rows_per_device"] == 8 // DEVICES
        assert res["leaves_on_devices"] > 0
        if n_split == 0:
            assert res["leaves_split"] == 0  # pure data parallelism: params replicated
        else:
            assert res["leaves_split"] > 0  # fsdp: some parameter matrices really split
        # loss and gradient norm of both steps (Adam's first steps ignore the gradient's scale,
        # the gradient norm does not)
        np.testing.assert_allclose(res["losses"], out["ref_losses"], rtol=RTOL)
        assert res["worst"] <= 1.0, (key, res["worst"])  # |a - b| <= rtol |b| + atol everywhere


def test_leaf_spec_splits_the_largest_divisible_dim():
    from jax.sharding import PartitionSpec as P

    from hexjax.vla.sharding import FSDP, leaf_spec

    assert leaf_spec((6, 8), fsdp=1, min_size=0) == P()
    assert leaf_spec((6, 8), fsdp=4, min_size=0) == P(None, FSDP)
    assert leaf_spec((12, 8), fsdp=4, min_size=0) == P(FSDP)
    assert leaf_spec((6, 10), fsdp=4, min_size=0) == P()  # nothing divisible: replicated
    assert leaf_spec((6, 8), fsdp=4, min_size=49) == P()  # too small to be worth a gather


def test_mesh_rejects_an_fsdp_size_that_does_not_divide_the_devices():
    from hexjax.errors import ConfigError
    from hexjax.vla.sharding import make_mesh

    with pytest.raises(ConfigError, match="divide"):
        make_mesh(fsdp=3)
    mesh = make_mesh()
    assert dict(mesh.shape) == {"data": 1, "fsdp": 1}


if __name__ == "__main__":
    _child()
