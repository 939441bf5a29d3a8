"""Read episodes from MCAP files (topics and schemas: ``hexjax.data.schemas``; writing:
``hexjax.data.mcap_writer``).

Reading validates everything it can (magic, record lengths, chunk and data-section CRCs, one
message per step on every topic), and turns any failure into a ``DataError`` that names the file
and the fix, whatever the mcap or image library raised underneath. Files written before an
optional topic existed (no ``has_*`` key in their metadata) read as not having it.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from hexjax.data import schemas as sc
from hexjax.data.episode import Episode
from hexjax.embodiment.parts import CANONICAL_PARTS, MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM
from hexjax.errors import DataError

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
    has_qpos: bool = False  # raw MuJoCo qpos on /qpos; False for files from before the topic
    meta: Mapping[str, Any] = field(default_factory=dict)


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
        "has_qpos": bool(json.loads(fields.get("has_qpos", "false"))),  # absent in older files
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
        optional = tuple(t for t, key in sc.OPTIONAL_TOPICS.items() if info[key])
        expected = sc.STEP_TOPICS + optional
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
        qpos = None
        if info["has_qpos"]:
            qpos = np.stack([sc.decode_qpos(d) for _, d in topics[sc.TOPIC_QPOS]])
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
            qpos=qpos,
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
