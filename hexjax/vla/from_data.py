"""The one boundary between the dataset reader and the policy: ``TrainBatch`` -> ``Batch``.

``hexjax.data`` yields numpy ``TrainBatch`` rows with the field names of the policy's contract
(``hexjax.vla.batch``); this module checks that a dataset was cut for a given ``HexConfig``
(camera size, chunk, horizon, history, embodiment count, tokens), and regroups the arrays into
the policy's ``Observation`` / ``Batch`` structs. Arrays stay numpy on the host: placing them on
devices (and splitting them over the mesh) is ``hexjax.vla.sharding.shard_batch``'s job.

    cfg = get_config("small")
    ds = Dataset(paths, dataset_config(cfg, batch_size=16), tokenizer=tokenizer_for(cfg))
    check_dataset(cfg, ds)
    batch = to_batch(ds.sample(0), cfg)      # hexjax.vla.Batch of numpy arrays
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from hexjax.data import Dataset, DatasetConfig, NormStats, TrainBatch
from hexjax.data.batch import Tokenizer
from hexjax.errors import ConfigError, DataError
from hexjax.vla.batch import Batch, Observation
from hexjax.vla.config import HexConfig
from hexjax.vla.tokenizer import ByteTokenizer


def tokenizer_for(config: HexConfig) -> Tokenizer:
    """The tokenizer callable a ``Dataset`` needs for ``config`` (padded to its text length)."""
    return ByteTokenizer(config.vlm.max_text_len).encode


def dataset_config(config: HexConfig, batch_size: int, **overrides) -> DatasetConfig:
    """A ``DatasetConfig`` whose chunk, horizon and history are the model's."""
    return DatasetConfig(
        batch_size=batch_size,
        chunk_len=config.action.chunk_len,
        horizon=config.upp.horizon,
        history=config.history,
        **overrides,
    )


def check_dataset(config: HexConfig, dataset: Dataset) -> None:
    """Refuse a dataset that cannot feed ``config`` (raises ``ConfigError`` naming the fix)."""
    size = config.vlm.image_size
    if tuple(dataset.image_size) != (size, size):
        raise ConfigError(
            f"episodes under {dataset.root} have {dataset.image_size[0]}x{dataset.image_size[1]}"
            f" camera images but config {config.name!r} expects {size}x{size}; record at that "
            f"size or pass --model.vlm.image-size {dataset.image_size[0]} (square images only)"
        )
    dc = dataset.config
    wanted = {
        "chunk_len": config.action.chunk_len,
        "horizon": config.upp.horizon,
        "history": config.history,
    }
    for name, value in wanted.items():
        if getattr(dc, name) != value:
            raise ConfigError(
                f"DatasetConfig.{name} = {getattr(dc, name)} but the model needs {value}; build "
                "the DatasetConfig with hexjax.vla.from_data.dataset_config"
            )
    check_embodiments(config, dataset.embodiments)
    if dataset.tokenizer is None:
        raise ConfigError(
            "the Dataset has no tokenizer, so its batches carry no tokens; pass "
            "tokenizer=hexjax.vla.from_data.tokenizer_for(config)"
        )


def check_embodiments(config: HexConfig, embodiments: Sequence[str]) -> None:
    if len(embodiments) > config.num_embodiments:
        raise ConfigError(
            f"the data holds {len(embodiments)} embodiments {tuple(embodiments)} but config "
            f"{config.name!r} has encoder banks for {config.num_embodiments}; pass "
            f"--model.num-embodiments {len(embodiments)} (a new model) or fewer datasets"
        )


