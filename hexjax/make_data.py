"""Record scripted-expert demonstrations as MCAP episodes.

    python -m hexjax.make_data --task pour --robot compact --episodes 64 --out data/pour

Episodes run in batches of ``--batch`` envs inside one jitted rollout (the GPU runs thousands at
once), with the head camera rendered in the graph; each finished episode is written as one MCAP
file through ``hexjax.data`` (canonical part state and actions, camera image, instruction, stage
and success labels, and the raw MuJoCo ``qpos`` per step, from which the viewer replays the
floating base and the props). ``meta`` holds the seed, variant and expert success.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexjax.errors import command


@dataclass(frozen=True)
class MakeDataConfig:
    # The task: mirror_pose, pour, human_assistant, walk_stop, kneel_pick, tidy_table,
    # bring_pack, box_convey.
    task: str = "mirror_pose"
    robot: str = "compact"  # the robot's registry name (python -m hexjax.robots lists them)
    episodes: int = 8  # episodes to write
    out: Path = Path("data")  # folder for the .mcap episodes and summary.json
    variant: str = "default"  # the task's variant
    batch: int = 8  # envs per jitted rollout
    seed: int = 0  # PRNG seed of the rollouts (each batch folds its index in)
    image_size: tuple[int, int] = (96, 96)  # (height, width) of the head camera
    episode_s: float | None = None  # None: the task's length
    only_success: bool = False  # drop episodes the expert failed
    # Released whole-body controllers (a folder like ckpts/compact) for the legs; None: the
    # kinematic base
    controllers: Path | None = None
    # Replace the episodes of this task and robot that out already holds (deleted first, so a
    # smaller run leaves none of the earlier ones behind); without it such an out is refused.
    overwrite: bool = False


def episode_from_records(records: dict, env, index: int, **meta):
    """The ``hexjax.data.Episode`` of batch column ``index`` of a rollout's (T, B, ...) records
    (``env.record`` fields) on task env ``env``; ``meta`` joins the task's stages and scene."""
    from hexjax import data
    from hexjax.sim.tasks import actions

    col = {k: np.asarray(v[:, index]) for k, v in records.items()}
    t = col["state"].shape[0]
    mask = actions.mask(env.layout)
    return data.Episode(
        state=col["state"].astype(np.float32),
        state_mask=col["state_mask"].astype(bool),
        part_present=col["part_present"].astype(bool),
        action=col["action"].astype(np.float32),
        action_mask=np.broadcast_to(mask, (t, *mask.shape)).copy(),
        image=col["image"].astype(np.uint8),
        stage=col["stage"].astype(np.int32),
        success=col["success"].astype(bool),
        qpos=col["qpos"].astype(np.float32),
        instruction=env.task.instruction,
        embodiment=env.task.robot,
        task=env.task.name,
        fps=1.0 / env.dt,
        meta=dict(
            variant=env.task.variant,
            stages=list(env.task.stages),
            scene=env.embodiment.mj_model.names.decode().split("\x00")[0],
            **meta,
        ),
    )


def episode_name(task: str, robot: str, index: int) -> str:
    """The file name of a recorded episode."""
    return f"{task}_{robot}_{index:05d}.mcap"


def earlier_episodes(out: Path, task: str, robot: str) -> list[Path]:
    """The episodes of ``task`` on ``robot`` that a run wrote into ``out`` before (sorted)."""
    pattern = re.compile(rf"{re.escape(task)}_{re.escape(robot)}_\d{{5}}\.mcap")
    return (
        sorted(p for p in out.glob("*.mcap") if pattern.fullmatch(p.name)) if out.is_dir() else []
    )


def run(cfg: MakeDataConfig) -> dict:
    """Record ``cfg.episodes`` episodes; returns a summary (also written as ``summary.json``)."""
    import jax
    from tqdm import tqdm

    from hexjax import data
    from hexjax.errors import ConfigError
    from hexjax.sim import camera
    from hexjax.sim.tasks import experts, registry
    from hexjax.sim.tasks.base import TaskConfig

    if cfg.episodes < 1 or cfg.batch < 1:
        raise ConfigError(f"--episodes and --batch must be >= 1, got {cfg.episodes}, {cfg.batch}")
    out = Path(cfg.out)
    earlier = earlier_episodes(out, cfg.task, cfg.robot)
    if earlier and not cfg.overwrite:  # before any rollout: nothing is recorded in vain
        raise ConfigError(
            f"{out} already holds {len(earlier)} {cfg.task} episode(s) of {cfg.robot} "
            f"({earlier[0].name} ...); pass --overwrite to replace them, or choose another --out"
        )
    h, w = cfg.image_size
    task_cfg = TaskConfig(
        variant=cfg.variant,
        camera=camera.CameraConfig(width=w, height=h),
        episode_s=cfg.episode_s,
    )
    env = registry.make_env(cfg.task, cfg.robot, task_cfg, controllers=cfg.controllers)
    expert = experts.make(env)
    rollout = jax.jit(lambda key: experts.rollout(env, expert, key, cfg.batch))
    written, successes, tried = [], 0, 0
    key = jax.random.PRNGKey(cfg.seed)
    with tqdm(total=cfg.episodes, desc=f"{cfg.task}/{cfg.robot}", unit="ep") as bar:
        batch_index = 0
        while len(written) < cfg.episodes:
            key_batch = jax.random.fold_in(key, batch_index)
            _, records = rollout(key_batch)
            records = jax.device_get(records)
            for i in range(cfg.batch):
                if len(written) >= cfg.episodes:
                    break
                tried += 1
                ok = bool(records["success"][-1, i])
                successes += ok
                if cfg.only_success and not ok:
                    continue
                for path in earlier:  # --overwrite: the earlier episodes go, once new ones come
                    path.unlink()
                earlier = []
                path = out / episode_name(cfg.task, cfg.robot, len(written))
                episode = episode_from_records(
                    records, env, i, seed=cfg.seed, batch=batch_index, column=i,
                    expert_success=ok, legs=str(cfg.controllers or "kinematic"),
                )  # fmt: skip
                data.write_episode(path, episode, overwrite=cfg.overwrite)
                written.append(str(path))
                bar.update(1)
            batch_index += 1
            if cfg.only_success and tried >= 20 * cfg.episodes:
                raise ConfigError(
                    f"the expert succeeded {successes} times in {tried} tries; not enough "
                    "episodes for --only-success"
                )
    summary = dict(
        config={k: str(v) for k, v in dataclasses.asdict(cfg).items()},
        episodes=len(written),
        tried=tried,
        expert_success_rate=successes / max(tried, 1),
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


@command
def main(argv: list[str] | None = None) -> int:
    import tyro

    summary = run(tyro.cli(MakeDataConfig, args=sys.argv[1:] if argv is None else argv))
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
