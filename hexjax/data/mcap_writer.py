"""Write episodes as MCAP files (topics and schemas: ``hexjax.data.schemas``; reading:
``hexjax.data.mcap_reader``).

Writing never loses data: steps go to a hidden temporary file in the target folder, which is
renamed over the target only when ``close()`` finished the file (summary, CRCs and footer); an
existing file is never replaced unless ``overwrite=True``. A crash mid-episode leaves the
temporary file, never a truncated episode under the real name.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Bool, Float, UInt8
from mcap.writer import CompressionType, Writer

from hexjax.data import schemas as sc
from hexjax.data.episode import DEFAULT_FPS, Episode, InvalidEpisodeError
from hexjax.embodiment.parts import CANONICAL_PARTS, MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM
from hexjax.errors import DataError

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class EpisodeWriter:
    """Stream one episode to ``path`` step by step; use as a context manager.

    ``with EpisodeWriter(path, embodiment="g1", task="pour", instruction="...") as w:
    w.add_step(...)``. Leaving the block normally finishes the file; leaving it by an exception
    deletes the temporary file and leaves ``path`` untouched.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        embodiment: str,
        task: str,
        instruction: str,
        fps: float = DEFAULT_FPS,
        meta: Mapping[str, Any] | None = None,
        image_format: str = "png",
        compression: str = "zstd",
        overwrite: bool = False,
    ):
        self.path = Path(path)
        if image_format not in sc.IMAGE_FORMATS:
            raise InvalidEpisodeError(
                f"image_format {image_format!r}: use one of {sc.IMAGE_FORMATS} "
                "(png is lossless and the default; jpeg is smaller but not exact)"
            )
        if compression not in _COMPRESSION:
            raise InvalidEpisodeError(
                f"compression {compression!r}: use one of {list(_COMPRESSION)}"
            )
        _refuse_overwrite(self.path, overwrite)
        self._labels = dict(
            embodiment=embodiment, task=task, instruction=instruction, fps=fps, meta=meta or {}
        )
        self._overwrite = overwrite
        self._image_format = image_format
        self._length = 0
        self._image_size: tuple[int, int] | None = None
        self._has_depth: bool | None = None
        self._nq: int | None = None  # qpos width of the first step; 0 = recorded without qpos
        self._channels: dict[str, int] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Hidden (dot) name in the target folder: same file system for the final rename, and
        # skipped by Dataset folder scans if a crash leaves it behind.
        fd, tmp = tempfile.mkstemp(
            dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".partial"
        )
        self._tmp = Path(tmp)
        self._file = os.fdopen(fd, "wb")  # closed by close() or abort()
        self._done = False
        self._mcap = Writer(
            self._file, compression=_COMPRESSION[compression], enable_data_crcs=True
        )
        self._mcap.start(profile="", library="hexjax.data")

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __len__(self) -> int:
        return self._length

    def add_step(
        self,
        *,
        state: Float[np.ndarray, "P Ds"],
        state_mask: Bool[np.ndarray, "P Ds"],
        part_present: Bool[np.ndarray, " P"],
        action: Float[np.ndarray, "P Da"],
        action_mask: Bool[np.ndarray, "P Da"],
        image: UInt8[np.ndarray, "H W 3"],
        stage: int = 0,
        success: bool = False,
        depth: Float[np.ndarray, "H W"] | None = None,
        qpos: Float[np.ndarray, " nq"] | None = None,
    ) -> None:
        """Append one step; validated exactly as a one-step ``Episode`` is.

        ``depth`` and ``qpos`` (the raw MuJoCo ``qpos``, for replaying the floating base) are
        optional, but given on every step of the episode or on none.
        """
        one = Episode(
            state=np.asarray(state)[None],
            state_mask=np.asarray(state_mask)[None],
            part_present=np.asarray(part_present)[None],
            action=np.asarray(action)[None],
            action_mask=np.asarray(action_mask)[None],
            image=np.asarray(image)[None],
            stage=np.asarray([stage], np.int64),
            success=np.asarray([success], np.bool_),
            depth=None if depth is None else np.asarray(depth)[None],
            qpos=None if qpos is None else np.asarray(qpos)[None],
            **self._labels,
        )
        self._write_step(one, 0)

    def add_episode_steps(self, episode: Episode) -> None:
        """Append every step of an already validated episode (its labels must match)."""
        for key, value in self._labels.items():
            if key != "meta" and getattr(episode, key) != value:
                raise InvalidEpisodeError(
                    f"episode {key} {getattr(episode, key)!r} differs from the writer's {value!r}"
                )
        for t in range(len(episode)):
            self._write_step(episode, t)

    def _write_step(self, ep: Episode, t: int) -> None:
        if self._file.closed:
            raise DataError(f"{self.path}: the episode writer is already closed")
        step = self._length
        if self._image_size is None:
            self._image_size, self._has_depth = ep.image_size, ep.depth is not None
            self._nq = 0 if ep.qpos is None else ep.qpos.shape[1]
            self._register_channels()
        if ep.image_size != self._image_size:
            raise InvalidEpisodeError(
                f"step {step}: image size {ep.image_size} differs from the first step's "
                f"{self._image_size}; one episode has one camera resolution"
            )
        if (ep.depth is not None) != self._has_depth:
            raise InvalidEpisodeError(
                f"step {step}: depth given on some steps only; record it on all steps or none"
            )
        if (ep.qpos is not None) != bool(self._nq):
            raise InvalidEpisodeError(
                f"step {step}: qpos given on some steps only; record it on all steps or none"
            )
        if ep.qpos is not None and ep.qpos.shape[1] != self._nq:
            raise InvalidEpisodeError(
                f"step {step}: qpos has {ep.qpos.shape[1]} values, the first step had {self._nq}; "
                "one episode has one MuJoCo model"
            )
        finite = ("state", "action") + (("qpos",) if self._nq else ())
        for name in finite:  # JSON numbers; depth is raw bytes and may hold inf
            if not np.isfinite(getattr(ep, name)[t]).all():
                raise InvalidEpisodeError(
                    f"step {step}: `{name}` holds NaN or infinity; demonstrations must be finite "
                    "(check the expert or the simulation for instability)"
                )
        ns = sc.log_time_ns(step, ep.fps)
        messages = {
            sc.TOPIC_STATE: sc.encode_parts(
                ns, step, ep.state[t], ep.state_mask[t], ep.part_present[t]
            ),
            sc.TOPIC_ACTION: sc.encode_parts(ns, step, ep.action[t], ep.action_mask[t], None),
            sc.TOPIC_LABELS: sc.encode_labels(ns, step, ep.stage[t], ep.success[t]),
            sc.TOPIC_IMAGE: sc.encode_image(ns, ep.image[t], self._image_format),
        }
        if self._has_depth:
            messages[sc.TOPIC_DEPTH] = sc.encode_depth(ns, ep.depth[t])
        if self._nq:
            messages[sc.TOPIC_QPOS] = sc.encode_qpos(ns, step, ep.qpos[t])
        for topic, data in messages.items():
            self._mcap.add_message(
                self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=step
            )
        self._length += 1

    def _register_channels(self) -> None:
        recorded = {sc.TOPIC_DEPTH: self._has_depth, sc.TOPIC_QPOS: bool(self._nq)}
        topics = sc.STEP_TOPICS + tuple(t for t in sc.OPTIONAL_TOPICS if recorded[t])
        for topic in topics:
            name, schema = sc.SCHEMAS[topic]
            schema_id = self._mcap.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._mcap.register_channel(topic, "json", schema_id)

    def close(self) -> Path:
        """Finish the file and move it to ``path``; returns ``path``."""
        if self._done:
            return self.path
        if self._file.closed:
            raise DataError(f"{self.path}: the episode was aborted; nothing to close")
        if self._length == 0:
            self.abort()
            raise InvalidEpisodeError(f"{self.path}: no steps were added; nothing written")
        labels = self._labels
        height, width = self._image_size
        self._mcap.add_metadata(
            sc.METADATA_NAME,
            {
                "format": sc.FORMAT,
                "instruction": labels["instruction"],
                "embodiment": labels["embodiment"],
                "task": labels["task"],
                "fps": repr(float(labels["fps"])),
                "length": str(self._length),
                "image_height": str(height),
                "image_width": str(width),
                "image_format": self._image_format,
                "has_depth": json.dumps(self._has_depth),
                "has_qpos": json.dumps(bool(self._nq)),
                "parts": json.dumps(list(CANONICAL_PARTS)),
                "state_dim": str(MAX_PART_STATE_DIM),
                "action_dim": str(MAX_PART_ACTION_DIM),
                "meta": json.dumps(dict(labels["meta"]), allow_nan=False),
            },
        )
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if self.path.exists() and not self._overwrite:  # it appeared while recording
            raise DataError(
                f"{self.path} appeared while recording; the episode is kept in {self._tmp}"
            )
        os.chmod(self._tmp, 0o644)  # mkstemp creates 0600; episodes are meant to be shared
        os.replace(self._tmp, self.path)
        self._done = True
        return self.path

    def abort(self) -> None:
        """Drop the episode: close and delete the temporary file; ``path`` is left as it was."""
        if not self._file.closed:
            self._file.close()
        self._tmp.unlink(missing_ok=True)


def write_episode(
    path: str | os.PathLike,
    episode: Episode,
    *,
    image_format: str = "png",
    compression: str = "zstd",
    overwrite: bool = False,
) -> Path:
    """Write a whole episode to ``path`` (``.mcap``); refuses to replace a file unless asked."""
    writer = EpisodeWriter(
        path,
        embodiment=episode.embodiment,
        task=episode.task,
        instruction=episode.instruction,
        fps=episode.fps,
        meta=episode.meta,
        image_format=image_format,
        compression=compression,
        overwrite=overwrite,
    )
    with writer:
        writer.add_episode_steps(episode)
    return writer.path


def _refuse_overwrite(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise DataError(f"{path} exists; pass overwrite=True to replace it, or choose a new path")
