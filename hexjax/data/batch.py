"""Training batch assembly: (episode, timestep) samples -> one ``TrainBatch`` of numpy arrays.

Pure numpy, no file access: the dataset picks the samples and hands over decoded episodes. The
field names and shapes are the contract with ``hexjax.vla.batch.Batch`` (documented in
``hexjax.data``); the policy side wraps these arrays into its own struct.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from jaxtyping import Bool, Float, Int, UInt8

from hexjax.data.episode import Episode
from hexjax.data.normalize import NormStats

# texts -> (tokens (B, L) int, mask (B, L) bool); e.g. ``ByteTokenizer(max_len).encode``.
Tokenizer = Callable[[Sequence[str]], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Sample:
    """One batch row: step ``t`` of ``episode``, whose robot has id ``embodiment_id``."""

    episode: Episode
    episode_index: int
    embodiment_id: int
    t: int


@dataclass(frozen=True, eq=False)
class TrainBatch:
    """One training batch (shapes in the ``hexjax.data`` docstring)."""

    state: Float[np.ndarray, "B P Ds"]
    state_mask: Bool[np.ndarray, "B P Ds"]
    part_present: Bool[np.ndarray, "B P"]
    embodiment_id: Int[np.ndarray, " B"]
    action_dim_mask: Bool[np.ndarray, "B P Da"]
    image: UInt8[np.ndarray, "B Hi Wi 3"]
    history_image: UInt8[np.ndarray, "B K Hi Wi 3"]
    history_valid: Bool[np.ndarray, "B K"]
    future_state: Float[np.ndarray, "B H P Ds"]
    future_mask: Bool[np.ndarray, "B H P Ds"]
    actions: Float[np.ndarray, "B T P Da"]
    action_mask: Bool[np.ndarray, "B T P Da"]
    stage: Int[np.ndarray, " B"]
    instruction: tuple[str, ...]
    tokens: Int[np.ndarray, "B L"] | None
    token_mask: Bool[np.ndarray, "B L"] | None
    episode_index: Int[np.ndarray, " B"]  # which dataset episode each row comes from
    timestep: Int[np.ndarray, " B"]  # and at which step

    @property
    def batch_size(self) -> int:
        return self.state.shape[0]


def window(length: int, start: int, size: int, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``start + step * k`` (k < size), clipped into the episode, and their validity."""
    idx = start + step * np.arange(size)  # (size,)
    valid = (idx >= 0) & (idx < length)
    return np.clip(idx, 0, length - 1), valid


def _row(
    ep: Episode, t: int, chunk_len: int, horizon: int, history: int, stride: int
) -> dict[str, np.ndarray]:
    n = len(ep)
    act_idx, act_ok = window(n, t, chunk_len)  # a_t .. a_{t+T-1}
    fut_idx, fut_ok = window(n, t + 1, horizon)  # s_{t+1} .. s_{t+H}
    his_idx, his_ok = window(n, t - history * stride, history, stride)  # oldest first
    action_mask = ep.action_mask[act_idx] & act_ok[:, None, None]  # (T, P, Da)
    future_mask = ep.state_mask[fut_idx] & fut_ok[:, None, None]  # (H, P, Ds)
    return {
        "state": np.where(ep.state_mask[t], ep.state[t], 0.0),
        "state_mask": ep.state_mask[t],
        "part_present": ep.part_present[t],
        "action_dim_mask": ep.action_mask[t],
        "image": ep.image[t],
        "history_image": np.where(his_ok[:, None, None, None], ep.image[his_idx], 0),
        "history_valid": his_ok,
        "future_state": np.where(future_mask, ep.state[fut_idx], 0.0),
        "future_mask": future_mask,
        "actions": np.where(action_mask, ep.action[act_idx], 0.0),
        "action_mask": action_mask,
        "stage": ep.stage[t],
    }


def assemble(
    samples: Sequence[Sample],
    *,
    chunk_len: int,
    horizon: int,
    history: int,
    history_stride: int,
    stats: NormStats | None = None,
    tokenizer: Tokenizer | None = None,
) -> TrainBatch:
    """Stack the rows of ``samples``; normalise with ``stats`` when given (masked entries stay 0).

    Steps past the episode end are zero and masked out of ``actions``/``future_state``; history
    frames before the episode start are zero with ``history_valid`` False.
    """
    rows = [_row(s.episode, s.t, chunk_len, horizon, history, history_stride) for s in samples]
    cols = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    emb_id = np.array([s.embodiment_id for s in samples], np.int32)  # (B,)
    state, future, actions = cols["state"], cols["future_state"], cols["actions"]
    if stats is not None:
        state = stats.normalize_state(state, cols["state_mask"], emb_id)  # (B, P, Ds)
        future = stats.normalize_state(future, cols["future_mask"], emb_id)  # (B, H, P, Ds)
        actions = stats.normalize_actions(actions, cols["action_mask"], emb_id)  # (B, T, P, Da)
    instruction = tuple(s.episode.instruction for s in samples)
    tokens = token_mask = None
    if tokenizer is not None:
        tokens, token_mask = tokenizer(list(instruction))
        tokens, token_mask = np.asarray(tokens, np.int32), np.asarray(token_mask, np.bool_)
    return TrainBatch(
        state=state.astype(np.float32),
        state_mask=cols["state_mask"],
        part_present=cols["part_present"],
        embodiment_id=emb_id,
        action_dim_mask=cols["action_dim_mask"],
        image=cols["image"],
        history_image=cols["history_image"].astype(np.uint8),
        history_valid=cols["history_valid"],
        future_state=future.astype(np.float32),
        future_mask=cols["future_mask"],
        actions=actions.astype(np.float32),
        action_mask=cols["action_mask"],
        stage=cols["stage"].astype(np.int32),
        instruction=instruction,
        tokens=tokens,
        token_mask=token_mask,
        episode_index=np.array([s.episode_index for s in samples], np.int32),
        timestep=np.array([s.t for s in samples], np.int32),
    )
