"""Write and read episodes as MCAP files (topics and schemas: ``hexjax.data.schemas``).

Writing never loses data: steps go to a hidden temporary file in the target folder, which is
renamed over the target only when ``close()`` finished the file (summary, CRCs and footer); an
existing file is never replaced unless ``overwrite=True``. A crash mid-episode leaves the
temporary file, never a truncated episode under the real name.

Reading validates everything it can (magic, record lengths, chunk and data-section CRCs, one
message per step on every topic), and turns any failure into a ``DataError`` that names the file
and the fix, whatever the mcap or image library raised underneath.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Bool, Float, UInt8
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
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
_FIX = (
    "re-record the episode (e.g. `python -m hexjax.make_data ...`), or load the dataset with "
    "skip_bad_files=True to leave this file out"
)


@dataclass(frozen=True)
class EpisodeInfo:
    """What the dataset index needs of a file, read from its summary without decoding chunks."""

    path: Path
    length: int
    embodiment: str
    task: str
    instruction: str
    fps: float
    image_size: tuple[int, int]  # (H, W)
    has_depth: bool
    meta: Mapping[str, Any] = field(default_factory=dict)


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
    ) -> None:
        """Append one step; validated exactly as a one-step ``Episode`` is."""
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
        for name in ("state", "action"):  # JSON numbers; depth is raw bytes and may hold inf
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
        for topic, data in messages.items():
            self._mcap.add_message(
                self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=step
            )
        self._length += 1

    def _register_channels(self) -> None:
        topics = sc.STEP_TOPICS + ((sc.TOPIC_DEPTH,) if self._has_depth else ())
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


@contextlib.contextmanager
def _reading(path: Path) -> Iterator[None]:
    """Any failure while parsing ``path`` becomes a DataError naming the file and the fix."""
    if not path.is_file():
        raise DataError(f"{path}: no such episode file")
    try:
        yield
    except DataError:
        raise
    except Exception as err:  # corrupt input can break any layer: mcap, zstd, json, PIL
        cause = str(err) or "the file ends inside a record"
        raise DataError(
            f"{path}: truncated or corrupt episode file ({type(err).__name__}: {cause}); {_FIX}"
        ) from err


def _parse_metadata(path: Path, fields: Mapping[str, str]) -> dict[str, Any]:
    if fields.get("format") != sc.FORMAT:
        raise DataError(
            f"{path}: episode format {fields.get('format')!r}, this hexjax reads {sc.FORMAT!r}; "
            "convert or re-record the file"
        )
    layout = (json.loads(fields["parts"]), int(fields["state_dim"]), int(fields["action_dim"]))
    if layout != (list(CANONICAL_PARTS), MAX_PART_STATE_DIM, MAX_PART_ACTION_DIM):
        raise DataError(
            f"{path}: recorded for parts/widths {layout}, but hexjax.embodiment.parts defines "
            f"{(list(CANONICAL_PARTS), MAX_PART_STATE_DIM, MAX_PART_ACTION_DIM)}; re-record it"
        )
    return {
        "length": int(fields["length"]),
        "embodiment": fields["embodiment"],
        "task": fields["task"],
        "instruction": fields["instruction"],
        "fps": float(fields["fps"]),
        "image_size": (int(fields["image_height"]), int(fields["image_width"])),
        "has_depth": bool(json.loads(fields["has_depth"])),
        "meta": json.loads(fields["meta"]),
    }


def read_episode_info(path: str | os.PathLike) -> EpisodeInfo:
    """Labels and length of an episode file, from its indexed summary (fast, no chunk decoded).

    Catches truncated files (no footer/summary) and garbage; a corruption inside a chunk is found
    only by ``read_episode``, which checks the CRCs.
    """
    path = Path(path)
    with _reading(path), open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise DataError(f"{path}: the MCAP file has no summary section; {_FIX}")
        records = [m for m in reader.iter_metadata() if m.name == sc.METADATA_NAME]
        if len(records) != 1:
            raise DataError(f"{path}: no `{sc.METADATA_NAME}` metadata record; not a hexjax file")
        info = _parse_metadata(path, records[0].metadata)
        counts = summary.statistics.channel_message_counts
        for channel_id, channel in summary.channels.items():
            if counts.get(channel_id, 0) != info["length"]:
                raise DataError(
                    f"{path}: topic {channel.topic} has {counts.get(channel_id, 0)} messages for "
                    f"{info['length']} steps; {_FIX}"
                )
    return EpisodeInfo(path=path, **info)


def read_episode(path: str | os.PathLike) -> Episode:
    """Decode an episode file completely, validating CRCs and step completeness."""
    path = Path(path)
    with _reading(path):
        topics, metadata = _read_records(path)
        info = _parse_metadata(path, metadata)
        n = info["length"]
        expected = sc.STEP_TOPICS + ((sc.TOPIC_DEPTH,) if info["has_depth"] else ())
        for topic in expected:
            steps = [seq for seq, _ in topics.get(topic, [])]
            if steps != list(range(n)):
                raise DataError(
                    f"{path}: topic {topic} has steps {_summarise(steps)}, expected 0..{n - 1}; "
                    f"{_FIX}"
                )
        state = [sc.decode_parts(d, MAX_PART_STATE_DIM, True) for _, d in topics[sc.TOPIC_STATE]]
        action = [
            sc.decode_parts(d, MAX_PART_ACTION_DIM, False) for _, d in topics[sc.TOPIC_ACTION]
        ]
        labels = [sc.decode_labels(d) for _, d in topics[sc.TOPIC_LABELS]]
        images = [sc.decode_image(d) for _, d in topics[sc.TOPIC_IMAGE]]
        depth = None
        if info["has_depth"]:
            depth = np.stack([sc.decode_depth(d) for _, d in topics[sc.TOPIC_DEPTH]])
        return Episode(
            state=np.stack([s[0] for s in state]),
            state_mask=np.stack([s[1] for s in state]),
            part_present=np.stack([s[2] for s in state]),
            action=np.stack([a[0] for a in action]),
            action_mask=np.stack([a[1] for a in action]),
            image=np.stack(images),
            stage=np.array([lab[0] for lab in labels], np.int32),
            success=np.array([lab[1] for lab in labels], np.bool_),
            depth=depth,
            instruction=info["instruction"],
            embodiment=info["embodiment"],
            task=info["task"],
            fps=info["fps"],
            meta=info["meta"],
        )


def _read_records(path: Path) -> tuple[dict[str, list[tuple[int, bytes]]], Mapping[str, str]]:
    """One sequential pass over every record, CRCs checked; messages grouped by topic."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    topics: dict[str, list[tuple[int, bytes]]] = {}
    metadata: Mapping[str, str] | None = None
    with open(path, "rb") as f:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                topic = channels[record.channel_id].topic
                topics.setdefault(topic, []).append((record.sequence, record.data))
            elif isinstance(record, Metadata) and record.name == sc.METADATA_NAME:
                metadata = record.metadata
    if metadata is None:
        raise DataError(f"{path}: no `{sc.METADATA_NAME}` metadata record; not a hexjax file")
    for messages in topics.values():
        messages.sort(key=lambda item: item[0])
    return topics, metadata


def _summarise(steps: list[int]) -> str:
    if not steps:
        return "none"
    return f"{steps[0]}..{steps[-1]} ({len(steps)} messages)"