def to_observation(tb: TrainBatch, config: HexConfig | None = None) -> Observation:
    """The ``Observation`` half of a ``TrainBatch`` (numpy arrays, no copies)."""
    if tb.tokens is None or tb.token_mask is None:
        raise ConfigError(
            "this TrainBatch has no tokens; build the Dataset with "
            "tokenizer=hexjax.vla.from_data.tokenizer_for(config) (a ByteTokenizer)"
        )
    if config is not None and tb.tokens.shape[1] != config.vlm.max_text_len:
        raise ConfigError(
            f"tokens are {tb.tokens.shape[1]} long but config {config.name!r} reads "
            f"{config.vlm.max_text_len}; use tokenizer_for(config)"
        )
    return Observation(
        image=tb.image,  # (B, Hi, Wi, 3) uint8
        tokens=tb.tokens.astype(np.int32),  # (B, L)
        token_mask=tb.token_mask.astype(bool),  # (B, L)
        state=tb.state,  # (B, P, Ds) float32
        state_mask=tb.state_mask,  # (B, P, Ds) bool
        part_present=tb.part_present,  # (B, P) bool
        embodiment_id=tb.embodiment_id.astype(np.int32),  # (B,)
        action_dim_mask=tb.action_dim_mask,  # (B, P, Da) bool
    )


def to_batch(tb: TrainBatch, config: HexConfig | None = None) -> Batch:
    """A policy ``Batch`` from a dataset ``TrainBatch``; with ``config``, shapes are checked.

    ``stage``, ``instruction``, ``episode_index`` and ``timestep`` are not model inputs and are
    dropped here.
    """
    batch = Batch(
        obs=to_observation(tb, config),
        history_image=tb.history_image,  # (B, K, Hi, Wi, 3) uint8
        history_valid=tb.history_valid,  # (B, K) bool
        actions=tb.actions,  # (B, T, P, Da) float32
        action_mask=tb.action_mask,  # (B, T, P, Da) bool
        future_state=tb.future_state,  # (B, H, P, Ds) float32
        future_mask=tb.future_mask,  # (B, H, P, Ds) bool
    )
    if config is not None:
        _check_shapes(batch, config)
    return batch


def _check_shapes(batch: Batch, config: HexConfig) -> None:
    b, k, p = batch.obs.batch_size, config.history, config.num_parts
    s, t, h = config.vlm.image_size, config.action.chunk_len, config.upp.horizon
    ds, da = config.state_dim, config.action_dim
    expected = {
        "obs.image": (b, s, s, 3),
        "obs.state": (b, p, ds),
        "obs.action_dim_mask": (b, p, da),
        "history_image": (b, k, s, s, 3),
        "actions": (b, t, p, da),
        "future_state": (b, h, p, ds),
    }
    for name, shape in expected.items():
        obj = batch
        for attr in name.split("."):
            obj = getattr(obj, attr)
        if tuple(obj.shape) != shape:
            raise ConfigError(
                f"batch field {name} has shape {tuple(obj.shape)}, config {config.name!r} "
                f"expects {shape}; cut the dataset with hexjax.vla.from_data.dataset_config"
            )
    emb = np.asarray(batch.obs.embodiment_id)
    if emb.size and (emb.min() < 0 or emb.max() >= config.num_embodiments):
        raise ConfigError(
            f"embodiment ids {sorted(set(emb.tolist()))} outside the model's "
            f"[0, {config.num_embodiments}); pass --model.num-embodiments {int(emb.max()) + 1}"
        )


def extend_stats(base: NormStats, new: NormStats) -> NormStats:
    """Statistics over the embodiment table ``base.embodiments`` + the new robots of ``new``.

    Fine-tuning keeps a pretrained model's embodiment ids (row ``e`` of every encoder bank
    belongs to robot ``base.embodiments[e]``); robots first seen in the fine-tuning data get the
    next ids. Where ``new`` covers a robot, its statistics (those of the fine-tuning data) win.
    """
    table = tuple(base.embodiments) + tuple(n for n in new.embodiments if n not in base.embodiments)
    if not table:
        raise DataError("no embodiments in either statistics table")

    def rows(name: str) -> tuple[int, NormStats]:
        src = new if name in new.embodiments else base
        return src.embodiments.index(name), src

    fields = {}
    for key in ("state_q01", "state_q99", "action_q01", "action_q99"):
        fields[key] = np.stack([getattr(src, key)[i] for i, src in map(rows, table)])
    frames = tuple(src.num_frames[i] for i, src in map(rows, table))
    return dataclasses.replace(
        base, embodiments=table, num_frames=frames, files=new.files, **fields
    )
