"""The robot registry: ``names()`` and ``load(name)``.

Real robots are found through one search path, in this order:

1. an explicit ``path`` argument (an MJCF file, or a models folder holding ``local_file``);
2. the environment variable ``HEXJAX_ROBOTS`` naming a local models folder (tests and CI point it
   at the shared ``robots`` folder, laid out as ``unitree/g1/g1_29dof.xml`` ...);
3. the ``mujoco-menagerie`` package (``pip install hexjax[menagerie]``), which downloads a robot on
   first use on a connected machine.

Built-in robots need none of this: they are written with MjSpec in ``hexjax.embodiment.builtin``.
"""

from __future__ import annotations

import functools
import importlib
import os
from pathlib import Path

import mujoco

from hexjax.embodiment import real
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import RobotModelError, UnknownNameError

ROBOTS_ENV = "HEXJAX_ROBOTS"
DEFAULT = "compact"


def _builtins() -> dict:
    return importlib.import_module("hexjax.embodiment.builtin").BUILTINS


def names() -> list[str]:
    """Every registered robot: built-ins first, then real robots."""
    return [*_builtins(), *real.REAL_ROBOTS]


def source_kind(name: str) -> str:
    return "builtin" if name in _builtins() else "real"


def find_model_file(name: str, path: str | os.PathLike | None = None) -> Path:
    """The MJCF file of a real robot, through the search path above."""
    robot = real.REAL_ROBOTS[name]
    tried = []
    if path is not None:
        path = Path(path)
        candidate = path / robot.local_file if path.is_dir() else path
        if candidate.is_file():
            return candidate
        raise RobotModelError(
            f"no model for {name!r} at {candidate}: pass the robot's MJCF file or a models folder "
            f"containing {robot.local_file}"
        )
    folder = os.environ.get(ROBOTS_ENV)
    if folder:
        candidate = Path(folder) / robot.local_file
        if candidate.is_file():
            return candidate
        tried.append(f"${ROBOTS_ENV}={folder} (no {robot.local_file} there)")
    else:
        tried.append(f"${ROBOTS_ENV} (not set)")
    if robot.menagerie is not None:
        try:
            import mujoco_menagerie
        except ImportError:
            tried.append("mujoco-menagerie (not installed: pip install 'hexjax[menagerie]')")
        else:
            menagerie_robot, entry = robot.menagerie
            try:
                return Path(mujoco_menagerie.get(menagerie_robot).xml(entry))
            except Exception as err:  # network or cache failures of the optional package
                tried.append(f"mujoco-menagerie ({err})")
    else:
        tried.append("mujoco-menagerie (does not ship this robot)")
    raise RobotModelError(
        f"cannot find the model of robot {name!r}; tried: {'; '.join(tried)}. Fix: set "
        f"{ROBOTS_ENV} to a folder containing {robot.local_file} (in Python, "
        "embodiment.load(name, path=...) also takes the model file)"
    )


def robot_spec(name: str, path: str | os.PathLike | None = None) -> mujoco.MjSpec:
    """A fresh, editable MJX-ready scene spec of a registered robot (tasks add props to it)."""
    if name not in names():
        raise UnknownNameError("robot", name, names())
    builtins = _builtins()
    if name in builtins:
        return builtins[name].build_spec()
    return real.build_spec(real.REAL_ROBOTS[name], find_model_file(name, path))


@functools.cache
def _load_cached(name: str, path: str | None) -> Embodiment:
    builtins = _builtins()
    if name in builtins:
        module = builtins[name]
        return Embodiment(
            name=name,
            source="builtin",
            description=module.DESCRIPTION,
            mj_model=robot_spec(name).compile(),
            parts=module.PARTS,
            sites=module.SITES,
            base_joints=tuple(getattr(module, "BASE_JOINTS", ())),
            tactile=tuple(module.TACTILE),
            ctrl_dt=module.CTRL_DT,
        )
    robot = real.REAL_ROBOTS[name]
    sites = {s: s for s in ("left_hand", "right_hand", "left_foot", "right_foot", "torso", "imu")}
    sites["head_camera"] = "head_camera"
    return Embodiment(
        name=name,
        source=str(find_model_file(name, path)),
        description=robot.description,
        mj_model=robot_spec(name, path).compile(),
        parts=robot.parts,
        sites=sites,
    )


def load(name: str = DEFAULT, path: str | os.PathLike | None = None) -> Embodiment:
    """Load a registered robot (cached per name and path).

    Raises:
        UnknownNameError: ``name`` is not registered (the message lists the valid names).
        RobotModelError: the model cannot be found, parsed or converted.
    """
    if name not in names():
        raise UnknownNameError("robot", name, names())
    return _load_cached(name, None if path is None else str(path))
