"""Task registry: task name -> task class, the robots that can do it, and its variants.

Robots per task follow what the task needs: grippers for one-hand grasps (pour, pick, tidy,
pack), legs for kneeling and squatting. Every robot has two arms, so it can mirror poses and
carry a box with both hands; the wheeled robot walks on wheels but does not kneel or squat.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass

from hexjax.errors import ConfigError, UnknownNameError

ALL_ROBOTS = ("compact", "tall", "wheeled", "g1", "h1", "h1_2")
LEGGED = ("compact", "tall", "g1", "h1", "h1_2")
GRIPPERS = ("compact", "wheeled")


@dataclass(frozen=True)
class Entry:
    module: str  # hexjax.sim.tasks.<module>
    cls: str
    robots: tuple[str, ...]
    why: str  # why only these robots (shown in the error)
    # The whole-body controller skills the task's legs use (the squat of box_convey is a deep
    # stand posture), so that a task refuses trained controllers without one of them.
    skills: tuple[str, ...] = ("stand",)


MOVES = ("stand", "walk")
TASKS: dict[str, Entry] = {  # the paper's order: tasks 1-7, then the long-horizon task
    "mirror_pose": Entry("mirror_pose", "MirrorPose", ALL_ROBOTS, "needs two arms"),
    "pour": Entry("pour", "Pour", GRIPPERS, "needs a gripper"),
    "human_assistant": Entry(
        "human_assistant", "HumanAssistant", ALL_ROBOTS, "needs two arms", MOVES
    ),
    "walk_stop": Entry("walk_stop", "WalkStop", ALL_ROBOTS, "needs a moving base", MOVES),
    "kneel_pick": Entry(
        "kneel_pick", "KneelPick", ("compact",), "needs legs and grippers", ("stand", "kneel")
    ),
    "tidy_table": Entry("tidy_table", "TidyTable", GRIPPERS, "needs a gripper"),
    "bring_pack": Entry("bring_pack", "BringPack", GRIPPERS, "needs a gripper", MOVES),
    "box_convey": Entry("box_convey", "BoxConvey", LEGGED, "needs legs to squat", MOVES),
}


def names() -> list[str]:
    return list(TASKS)


def entry(task: str) -> Entry:
    if task not in TASKS:
        raise UnknownNameError("task", task, TASKS)
    return TASKS[task]


def task_class(task: str) -> type:
    e = entry(task)
    return getattr(importlib.import_module(f"hexjax.sim.tasks.{e.module}"), e.cls)


def robots(task: str) -> tuple[str, ...]:
    """The robots that can do ``task``."""
    return entry(task).robots


def supports(task: str, robot: str) -> bool:
    return robot in robots(task)


def variants(task: str) -> list[str]:
    return list(task_class(task).variants)


def check_variant(task: str, variant: str) -> None:
    """Raise a clear error for a variant the task does not have (listing its variants)."""
    valid = variants(task)
    if variant not in valid:
        raise UnknownNameError("variant", variant, valid, f"of {task}")


def variant_params(task, variant: str):
    check_variant(task.name, variant)
    return type(task).variants[variant]


def base_embodiment(robot: str):
    from hexjax import embodiment

    return embodiment.load(robot)


def build_scene(task):
    from hexjax.sim.tasks import scene

    return scene.compose(task.robot, task.build, f"{task.name}-{task.variant}")


def check(task: str, robot: str) -> None:
    """Raise a clear error for an unknown task or a robot that cannot do it."""
    from hexjax import embodiment

    e = entry(task)
    if robot not in embodiment.names():
        raise UnknownNameError("robot", robot, embodiment.names())
    if robot not in e.robots:
        raise ConfigError(
            f"task {task!r} {e.why}; robot {robot!r} cannot do it. Robots that can: "
            f"{', '.join(e.robots)}"
        )


@functools.cache
def make(task: str, robot: str = "compact", variant: str = "default"):
    """The ``Task`` for a robot and variant (cached: scenes compile once per process)."""
    check(task, robot)
    return task_class(task)(robot, variant)


def make_env(task: str, robot: str = "compact", config=None, lower=None, controllers=None):
    """A ``TaskEnv`` for ``task`` on ``robot`` (variant from the config).

    The legs run on the kinematic base unless ``lower`` (a trained
    ``hexjax.wbc.controller.WholeBodyController``) or ``controllers`` (a folder of released
    skills, ``ckpts/<robot>``, loaded into one; the config's kinematic base is then turned off)
    is given; the controller must hold every skill the task uses.
    """
    import dataclasses
    from pathlib import Path

    from hexjax.sim.tasks.base import TaskConfig, TaskEnv

    config = config or TaskConfig()
    check_variant(task, config.variant)  # before any controller is loaded
    if controllers is not None:
        from hexjax.wbc.controller import WholeBodyController

        if lower is not None:
            raise ConfigError("pass lower (a controller) or controllers (a folder), not both")
        check(task, robot)
        lower = WholeBodyController.from_release(Path(controllers), robot)
        config = dataclasses.replace(config, kinematic_base=False)
    if lower is not None:
        missing = [s for s in entry(task).skills if s not in lower.modes]
        if missing:
            raise ConfigError(
                f"task {task!r} uses the {', '.join(entry(task).skills)} skills; the controller "
                f"has no {', '.join(missing)}. Train it (python -m hexjax.train_wbc --robot "
                f"{robot} --skill {missing[0]}) or run the task on the kinematic base"
            )
    return TaskEnv(make(task, robot, config.variant), config, lower)
