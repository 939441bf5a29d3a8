"""q01/q99 normalisation of states and actions to [-1, 1], per (embodiment, part, dim).

HEX normalises proprioception and actions by their 1st and 99th percentiles (HEX_REFERENCE,
Training): robust to the rare outliers of teleoperation or scripted recovery, unlike min/max.
With ``c = (q01 + q99) / 2`` and ``h = (q99 - q01) / 2``::

    normalize(x)   = clip((x - c) / h, -1, 1)     q01 -> -1, q99 -> +1
    unnormalize(y) = y * h + c

A dim whose q01 and q99 coincide (a joint that never moved) uses ``h = 1``, so it maps to
``x - c`` (0 for the constant) instead of dividing by zero. Masked entries (dims or parts an
embodiment lacks) are 0 in both directions, so padding never leaks into the policy.

The statistics are computed once over the dataset and saved as JSON next to the data
(``norm_stats.json``); the file also fixes the embodiment-id table (``embodiments``), so ids stay
stable between training and rollout. The functions work on numpy arrays and, unchanged, on jax
arrays inside ``jit`` (the rollout normalises observations and unnormalises action chunks).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from jaxtyping import Bool, Float, Int

from hexjax.data.episode import Episode
from hexjax.embodiment.parts import CANONICAL_PARTS, MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM
from hexjax.errors import DataError, UnknownNameError

STATS_FORMAT: Final[str] = "hexjax.norm_stats/1"
STATS_FILENAME: Final[str] = "norm_stats.json"
QUANTILES: Final[tuple[float, float]] = (0.01, 0.99)
_MIN_HALF_RANGE: Final[float] = 1e-6


@dataclass(frozen=True, eq=False)
class NormStats:
    """Per-embodiment q01/q99 of states (E, P, Ds) and actions (E, P, Da), float32.

    ``embodiments[e]`` is the robot name of ``embodiment_id == e`` in every batch.
    ``num_frames[e]`` counts the steps the quantiles were taken over; ``files`` names the episode
    files (relative to the stats file) so a stale statistics file can be noticed.
    """

    embodiments: tuple[str, ...]
    state_q01: Float[np.ndarray, "E P Ds"]
    state_q99: Float[np.ndarray, "E P Ds"]
    action_q01: Float[np.ndarray, "E P Da"]
    action_q99: Float[np.ndarray, "E P Da"]
    num_frames: tuple[int, ...]
    files: tuple[str, ...] = ()

    def index(self, embodiment: str) -> int:
        """The embodiment id of a robot name."""
        if embodiment not in self.embodiments:
            raise UnknownNameError("embodiment", embodiment, self.embodiments)
        return self.embodiments.index(embodiment)

    def normalize_state(
        self, state: Float[Any, "B *T P Ds"], mask: Bool[Any, "B *T P Ds"], emb_id: Int[Any, " B"]
    ) -> Float[Any, "B *T P Ds"]:
        return _normalize(state, mask, emb_id, self.state_q01, self.state_q99)

    def normalize_actions(
        self, actions: Float[Any, "B *T P Da"], mask: Bool[Any, "B *T P Da"], emb_id: Int[Any, " B"]
    ) -> Float[Any, "B *T P Da"]:
        return _normalize(actions, mask, emb_id, self.action_q01, self.action_q99)

    def unnormalize_state(
        self, state: Float[Any, "B *T P Ds"], mask: Bool[Any, "B *T P Ds"], emb_id: Int[Any, " B"]
    ) -> Float[Any, "B *T P Ds"]:
        return _unnormalize(state, mask, emb_id, self.state_q01, self.state_q99)

    def unnormalize_actions(
        self, actions: Float[Any, "B *T P Da"], mask: Bool[Any, "B *T P Da"], emb_id: Int[Any, " B"]
    ) -> Float[Any, "B *T P Da"]:
        """Policy output (in [-1, 1]) -> commands in the robot's units, 0 outside ``mask``."""
        return _unnormalize(actions, mask, emb_id, self.action_q01, self.action_q99)

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write JSON (exact: float32 values round-trip through their repr); atomic rename."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise DataError(f"{path} exists; pass overwrite=True to replace the statistics")
        per_emb = {}
        for e, name in enumerate(self.embodiments):
            per_emb[name] = {
                "num_frames": self.num_frames[e],
                "state_q01": _by_part(self.state_q01[e]),
                "state_q99": _by_part(self.state_q99[e]),
                "action_q01": _by_part(self.action_q01[e]),
                "action_q99": _by_part(self.action_q99[e]),
            }
        doc = {
            "format": STATS_FORMAT,
            "quantiles": list(QUANTILES),
            "parts": list(CANONICAL_PARTS),
            "embodiments": list(self.embodiments),
            "files": list(self.files),
            "stats": per_emb,
        }
        tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> NormStats:
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
            if doc.get("format") != STATS_FORMAT or doc["parts"] != list(CANONICAL_PARTS):
                raise ValueError(f"format {doc.get('format')!r} / parts do not match this hexjax")
            names = tuple(doc["embodiments"])
            per = [doc["stats"][n] for n in names]

            def stack(key: str, width: int) -> np.ndarray:
                out = np.array([[p[key][part] for part in CANONICAL_PARTS] for p in per])
                return out.astype(np.float32).reshape(len(names), len(CANONICAL_PARTS), width)

            return cls(
                embodiments=names,
                state_q01=stack("state_q01", MAX_PART_STATE_DIM),
                state_q99=stack("state_q99", MAX_PART_STATE_DIM),
                action_q01=stack("action_q01", MAX_PART_ACTION_DIM),
                action_q99=stack("action_q99", MAX_PART_ACTION_DIM),
                num_frames=tuple(int(p["num_frames"]) for p in per),
                files=tuple(doc.get("files", ())),
            )
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise DataError(
                f"{path}: cannot read normalisation statistics ({type(err).__name__}: {err}); "
                "delete the file to recompute it from the episodes"
            ) from err


