"""Evaluate a trained HEX policy on a simulated task: batched, one jitted hierarchical rollout.

    python -m hexjax.eval_vla --ckpt runs/vla_small --task pour --robot compact --episodes 256

Each batch of ``--batch`` episodes is one call of ``hexjax.rollout.rollout`` (policy, lower
level, MJX physics and the head camera in one compiled program). Prints and writes (``--out``)
the success rate, the fall rate and the fraction of episodes that reached each of the task's
stages (null for mirror_pose, whose stages are the gestures shown, not progress);
``--save-episodes N`` also writes the first N episodes as MCAP files for
``python -m hexjax.view``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexjax.errors import command


@dataclass(frozen=True)
class EvalVLAConfig:
    ckpt: Path  # a python -m hexjax.train_vla run folder
    # The task: mirror_pose, pour, human_assistant, walk_stop, kneel_pick, tidy_table,
    # bring_pack, box_convey.
    task: str = "mirror_pose"
    robot: str = "compact"  # the robot's registry name; one the VLA run was trained on
    variant: str = "default"  # the task's variant
    episodes: int = 64  # episodes to evaluate (the last batch's extra envs are dropped)
    batch: int = 64  # envs per jitted rollout
    seed: int = 0  # PRNG seed of the rollouts (each batch folds its index in)
    step: int | None = None  # checkpoint step (None: the latest)
    replan_every: int | None = None  # None: the run's history stride
    blend_steps: int = 5  # arm/hand interpolation into each new chunk (0: off)
    flow_steps: int | None = None  # Euler steps (None: the model config's)
    episode_s: float | None = None  # None: the task's length
    out: Path | None = None  # folder for eval.json and saved episodes
    save_episodes: int = 0  # record the first N episodes to MCAP (needs --out)
    # Released whole-body controllers (a folder like ckpts/compact) for the legs; None: the
    # kinematic base
    controllers: Path | None = None


def run(cfg: EvalVLAConfig) -> dict:
    import jax
    from tqdm import tqdm

    from hexjax import rollout
    from hexjax.errors import ConfigError
    from hexjax.sim.tasks import registry
    from hexjax.sim.tasks.base import TaskConfig

    if cfg.episodes < 1 or cfg.batch < 1:
        raise ConfigError(f"--episodes and --batch must be >= 1, got {cfg.episodes}, {cfg.batch}")
    if cfg.save_episodes and cfg.out is None:
        raise ConfigError("--save-episodes needs --out (the folder the MCAP files go to)")
    overrides = {"blend_steps": cfg.blend_steps, "flow_steps": cfg.flow_steps}
    if cfg.replan_every is not None:
        overrides["replan_every"] = cfg.replan_every
    vla = rollout.VLA.from_checkpoint(cfg.ckpt, cfg.step, **overrides)
    vla.check_robot(cfg.robot)  # before the env is built
    task_cfg = TaskConfig(variant=cfg.variant, camera=vla.camera(), episode_s=cfg.episode_s)
    env = registry.make_env(cfg.task, cfg.robot, task_cfg, controllers=cfg.controllers)
    vla.check(env)
    record = cfg.save_episodes > 0
    run_batch = rollout.jit_rollout(env, vla, cfg.batch, record=record)
    key = jax.random.key(cfg.seed)
    results, saved = [], []
    with tqdm(total=cfg.episodes, desc=f"{cfg.task}/{cfg.robot}", unit="ep") as bar:
        for index in range(-(-cfg.episodes // cfg.batch)):
            final, trace = jax.device_get(run_batch(jax.random.fold_in(key, index)))
            take = min(cfg.batch, cfg.episodes - sum(len(r["success"]) for r in results))
            results.append({k: v[:take] for k, v in rollout.outcomes(final, trace).items()})
            if record:
                saved += _save(cfg, env, trace, take, len(saved))
            bar.update(take)
    success, fell, reached = (
        np.concatenate([r[k] for r in results]) for k in ("success", "fell", "reached")
    )
    metrics = {
        "task": cfg.task,
        "robot": cfg.robot,
        "variant": cfg.variant,
        "episodes": len(success),
        "success_rate": float(np.mean(success)),
        "fall_rate": float(np.mean(fell)),
        "reached_stage": _reached_stage(env.task, reached),
        "ckpt": str(Path(cfg.ckpt).absolute()),
        "legs": str(Path(cfg.controllers).absolute()) if cfg.controllers else "kinematic",
        "rollout": dataclasses.asdict(vla.config),
        "device_kind": jax.devices()[0].device_kind,
        "saved_episodes": saved,
    }
    if cfg.out is not None:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        (Path(cfg.out) / "eval.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def _reached_stage(task, reached: np.ndarray) -> dict[str, float] | None:
    """Per stage, the share of episodes that got at least that far; None for a task whose stages
    are not progress (``Task.stages_are_progress``: mirror_pose's are the gestures shown)."""
    if not task.stages_are_progress:
        return None
    return {s: float((reached >= i).mean()) for i, s in enumerate(task.stages)}


def _save(cfg: EvalVLAConfig, env, trace: dict, take: int, done: int) -> list[str]:
    from hexjax import data
    from hexjax.make_data import episode_from_records

    paths = []
    for i in range(min(take, cfg.save_episodes - done)):
        path = Path(cfg.out) / f"eval_{cfg.task}_{cfg.robot}_{done + i:05d}.mcap"
        episode = episode_from_records(
            trace, env, i, policy=str(cfg.ckpt), success=bool(trace["success"][-1, i])
        )
        data.write_episode(path, episode, overwrite=True)
        paths.append(str(path))
    return paths


@command
def main(argv: list[str] | None = None) -> int:
    import tyro

    metrics = run(tyro.cli(EvalVLAConfig, args=sys.argv[1:] if argv is None else argv))
    shown = {k: metrics[k] for k in ("episodes", "success_rate", "fall_rate", "reached_stage")}
    print(json.dumps(shown, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
