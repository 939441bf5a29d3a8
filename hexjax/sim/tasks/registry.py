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


TASKS: dict[str, Entry] = {
    "mirror_pose": Entry("mirror_pose", "MirrorPose", ALL_ROBOTS, "needs two arms"),
    "pour": Entry("pour", "Pour", GRIPPERS, "needs a gripper"),
}
# Tasks of the paper's suite that are specified (robots below) but not implemented yet; asking
# for one says so instead of listing it as unknown.
PLANNED: dict[str, tuple[str, ...]] = {
    "human_assistant": ALL_ROBOTS,  # task 3: carry a box following the person to a 2nd table
    "walk_stop": ALL_ROBOTS,  # task 4: walk, stop for a crossing person or cart, resume
    "kneel_pick": ("compact",),  # task 5: kneel, pick blocks into a box (legs + grippers)
    "tidy_table": GRIPPERS,  # task 6: objects into a box, paper scraps into a bin
    "bring_pack": GRIPPERS,  # task 7: fetch a box, pack all target objects into it
    "box_convey": LEGGED,  # long horizon: squat+grasp, turn, walk to table, squat+place
}


def names() -> list[str]:
    return list(TASKS)


def entry(task: str) -> Entry:
    if task in PLANNED:
        raise ConfigError(
            f"task {task!r} is specified but not implemented yet; implemented tasks: "
            f"{', '.join(TASKS)}"
        )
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


def variant_params(task, variant: str):
    table = type(task).variants
    if variant not in table:
        raise UnknownNameError(f"variant of {task.name}", variant, table)
    return table[variant]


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


def make_env(task: str, robot: str = "compact", config=None, lower=None):
    """A ``TaskEnv`` for ``task`` on ``robot`` (variant from the config); ``lower`` is a trained
    whole-body controller for the legs (``TaskEnv``)."""
    from hexjax.sim.tasks.base import TaskConfig, TaskEnv

    config = config or TaskConfig()
    return TaskEnv(make(task, robot, config.variant), config, lower)
