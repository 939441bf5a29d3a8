"""``python -m hexjax.view``: watch a humanoid in the browser (viser).

    python -m hexjax.view replay episodes/ep_0000.mcap       # or a folder of episodes
    python -m hexjax.view live --robot g1 --num-envs 8       # base env, holds the stand pose
    python -m hexjax.view live --ckpt runs/wbc/walk          # a trained skill, driven by the GUI
    python -m hexjax.view live --task pour --variant distractors   # a simulated task, GUI-driven
    python -m hexjax.view live --task walk_stop --controllers ckpts/compact  # on trained legs
    python -m hexjax.view live --vla runs/vla_small --task pour --robot compact   # a HEX policy

With ``--vla`` (a ``python -m hexjax.train_vla`` run folder) the policy drives the task env through
the same hierarchy as ``hexjax.rollout`` (a new action chunk every ``replan_every`` steps, the head
camera at the model's image size), and the panel draws its output for the shown env: the UPP's
forecast as a translucent ghost, the hand paths of the current chunk, the MoE routing heatmap,
with the task's instruction, stage and success. ``--robot`` defaults to the run's first robot.

Then open the printed address. The server binds 127.0.0.1; ``--host 0.0.0.0`` exposes it to the
network (with a warning: the viewer has no authentication). Library code: ``hexjax.viewer``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import tyro

from hexjax.errors import command
from hexjax.viewer import app


@dataclass(frozen=True)
class Replay:
    """Play back recorded episodes: robot, timeline, camera image, instruction, stage, success."""

    path: tyro.conf.Positional[Path]  # an .mcap episode, or a folder of them
    host: str = app.DEFAULT_HOST  # bind address; anything but loopback is reachable by others
    port: int = app.DEFAULT_PORT  # 0 picks a free port


@dataclass(frozen=True)
class Live:
    """Run a batch of MJX envs and drive the shown one from the browser."""

    robot: str | None = None  # registry name; default: the checkpoint's robot, else "compact"
    ckpt: Path | None = None  # a WBC skill run (python -m hexjax.train_wbc); None: hold stand
    num_envs: int = 4  # envs stepped together; a selector picks the one shown
    # A task to run instead of the bare robot (not with --ckpt): mirror_pose, pour,
    # human_assistant, walk_stop, kneel_pick, tidy_table, bring_pack, box_convey.
    task: str | None = None
    vla: Path | None = None  # a HEX policy run (python -m hexjax.train_vla) to drive --task
    variant: str = "default"  # the task's variant (needs --task)
    # Released whole-body controllers (a folder like ckpts/compact) for the task's legs; None:
    # the kinematic base (needs --task)
    controllers: Path | None = None
    host: str = app.DEFAULT_HOST  # bind address; anything but loopback is reachable by others
    port: int = app.DEFAULT_PORT  # 0 picks a free port


@command
def main(argv: Sequence[str] | None = None) -> int:
    """The CLI: bad input prints one ``error:`` line and exits 2 (``run`` raises instead)."""
    run(argv)
    return 0


def run(argv: Sequence[str] | None = None) -> None:
    cmd = tyro.cli(Replay | Live, args=argv)
    if isinstance(cmd, Replay):
        from hexjax.viewer import replay

        replay.serve(cmd.path, host=cmd.host, port=cmd.port)
    else:
        from hexjax.viewer import live

        robot = cmd.robot or (None if cmd.ckpt or cmd.vla else "compact")
        live.serve(
            robot,
            cmd.ckpt,
            cmd.num_envs,
            host=cmd.host,
            port=cmd.port,
            task=cmd.task,
            variant=cmd.variant,
            vla=cmd.vla,
            controllers=cmd.controllers,
        )


if __name__ == "__main__":
    sys.exit(main())
