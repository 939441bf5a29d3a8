"""Reference motions as arrays: ``MotionClip`` (one motion) and ``MotionLibrary`` (stacked clips).

Shape letters: T frames, K clips, S sites, G checked IK targets, C command values.

A clip's ``qvel`` follows MuJoCo's convention (free-joint linear velocity in the world frame,
angular velocity in the pelvis frame; see ``kinematics.finite_difference``). A cyclic clip's
frame T is its frame 0 moved by ``root_delta`` (dx, dy, dyaw of the root over one cycle, in the
frame of the clip's start). Files are ``.npz`` with ``FORMAT_VERSION``, the generator config as
JSON and the seed; ``load`` refuses files of another version or robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float, Int

from hexjax.errors import ConfigError, DataError

KINDS = ("stand", "walk", "kneel", "squat")
# Site roles recorded in every clip, in this order (their model names go in ``site_names``).
SITE_ROLES = ("left_foot", "right_foot", "left_hand", "right_hand", "torso", "imu")
COMMAND_NAMES = ("vx", "vy", "yaw_rate")  # m/s, m/s, rad/s in the pelvis heading frame
POSTURE_NAMES = ("height", "pitch", "waist_yaw")  # pelvis height (m), pelvis pitch, waist yaw


@dataclass(frozen=True, eq=False)
class MotionClip:
    """One reference motion of one robot at the control rate."""

    name: str
    robot: str
    kind: str  # one of KINDS
    dt: float  # seconds per frame (the embodiment's ctrl_dt)
    qpos: Float[np.ndarray, "T nq"]
    qvel: Float[np.ndarray, "T nv"]
    site_pos: Float[np.ndarray, "T S 3"]  # world positions of ``site_names``
    site_names: tuple[str, ...]
    com: Float[np.ndarray, "T 3"]  # whole-body centre of mass
    phase: Float[np.ndarray, " T"]  # in [0, 1)
    cyclic: bool
    command: Float[np.ndarray, " 3"]  # (vx, vy, yaw_rate) for walks, zeros otherwise
    contact: Bool[np.ndarray, "T 2"]  # planned (left, right) foot contacts
    meta: dict = field(default_factory=dict)  # config, seed, version
    root_delta: Float[np.ndarray, " 3"] = field(default_factory=lambda: np.zeros(3))
    posture: Float[np.ndarray, " 3"] = field(default_factory=lambda: np.zeros(3))
    target_names: tuple[str, ...] = ()  # frames the IK had to meet ("site:left_foot", ...)
    target_pos: Float[np.ndarray, "T G 3"] = field(default_factory=lambda: np.zeros((0, 0, 3)))

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def duration(self) -> float:
        return self.n_frames * self.dt


STACKED = ("qpos", "qvel", "site_pos", "com", "phase", "contact", "target_pos")


def nearest_index(table, query, xp=np):
    """Index of the row of ``table`` (K, C) nearest to ``query`` (C,), each column scaled by the
    table's span so that m/s and rad/s weigh alike. Pass ``xp=jax.numpy`` to use it under jit."""
    span = xp.max(table, axis=0) - xp.min(table, axis=0)
    scale = 1.0 / xp.where(span > 1e-9, span, 1.0)
    return xp.argmin(xp.sum(((table - query) * scale) ** 2, axis=-1))


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    """K clips of one kind and one length, stacked on a leading axis."""

    kind: str
    robot: str
    dt: float
    names: tuple[str, ...]
    site_names: tuple[str, ...]
    target_names: tuple[str, ...]
    cyclic: bool
    qpos: Float[np.ndarray, "K T nq"]
    qvel: Float[np.ndarray, "K T nv"]
    site_pos: Float[np.ndarray, "K T S 3"]
    com: Float[np.ndarray, "K T 3"]
    phase: Float[np.ndarray, "K T"]
    contact: Bool[np.ndarray, "K T 2"]
    target_pos: Float[np.ndarray, "K T G 3"]
    commands: Float[np.ndarray, "K 3"]  # walk commands (zeros for other kinds)
    postures: Float[np.ndarray, "K 3"]  # stand postures (zeros for other kinds)
    root_delta: Float[np.ndarray, "K 3"]
    meta: dict = field(default_factory=dict)

    @classmethod
    def stack(cls, clips: list[MotionClip]) -> MotionLibrary:
        if not clips:
            raise ConfigError("a motion library needs at least one clip")
        first = clips[0]
        for c in clips:
            if (c.kind, c.robot, c.n_frames, c.target_names) != (
                first.kind, first.robot, first.n_frames, first.target_names
            ):  # fmt: skip
                raise ConfigError(
                    f"clip {c.name!r} ({c.kind}, {c.robot}, {c.n_frames} frames) cannot be "
                    f"stacked with {first.name!r} ({first.kind}, {first.robot}, "
                    f"{first.n_frames} frames): a library holds clips of one kind and length"
                )
        return cls(
            kind=first.kind,
            robot=first.robot,
            dt=first.dt,
            names=tuple(c.name for c in clips),
            site_names=first.site_names,
            target_names=first.target_names,
            cyclic=first.cyclic,
            **{k: np.stack([getattr(c, k) for c in clips]) for k in STACKED},
            commands=np.stack([c.command for c in clips]),
            postures=np.stack([c.posture for c in clips]),
            root_delta=np.stack([c.root_delta for c in clips]),
            meta=first.meta,
        )

    def __len__(self) -> int:
        return len(self.names)

    def clip(self, k: int) -> MotionClip:
        """The k-th clip (views into the stacked arrays)."""
        return MotionClip(
            name=self.names[k],
            robot=self.robot,
            kind=self.kind,
            dt=self.dt,
            site_names=self.site_names,
            target_names=self.target_names,
            cyclic=self.cyclic,
            command=self.commands[k],
            posture=self.postures[k],
            root_delta=self.root_delta[k],
            meta=self.meta,
            **{name: getattr(self, name)[k] for name in STACKED},
        )

    def nearest(self, command) -> int:
        """Index of the walk clip whose (vx, vy, yaw_rate) is nearest to ``command``."""
        return int(nearest_index(self.commands, np.asarray(command, float)))

    def nearest_posture(self, posture) -> int:
        """Index of the stand clip whose (height, pitch, waist_yaw) is nearest to ``posture``."""
        return int(nearest_index(self.postures, np.asarray(posture, float)))

    def to_jax(self) -> LibraryArrays:
        """The arrays as a JAX pytree, to hold in an env state and index inside jit."""
        import jax.numpy as jnp

        return LibraryArrays(
            **{k: jnp.asarray(getattr(self, k)) for k in STACKED},
            commands=jnp.asarray(self.commands, jnp.float32),
            postures=jnp.asarray(self.postures, jnp.float32),
            root_delta=jnp.asarray(self.root_delta, jnp.float32),
        )