def compute_stats(
    episodes: Iterable[Episode], embodiments: Sequence[str] | None = None, files: Sequence[str] = ()
) -> NormStats:
    """q01/q99 over the valid (masked-in) entries of every step, per embodiment.

    ``embodiments`` fixes the id order (e.g. the pretraining list); by default the sorted names
    seen. Every listed embodiment must occur in ``episodes``. Dims never valid get q01 = q99 = 0.
    """
    # Only the proprioceptive arrays are kept, so the images of a large dataset are not held.
    buckets: dict[str, dict[str, list[np.ndarray]]] = {}
    for ep in episodes:
        bucket = buckets.setdefault(ep.embodiment, {k: [] for k in _KEYS})
        for key in _KEYS:
            bucket[key].append(getattr(ep, key))
    names = tuple(sorted(buckets)) if embodiments is None else tuple(embodiments)
    missing = [n for n in names if n not in buckets]
    unlisted = [n for n in buckets if n not in names]
    if missing or unlisted or not names:
        raise DataError(
            f"cannot compute statistics: embodiments without episodes {missing}, episodes of "
            f"unlisted embodiments {unlisted}; list exactly the robots the data holds"
        )
    quantiles = {key: [] for key in ("state_q01", "state_q99", "action_q01", "action_q99")}
    for name in names:
        arrays = {key: np.concatenate(buckets[name][key]) for key in _KEYS}  # (N, P, D)
        for kind in ("state", "action"):
            q01, q99 = _masked_quantiles(arrays[kind], arrays[f"{kind}_mask"])
            quantiles[f"{kind}_q01"].append(q01)
            quantiles[f"{kind}_q99"].append(q99)
    return NormStats(
        embodiments=names,
        num_frames=tuple(sum(len(s) for s in buckets[n]["state"]) for n in names),
        files=tuple(files),
        **{key: np.stack(val) for key, val in quantiles.items()},
    )


_KEYS = ("state", "state_mask", "action", "action_mask")


def _masked_quantiles(
    values: Float[np.ndarray, "N P D"], mask: Bool[np.ndarray, "N P D"]
) -> tuple[np.ndarray, np.ndarray]:
    masked = np.where(mask, values.astype(np.float64), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: dims never valid
        q = np.nanquantile(masked, QUANTILES, axis=0)  # (2, P, D)
    q = np.nan_to_num(q, nan=0.0).astype(np.float32)
    return q[0], q[1]


def _xp(x: Any):
    """numpy for numpy input, jax.numpy otherwise (imported only when a jax array shows up)."""
    if isinstance(x, np.ndarray | np.generic):
        return np
    import jax.numpy as jnp

    return jnp


def _center_half(emb_id, q01, q99, ndim: int, xp):
    # (E, P, D)[emb_id] -> (B, P, D), then broadcast over any time axes -> (B, 1.., P, D)
    q01 = xp.asarray(q01)[emb_id]
    q99 = xp.asarray(q99)[emb_id]
    shape = (q01.shape[0],) + (1,) * (ndim - 3) + q01.shape[1:]
    center = ((q01 + q99) / 2).reshape(shape)
    half = ((q99 - q01) / 2).reshape(shape)
    return center, xp.where(half > _MIN_HALF_RANGE, half, 1.0)


def _normalize(x, mask, emb_id, q01, q99):
    xp = _xp(x)
    center, half = _center_half(emb_id, q01, q99, x.ndim, xp)
    y = xp.clip((x - center) / half, -1.0, 1.0)
    return xp.where(mask, y, 0.0).astype(xp.float32)


def _unnormalize(y, mask, emb_id, q01, q99):
    xp = _xp(y)
    center, half = _center_half(emb_id, q01, q99, y.ndim, xp)
    return xp.where(mask, y * half + center, 0.0).astype(xp.float32)


def _by_part(array: np.ndarray) -> dict[str, list[float]]:
    return {part: array[i].astype(np.float64).tolist() for i, part in enumerate(CANONICAL_PARTS)}
