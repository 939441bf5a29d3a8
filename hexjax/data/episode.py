"""The in-memory demonstration episode: whole-episode arrays in the canonical part layout.

An ``Episode`` is what a scripted expert produces and what ``read_episode`` returns. Arrays are
time-major numpy (T steps). Construction validates shapes and dtypes once, so that every later
consumer (the MCAP writer, the dataset, the statistics) can trust the layout without re-checking.

Shapes (legend of ``hexjax.embodiment.parts``; T = steps of this episode):
    state         (T, P, Ds) float32   canonical per-part state, padded
    state_mask    (T, P, Ds) bool      True on the dims the embodiment has
    part_present  (T, P)     bool      False -> the part is absent (missing-part token)
    action        (T, P, Da) float32   the command issued at step t
    action_mask   (T, P, Da) bool      True on the dims the embodiment drives
    image         (T, H, W, 3) uint8   head camera RGB
    depth         (T, H, W) float32    optional head camera depth (None when not recorded)
    qpos          (T, nq) float32      optional raw MuJoCo ``qpos`` (floating-base pose
                                       included) for replay; None when not recorded; nq is
                                       the model's own, the same on every step
    stage         (T,) int32           task stage label of each step
    success       (T,) bool            task success flag at each step
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from jaxtyping import Bool, Float, Int, UInt8

from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS
from hexjax.errors import DataError

DEFAULT_FPS = 50.0  # control rate of the official G1 deployment (HEX_REFERENCE: 50 Hz)


class InvalidEpisodeError(DataError, ValueError):
    """An in-memory episode whose arrays disagree in shape or dtype, or break the part layout."""


@dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration: per-step arrays (module docstring) plus episode-level labels.

    Attributes beyond the arrays:
        instruction: the language instruction given to the policy.
        embodiment: robot registry name (``"g1"``, ``"compact"``, ...); datasets mix robots by it.
        task: task registry name; mixture weights may be set per task instead of per robot.
        fps: control rate in steps per second; sets the MCAP log times (t / fps seconds).
        meta: free-form JSON-serialisable dict (seed, expert version, ...), stored verbatim.

    Floating arrays given in another float dtype are cast to float32 (the canonical dtype); the
    boolean masks and the uint8 image must already have their dtype, because a silent cast of an
    int mask or a float image would hide a bug in the producer. Jax arrays are accepted (copied to
    host numpy).
    """

    state: Float[np.ndarray, "T P Ds"]
    state_mask: Bool[np.ndarray, "T P Ds"]
    part_present: Bool[np.ndarray, "T P"]
    action: Float[np.ndarray, "T P Da"]
    action_mask: Bool[np.ndarray, "T P Da"]
    image: UInt8[np.ndarray, "T H W 3"]
    stage: Int[np.ndarray, " T"]
    success: Bool[np.ndarray, " T"]
    instruction: str
    embodiment: str
    task: str
    fps: float = DEFAULT_FPS
    depth: Float[np.ndarray, "T H W"] | None = None
    qpos: Float[np.ndarray, "T nq"] | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        set_ = object.__setattr__  # frozen: normalise dtypes once, here
        set_(self, "state", _as_float32(self.state, "state"))
        set_(self, "action", _as_float32(self.action, "action"))
        if self.depth is not None:
            set_(self, "depth", _as_float32(self.depth, "depth"))
        if self.qpos is not None:
            set_(self, "qpos", _as_float32(self.qpos, "qpos"))
        set_(self, "stage", _as_int32(self.stage, "stage"))
        for name in ("state_mask", "part_present", "action_mask", "success"):
            set_(self, name, _require_dtype(getattr(self, name), name, np.bool_))
        set_(self, "image", _require_dtype(self.image, "image", np.uint8))
        set_(self, "fps", float(self.fps))
        set_(self, "meta", dict(self.meta))
        self._check_shapes()
        self._check_labels()

    def __len__(self) -> int:
        return self.state.shape[0]

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the camera frames."""
        return self.image.shape[1], self.image.shape[2]

    @property
    def nbytes(self) -> int:
        """Decoded size in memory; the dataset's episode cache budgets by it."""
        arrays = [getattr(self, n) for n in _ARRAY_FIELDS] + [self.depth, self.qpos]
        return sum(a.nbytes for a in arrays if a is not None)

    def _check_shapes(self) -> None:
        t = self.state.shape[0] if self.state.ndim else 0
        if t < 1:
            raise InvalidEpisodeError("an episode needs at least one step; got an empty `state`")
        p, ds, da = NUM_PARTS, MAX_PART_STATE_DIM, MAX_PART_ACTION_DIM
        h, w = (self.image.shape[1:3]) if self.image.ndim == 4 else (-1, -1)
        expected = {
            "state": (t, p, ds),
            "state_mask": (t, p, ds),
            "part_present": (t, p),
            "action": (t, p, da),
            "action_mask": (t, p, da),
            "image": (t, h, w, 3),
            "stage": (t,),
            "success": (t,),
        }
        if self.depth is not None:
            expected["depth"] = (t, h, w)
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise InvalidEpisodeError(
                    f"episode field `{name}` has shape {got}, expected {shape} "
                    f"(T={t} steps, P={p} canonical parts, Ds={ds}, Da={da}; pad every part to "
                    "the MAX_PART_*_DIM widths of hexjax.embodiment.parts)"
                )
        if self.qpos is not None and (
            self.qpos.ndim != 2 or self.qpos.shape[0] != t or self.qpos.shape[1] < 1
        ):
            raise InvalidEpisodeError(
                f"episode field `qpos` has shape {self.qpos.shape}, expected (T={t}, nq) with "
                "nq >= 1: one row of raw MuJoCo qpos per step, the same nq on every step"
            )
        if h < 1 or w < 1:
            raise InvalidEpisodeError(f"episode `image` frames are empty: shape {self.image.shape}")
        absent_but_masked = ~self.part_present[..., None] & self.state_mask
        if absent_but_masked.any():
            step, part = np.argwhere(absent_but_masked)[0][:2]
            raise InvalidEpisodeError(
                f"step {step}: part {part} is flagged absent in `part_present` but has state dims "
                "in `state_mask`; an absent part must have an all-False mask"
            )

    def _check_labels(self) -> None:
        for name in ("instruction", "embodiment", "task"):
            if not isinstance(getattr(self, name), str):
                raise InvalidEpisodeError(f"episode `{name}` must be a str")
        for name in ("embodiment", "task"):
            if not getattr(self, name):
                raise InvalidEpisodeError(f"episode `{name}` is empty; give its registry name")
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise InvalidEpisodeError(f"episode `fps` must be a positive number, got {self.fps}")
        try:
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise InvalidEpisodeError(
                f"episode `meta` must be JSON-serialisable (str keys, finite numbers): {err}"
            ) from err


_ARRAY_FIELDS = (
    "state",
    "state_mask",
    "part_present",
    "action",
    "action_mask",
    "image",
    "stage",
    "success",
)


def _as_float32(x: Any, name: str) -> np.ndarray:
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        raise InvalidEpisodeError(f"episode field `{name}` must be floating point, got {x.dtype}")
    return np.ascontiguousarray(x, dtype=np.float32)


def _as_int32(x: Any, name: str) -> np.ndarray:
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.integer):
        raise InvalidEpisodeError(f"episode field `{name}` must be integer, got {x.dtype}")
    out = x.astype(np.int32)
    if not np.array_equal(out, x):
        raise InvalidEpisodeError(f"episode field `{name}` does not fit in int32")
    return out


def _require_dtype(x: Any, name: str, dtype: type) -> np.ndarray:
    x = np.asarray(x)  # numpy or jax arrays; no dtype conversion
    if x.dtype != dtype:
        raise InvalidEpisodeError(
            f"episode field `{name}` must have dtype {np.dtype(dtype)}, got {x.dtype} "
            f"(convert with np.asarray(x, np.{np.dtype(dtype).name}) where that is what you mean)"
        )
    return np.ascontiguousarray(x)