@struct.dataclass
class LibraryArrays:
    """A ``MotionLibrary``'s arrays as a pytree (``jnp.take(arrays.qpos, k, axis=0)`` in jit)."""

    qpos: Array  # (K, T, nq)
    qvel: Array  # (K, T, nv)
    site_pos: Array  # (K, T, S, 3)
    com: Array  # (K, T, 3)
    phase: Array  # (K, T)
    contact: Array  # (K, T, 2)
    target_pos: Array  # (K, T, G, 3)
    commands: Array  # (K, 3)
    postures: Array  # (K, 3)
    root_delta: Array  # (K, 3)

    def nearest(self, command: Float[Array, " 3"]) -> Int[Array, ""]:
        """Index of the clip nearest to a walk command, traceable under jit."""
        import jax.numpy as jnp

        return nearest_index(self.commands, command, xp=jnp)


# --- npz files ---------------------------------------------------------------------------------
FORMAT_VERSION = 1  # bump when the arrays or their meaning change; old files must be regenerated
_STRINGS = ("name", "robot", "kind")
_TUPLES = ("site_names", "target_names", "names")
_REGENERATE = "regenerate it: python -m hexjax.wbc.motions --robot {robot} --out DIR"


def save(obj: MotionClip | MotionLibrary, path) -> None:
    """Write a clip or a library to an ``.npz`` (no pickles: strings and JSON only)."""
    import json

    kind_of_object = "clip" if isinstance(obj, MotionClip) else "library"
    arrays = {
        "format_version": np.int64(FORMAT_VERSION),
        "object": np.str_(kind_of_object),
        "meta_json": np.str_(json.dumps(obj.meta, sort_keys=True)),
        "config_json": np.str_(json.dumps(obj.meta.get("config", {}), sort_keys=True)),
        "seed": np.int64(obj.meta.get("seed", -1)),
        "dt": np.float64(obj.dt),
        "cyclic": np.bool_(obj.cyclic),
    }
    for f in obj.__dataclass_fields__:
        value = getattr(obj, f)
        if f in _STRINGS:
            arrays[f] = np.str_(value)
        elif f in _TUPLES:
            arrays[f] = np.array(value, dtype=np.str_)
        elif isinstance(value, np.ndarray):
            arrays[f] = value
    np.savez(path, **arrays)


def load(path, robot: str | None = None) -> MotionClip | MotionLibrary:
    """Read a clip or a library written by ``save``.

    Raises:
        DataError: the file is missing or unreadable, was written by another format version, or
            (when ``robot`` is given) holds another robot's motions. The message says how to
            regenerate it.
    """
    import json
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise DataError(f"cannot read motion file {path}: {err}") from err
    stored_robot = str(data.get("robot", "?"))
    fix = _REGENERATE.format(robot=robot or stored_robot)
    version = int(data.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise DataError(
            f"{path} has motion format version {version}, this hexjax reads {FORMAT_VERSION}: {fix}"
        )
    if robot is not None and stored_robot != robot:
        raise DataError(f"{path} holds motions of robot {stored_robot!r}, not {robot!r}: {fix}")
    cls = MotionClip if str(data["object"]) == "clip" else MotionLibrary
    kwargs = {"meta": json.loads(str(data["meta_json"])), "dt": float(data["dt"])}
    kwargs["cyclic"] = bool(data["cyclic"])
    for f in cls.__dataclass_fields__:
        if f in kwargs or f not in data:
            continue
        value = data[f]
        if f in _STRINGS:
            kwargs[f] = str(value)
        elif f in _TUPLES:
            kwargs[f] = tuple(str(s) for s in value)
        else:
            kwargs[f] = value
    return cls(**kwargs)
