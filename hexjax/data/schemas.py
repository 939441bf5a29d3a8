"""MCAP topics and JSON schemas of a hexjax episode file, and the per-message codecs.

Why JSON + jsonschema (and not raw bytes in a custom schema):
    Foxglove decodes ``messageEncoding: json`` channels whose schema encoding is ``jsonschema``
    with no plugin, so every channel of our files opens, and numeric fields can be plotted
    (``/state.parts.left_arm.values[0]``). Per step the state and action are ~450 numbers, small
    next to the camera frame, and the MCAP chunks are zstd-compressed, so JSON costs little. The
    round trip stays exact: a float32 widened to float64 is written with Python's shortest
    repr, which parses back to the same float64 and so to the same float32 bits. JSON has no
    NaN or infinity, so the writer refuses non-finite values (a NaN in a demonstration is a bug
    in the producer, better caught at recording time than at training time).

Camera frames use Foxglove's own schemas so its Image panel shows them: ``foxglove.CompressedImage``
(PNG by default: lossless, so the round trip is exact; JPEG is offered, and is lossy) and
``foxglove.RawImage`` with encoding ``32FC1`` (raw little-endian float32, exact) for depth. In
JSON, their ``data`` bytes are base64 strings.

Topics (one message per step on each; the optional ones exist only when recorded, as the
``has_depth`` / ``has_qpos`` metadata fields say):
    /state          hexjax.PartState          canonical per-part state, mask and presence
    /action         hexjax.PartAction         canonical per-part action and mask
    /labels         hexjax.StepLabels         stage and success flag
    /camera/image   foxglove.CompressedImage  head camera RGB (PNG or JPEG)
    /camera/depth   foxglove.RawImage         optional head camera depth, 32FC1
    /qpos           hexjax.Qpos               optional raw MuJoCo ``qpos`` (nq numbers, the
                                              floating-base pose included) for replay; JSON
                                              numbers, exact like the state

Episode-level labels (instruction, embodiment, task, fps, length, free-form meta) go in one MCAP
metadata record, ``hexjax.episode``: the summary section indexes it, so a dataset reads it
without decompressing any chunk, and Foxglove lists it in its metadata panel. Every message's
MCAP ``sequence`` is its step index and its log time is ``step / fps`` seconds.
"""

from __future__ import annotations

import base64
import io
import json
from typing import Any, Final

import numpy as np
from PIL import Image

from hexjax.embodiment.parts import CANONICAL_PARTS, MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM

FORMAT: Final[str] = "hexjax.episode/1"  # bump when a topic or field changes meaning
METADATA_NAME: Final[str] = "hexjax.episode"
FRAME_ID: Final[str] = "head_camera"
IMAGE_FORMATS: Final[tuple[str, ...]] = ("png", "jpeg")

TOPIC_STATE: Final[str] = "/state"
TOPIC_ACTION: Final[str] = "/action"
TOPIC_LABELS: Final[str] = "/labels"
TOPIC_IMAGE: Final[str] = "/camera/image"
TOPIC_DEPTH: Final[str] = "/camera/depth"
TOPIC_QPOS: Final[str] = "/qpos"
STEP_TOPICS: Final[tuple[str, ...]] = (TOPIC_STATE, TOPIC_ACTION, TOPIC_LABELS, TOPIC_IMAGE)
# Recorded only when present: topic -> its ``has_*`` metadata key (missing key: not recorded).
OPTIONAL_TOPICS: Final[dict[str, str]] = {TOPIC_DEPTH: "has_depth", TOPIC_QPOS: "has_qpos"}

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_B64 = {"type": "string", "contentEncoding": "base64"}


def _parts_schema(width: int, with_presence: bool) -> dict[str, Any]:
    part: dict[str, Any] = {
        "type": "object",
        "properties": {
            "values": {"type": "array", "items": {"type": "number"}, "minItems": width},
            "mask": {"type": "array", "items": {"type": "boolean"}, "minItems": width},
        },
    }
    if with_presence:
        part["properties"]["present"] = {"type": "boolean"}
    return {"type": "object", "properties": {name: part for name in CANONICAL_PARTS}}


def _step_schema(title: str, description: str, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIME, "step": {"type": "integer"}, **extra},
    }


# (schema name, schema dict) per topic; the Foxglove names must be exactly these.
SCHEMAS: Final[dict[str, tuple[str, dict[str, Any]]]] = {
    TOPIC_STATE: (
        "hexjax.PartState",
        _step_schema(
            "hexjax.PartState",
            f"Canonical per-part state, padded to {MAX_PART_STATE_DIM} values per part",
            {"parts": _parts_schema(MAX_PART_STATE_DIM, with_presence=True)},
        ),
    ),
    TOPIC_ACTION: (
        "hexjax.PartAction",
        _step_schema(
            "hexjax.PartAction",
            f"Canonical per-part action, padded to {MAX_PART_ACTION_DIM} values per part",
            {"parts": _parts_schema(MAX_PART_ACTION_DIM, with_presence=False)},
        ),
    ),
    TOPIC_LABELS: (
        "hexjax.StepLabels",
        _step_schema(
            "hexjax.StepLabels",
            "Task stage and success flag of the step",
            {"stage": {"type": "integer"}, "success": {"type": "boolean"}},
        ),
    ),
    TOPIC_IMAGE: (
        "foxglove.CompressedImage",
        {
            "title": "foxglove.CompressedImage",
            "type": "object",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "data": _B64,
                "format": {"type": "string"},
            },
        },
    ),
    TOPIC_DEPTH: (
        "foxglove.RawImage",
        {
            "title": "foxglove.RawImage",
            "type": "object",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "width": {"type": "integer"},
                "height": {"type": "integer"},
                "encoding": {"type": "string"},
                "step": {"type": "integer"},
                "data": _B64,
            },
        },
    ),
    TOPIC_QPOS: (
        "hexjax.Qpos",
        _step_schema(
            "hexjax.Qpos",
            "Raw MuJoCo qpos of the step (model order; free joint: xyz, quaternion wxyz, ...)",
            {"qpos": {"type": "array", "items": {"type": "number"}, "minItems": 1}},
        ),
    ),
}


