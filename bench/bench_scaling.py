"""Scaling over the GPUs of one host: VLA training samples/s and WBC PPO env steps/s, 1 vs N.

For each device count ``n`` in ``--devices`` (default: 1 and every local device):

* VLA: the data-parallel training step (``hexjax.vla.sharding``, a ``(data, fsdp)`` mesh over
  the first ``n`` devices, ``--fsdp`` to shard parameters too) on a global batch of
  ``--per-device-batch x n`` rows, bf16 compute: median step time and samples/s;
* WBC: brax PPO on a skill's training env (``max_devices_per_host=n``, ``--envs-per-device x n``
  envs), one training epoch between two evaluations: brax's ``training/sps``.

Scaling efficiency = rate(n) / (n x rate(1)). Weak scaling (the per-device work is fixed), as a
user adding GPUs to a run would see it.

    python bench/bench_scaling.py --json $OUT/scaling.json                  # on a multi-GPU host
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python bench/bench_scaling.py \
        --config tiny --per-device-batch 2 --envs-per-device 8 --epoch-steps 2048  # CPU check
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time

import jax
import tyro
from rich.console import Console
from rich.table import Table

from hexjax.vla import HexPolicy, get_config
from hexjax.vla.optim import OptimConfig
from hexjax.vla.sharding import make_mesh, make_sharded_train_step, place_state, shard_batch
from hexjax.vla.sharding import state_shardings as vla_shardings


@dataclasses.dataclass(frozen=True)
class Args:
    devices: tuple[int, ...] | None = None  # device counts to time (default: 1 and all)
    config: str = "small"  # VLA preset
    fsdp: int = 1
    per_device_batch: int = 16
    iters: int = 5
    skill: str = "walk"  # WBC skill whose training env PPO runs ("" skips the WBC rows)
    robot: str = "compact"
    envs_per_device: int = 2048
    epoch_steps: int = 4_000_000  # env steps of the timed PPO epoch (at every device count)
    json: str | None = None


def vla_rate(args: Args, n: int) -> dict:
    cfg = dataclasses.replace(get_config(args.config), compute_dtype="bfloat16")
    policy = HexPolicy(cfg)
    ocfg = OptimConfig(total_steps=1_000_000, upp_stage_steps=0)
    mesh = make_mesh(args.fsdp if n % args.fsdp == 0 else 1, jax.devices()[:n])
    shardings = vla_shardings(policy, ocfg, mesh)
    step = make_sharded_train_step(policy, ocfg, mesh, shardings)
    state = place_state(policy.init(jax.random.key(0)), ocfg, shardings)
    batch = shard_batch(jax.device_get(cfg.fake_batch(args.per_device_batch * n)), mesh)
    rng = jax.random.key(1)
    times = []
    for i in range(args.iters + 2):  # two warm-up steps (the first compiles)
        t0 = time.perf_counter()
        state, metrics = step(state, batch, rng)
        jax.block_until_ready(metrics)
        if i >= 2:
            times.append(time.perf_counter() - t0)
    step_s = statistics.median(times)
    return {"what": f"VLA {args.config} train step", "devices": n,
            "global_batch": args.per_device_batch * n, "step_s": step_s,
            "rate": args.per_device_batch * n / step_s, "unit": "samples/s"}  # fmt: skip


def wbc_rate(args: Args, n: int) -> dict:
    from hexjax import embodiment
    from hexjax.wbc.ppo import train_ppo
    from hexjax.wbc.skills import registry

    emb = embodiment.load(args.robot)
    cfg = registry.default_config(args.skill)
    env = registry.make_env(emb, cfg, registry.load_motions(emb, cfg))
    envs = args.envs_per_device * n
    ppo = dataclasses.replace(
        cfg.ppo,
        num_envs=envs,
        batch_size=envs // 8,
        num_minibatches=8,
        num_timesteps=args.epoch_steps,
        num_evals=2,  # brax reports training/sps after the one epoch between two evaluations
        num_eval_envs=n * 8,
        episode_length=50,
    )
    seen = {}
    train_ppo(env, ppo, lambda step, m: seen.update(m), max_devices_per_host=n)
    return {"what": f"WBC {args.robot} {args.skill} PPO", "devices": n, "envs": envs,
            "rate": float(seen["training/sps"]), "unit": "env steps/s"}  # fmt: skip


def main(args: Args) -> list[dict]:
    counts = args.devices or tuple(sorted({1, jax.local_device_count()}))
    rows = []
    measures = [vla_rate] + ([wbc_rate] if args.skill else [])
    for measure in measures:
        base = None
        for n in counts:
            row = measure(args, n) | {"card": jax.devices()[0].device_kind}
            base = row["rate"] if n == 1 else base
            row["efficiency"] = None if base is None else row["rate"] / (n * base)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump(rows, f, indent=2)
    table = Table(title=f"scaling on {rows[0]['card']}")
    for col in ("what", "devices", "rate", "efficiency"):
        table.add_column(col, justify="right")
    for r in rows:
        eff = "-" if r["efficiency"] is None else f"{r['efficiency']:.2f}"
        table.add_row(r["what"], str(r["devices"]), f"{r['rate']:,.1f} {r['unit']}", eff)
    Console().print(table)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
