"""Scripted-expert success per task, robot and variant, at a large batch; JSON to $OUT.

    python bench/bench_experts.py --envs 256 --out $OUT/experts.json
    python bench/bench_experts.py --tasks pour --robots compact wheeled
    python bench/bench_experts.py --controllers 'ckpts/{robot}' --variants default

Every (task, robot) pair the registry supports, every variant (``--variants default`` for the
seen setting only). Each row also lists its episodes one by one (``episodes``: success, fall,
furthest stage, the expert's last phase), so runs of one seed on two backends compare episode by
episode. The camera is off: success does not depend on it. The legs run on the
kinematic base unless ``--controllers`` names the released whole-body controllers (``{robot}`` is
replaced by the robot's name); pairs whose robot has no such folder are left out.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def _episodes(final, records, ctrl_dt: float) -> dict[str, list]:
    """Per episode, in env order (the same seed and batch give the same episodes on any
    backend): success and fall (0/1), the furthest task stage, the expert's last phase, and the
    time its root first dropped below half its starting height (s; null if it never did)."""
    import numpy as np

    z = np.asarray(records["qpos"][:, :, 2])  # (T, B) root height
    low = z < 0.5 * z[:1]
    low_s = [float((np.argmax(col) + 1) * ctrl_dt) if col.any() else None for col in low.T]
    return dict(
        success=np.asarray(final.info["task"].success).astype(int).tolist(),
        fell=np.asarray(final.done).astype(int).tolist(),
        stage=np.asarray(records["stage"]).max(axis=0).astype(int).tolist(),
        phase=np.asarray(records["expert_phase"][-1]).astype(int).tolist(),
        root_low_s=low_s,
    )


def main() -> None:
    import jax

    from hexjax.sim.tasks import experts, registry
    from hexjax.sim.tasks.base import TaskConfig

    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--tasks", nargs="*", default=registry.names())
    parser.add_argument("--robots", nargs="*", default=None)
    parser.add_argument("--variants", nargs="*", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controllers", default=None, help="e.g. 'ckpts/{robot}'")
    parser.add_argument("--out", default=os.path.join(os.environ.get("OUT", "."), "experts.json"))
    args = parser.parse_args()

    results = []
    for task in args.tasks:
        for robot in registry.robots(task):
            if args.robots and robot not in args.robots:
                continue
            controllers = args.controllers and Path(args.controllers.format(robot=robot))
            if controllers and not controllers.is_dir():
                continue
            for variant in args.variants or registry.variants(task):
                if variant not in registry.variants(task):
                    continue
                start = time.time()
                try:
                    config = TaskConfig(variant=variant)
                    env = registry.make_env(task, robot, config, controllers=controllers)
                    expert = experts.make(env)
                    run = jax.jit(
                        lambda k, env=env, ex=expert: experts.rollout(env, ex, k, args.envs)
                    )
                    final, records = run(jax.random.PRNGKey(args.seed))
                    info = final.info["task"]
                    row = dict(
                        task=task, robot=robot, variant=variant, envs=args.envs,
                        legs=str(controllers) if controllers else "kinematic",
                        success=float(info.success.mean()),
                        fell=float(final.done.mean()),
                        seconds=time.time() - start, device=str(jax.devices()[0]),
                        episodes=_episodes(final, records, env.dt),
                    )  # fmt: skip
                except Exception as err:  # report, go on: one broken pair must not hide the rest
                    row = dict(task=task, robot=robot, variant=variant, error=repr(err))
                print(json.dumps(row), flush=True)
                results.append(row)
                Path(args.out).parent.mkdir(parents=True, exist_ok=True)
                Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