def log_time_ns(step: int, fps: float) -> int:
    return round(step * 1e9 / fps)


def _stamp(time_ns: int) -> dict[str, int]:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}


def _dumps(message: dict[str, Any]) -> bytes:
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


# --- encoders: one step's arrays -> JSON message bytes ------------------------------------------


def encode_parts(
    time_ns: int, step: int, values: np.ndarray, mask: np.ndarray, present: np.ndarray | None
) -> bytes:
    """(P, D) float32 values + (P, D) bool mask (+ (P,) presence) -> a PartState/PartAction."""
    parts = {}
    as_float = values.astype(np.float64).tolist()  # exact widening; repr round-trips
    as_bool = mask.tolist()
    for i, name in enumerate(CANONICAL_PARTS):
        parts[name] = {"values": as_float[i], "mask": as_bool[i]}
        if present is not None:
            parts[name]["present"] = bool(present[i])
    return _dumps({"timestamp": _stamp(time_ns), "step": step, "parts": parts})


def encode_labels(time_ns: int, step: int, stage: int, success: bool) -> bytes:
    return _dumps(
        {"timestamp": _stamp(time_ns), "step": step, "stage": int(stage), "success": bool(success)}
    )


def encode_image(time_ns: int, image: np.ndarray, image_format: str) -> bytes:
    """(H, W, 3) uint8 -> foxglove.CompressedImage (PNG: lossless; JPEG quality 95: lossy)."""
    buffer = io.BytesIO()
    if image_format == "png":
        Image.fromarray(image, "RGB").save(buffer, format="PNG", compress_level=3)
    else:
        Image.fromarray(image, "RGB").save(buffer, format="JPEG", quality=95)
    return _dumps(
        {
            "timestamp": _stamp(time_ns),
            "frame_id": FRAME_ID,
            "data": base64.b64encode(buffer.getvalue()).decode("ascii"),
            "format": image_format,
        }
    )


def encode_depth(time_ns: int, depth: np.ndarray) -> bytes:
    """(H, W) float32 -> foxglove.RawImage ``32FC1`` with little-endian bytes (exact)."""
    h, w = depth.shape
    raw = np.ascontiguousarray(depth, dtype="<f4").tobytes()
    return _dumps(
        {
            "timestamp": _stamp(time_ns),
            "frame_id": FRAME_ID,
            "width": w,
            "height": h,
            "encoding": "32FC1",
            "step": 4 * w,
            "data": base64.b64encode(raw).decode("ascii"),
        }
    )


def encode_qpos(time_ns: int, step: int, qpos: np.ndarray) -> bytes:
    """(nq,) float32 -> a hexjax.Qpos; widened to float64 like the parts, so exact."""
    values = qpos.astype(np.float64).tolist()
    return _dumps({"timestamp": _stamp(time_ns), "step": step, "qpos": values})


# --- decoders: JSON message bytes -> arrays (raise ValueError/KeyError on a malformed message) --


def decode_parts(
    data: bytes, width: int, with_presence: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    parts = json.loads(data)["parts"]
    rows = [parts[name] for name in CANONICAL_PARTS]
    values = np.array([r["values"] for r in rows], dtype=np.float64).astype(np.float32)
    mask = np.array([r["mask"] for r in rows], dtype=np.bool_)
    if values.shape != (len(CANONICAL_PARTS), width) or mask.shape != values.shape:
        raise ValueError(f"part arrays have shape {values.shape}, expected (P, {width})")
    present = np.array([r["present"] for r in rows], np.bool_) if with_presence else None
    return values, mask, present


def decode_labels(data: bytes) -> tuple[int, bool]:
    message = json.loads(data)
    return int(message["stage"]), bool(message["success"])


def decode_image(data: bytes) -> np.ndarray:
    message = json.loads(data)
    with Image.open(io.BytesIO(base64.b64decode(message["data"], validate=True))) as image:
        if image.mode != "RGB":
            raise ValueError(f"camera frame has mode {image.mode}, expected RGB")
        return np.asarray(image, dtype=np.uint8).copy()


def decode_depth(data: bytes) -> np.ndarray:
    message = json.loads(data)
    if message["encoding"] != "32FC1":
        raise ValueError(f"depth encoding {message['encoding']!r}, expected '32FC1'")
    raw = base64.b64decode(message["data"], validate=True)
    shape = (int(message["height"]), int(message["width"]))
    return np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)


def decode_qpos(data: bytes) -> np.ndarray:
    qpos = np.array(json.loads(data)["qpos"], dtype=np.float64).astype(np.float32)
    if qpos.ndim != 1 or qpos.size < 1:
        raise ValueError(f"qpos has shape {qpos.shape}, expected (nq,) with nq >= 1")
    return qpos
