"""WBC training on several local devices: brax PPO (stand, walk) through its own ``pmap`` and
the hexjax compatibility shim, and the AMP trainer (kneel), which must equal its one-device run
(``hexjax.wbc.devices``).

The multi-device runs are this file as a script in a subprocess: the forced host device count must
be in ``XLA_FLAGS`` before JAX starts, and the rest of the test session keeps one device.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from hexjax.errors import ConfigError
from hexjax.wbc import devices

DEVICES = 4


def _child() -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_amp import TOY_AMP, TOY_PPO
    from test_ppo import TINY
    from toy_envs import PointMassReach, VelocityImitation, expert_velocity_pairs

    from hexjax.wbc.amp_train import train_amp
    from hexjax.wbc.ppo import train_ppo

    assert jax.local_device_count() == DEVICES, jax.devices()
    rewards = {}
    train_ppo(PointMassReach(), TINY, lambda step, m: rewards.update({step: m}))
    ppo = {int(k): float(m["eval/episode_reward"]) for k, m in rewards.items()}
    cfg = dataclasses.replace(TOY_AMP, ppo=dataclasses.replace(TOY_PPO, num_timesteps=2 * 1280))
    expert = expert_velocity_pairs(jax.random.PRNGKey(1), 256)
    out = {}
    for name, local in (("one", jax.local_devices()[:1]), ("all", None)):
        result = train_amp(VelocityImitation(), expert, cfg, local_devices=local)
        policy = jax.device_get(result.params[1])
        out[name] = {
            "history": result.history,
            "policy": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(policy)],
            "devices": len(jax.tree.leaves(result.params[1])[0].sharding.device_set),
        }
    print("RESULT " + json.dumps(out | {"ppo": ppo}))


def test_ppo_trains_on_four_devices_and_amp_equals_its_one_device_run():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={DEVICES}"
    ).strip()
    proc = subprocess.run(
        [sys.executable, __file__], env=env, capture_output=True, text=True, timeout=900
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT ") :])
    # brax PPO split its 32 envs over 4 devices and still solved the toy task (test_ppo's bar).
    ppo = {int(k): v for k, v in out["ppo"].items()}
    assert ppo[max(ppo)] > 18.0 and ppo[max(ppo)] > ppo[0] + 10.0, ppo
    assert out["one"]["devices"] == 1 and out["all"]["devices"] == DEVICES  # really spread
    one, many = out["one"]["history"], out["all"]["history"]
    assert len(one) == len(many) == 2
    for a, b in zip(one, many, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-3, abs=1e-5), key
    start = np.concatenate(out["one"]["policy"])
    np.testing.assert_allclose(np.concatenate(out["all"]["policy"]), start, rtol=1e-3, atol=1e-5)


def test_env_batches_that_do_not_split_are_refused_with_the_fix():
    cpu = jax.devices()[0]
    assert devices.env_mesh(8, [cpu]) is None  # one device: nothing to lay out
    with pytest.raises(ConfigError, match="--ppo.num-envs 8"):
        devices.env_mesh(6, [cpu] * 4)


if __name__ == "__main__":
    _child()
