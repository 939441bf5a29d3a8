"""A VLA training dataset over many MCAP episode files and embodiments.

Construction indexes every file once (labels and length from the MCAP summary; with ``verify``,
a full CRC-checked decode too, which warms the episode cache), fixes the embodiment-id table and
the normalisation statistics, and resolves the mixture weights. After that, batch ``i`` is a pure
function of ``(seed, i)``: ``sample(i)`` and the prefetching ``batches()`` agree row for row, and
a resumed run continues with the same stream by starting at its step.

Mixture sampling: each row first draws a group (an embodiment, or a task with
``mix_by="task"``) with probability proportional to its weight, then a step uniformly among all
steps of that group. Without weights every step of the dataset is equally likely.
"""

from __future__ import annotations

import os
import threading
import warnings
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from jaxtyping import Bool, Float, Int

from hexjax.data.batch import Sample, Tokenizer, TrainBatch, assemble
from hexjax.data.episode import Episode
from hexjax.data.mcap_reader import EpisodeInfo, read_episode, read_episode_info
from hexjax.data.normalize import STATS_FILENAME, NormStats, compute_stats
from hexjax.errors import ConfigError, DataError, UnknownNameError


@dataclass(frozen=True)
class DatasetConfig:
    """How batches are cut from the episodes.

    Attributes:
        batch_size: rows per batch (official: 16 per device).
        chunk_len: T, the action chunk (HEX: 100 steps at 50 Hz).
        horizon: H, future states for the UPP loss (HEX: 50).
        history: K = tau_v, past frames for the history query cache (HEX: 2).
        history_stride: steps between history frames. 20 = the policy's replanning period (a new
            inference every 0.4 s at 50 Hz), i.e. the frames the cache really holds at rollout.
        mix_by: mixture groups: ``"embodiment"`` or ``"task"``.
        weights: group name -> weight (>= 0); groups not named get 0, 0 excludes a group.
            None samples every step equally.
        normalize: apply the q01/q99 statistics to state, future state and actions.
        cache_bytes: memory budget of decoded episodes (LRU); larger datasets re-decode files.
        verify: fully decode every file at construction (CRCs, every step). Catches corruption
            inside a chunk up front, which ``skip_bad_files`` can then leave out; costs one read.
        seed: batch ``i`` is drawn from ``default_rng([seed, i])``.
        prefetch: batches assembled ahead by a background thread in ``batches()`` (0: none).
    """

    batch_size: int = 16
    chunk_len: int = 100
    horizon: int = 50
    history: int = 2
    history_stride: int = 20
    mix_by: Literal["embodiment", "task"] = "embodiment"
    weights: Mapping[str, float] | None = None
    normalize: bool = True
    cache_bytes: int = 2 << 30
    verify: bool = True
    seed: int = 0
    prefetch: int = 2

    def __post_init__(self):
        for name in ("batch_size", "chunk_len", "horizon", "history_stride"):
            if getattr(self, name) < 1:
                raise ConfigError(f"DatasetConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("history", "cache_bytes", "prefetch"):
            if getattr(self, name) < 0:
                raise ConfigError(f"DatasetConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.mix_by not in ("embodiment", "task"):
            raise ConfigError(f"DatasetConfig.mix_by {self.mix_by!r}: use 'embodiment' or 'task'")
        bad = {k: w for k, w in (self.weights or {}).items() if not (np.isfinite(w) and w >= 0)}
        if bad:
            raise ConfigError(f"DatasetConfig.weights must be finite and >= 0, got {bad}")


class Dataset:
    """Episodes from ``paths`` (files, folders searched recursively for ``*.mcap``, or a list).

    Args:
        config: batch layout, mixture and loading options.
        skip_bad_files: leave out files that fail to load (warning; see ``skipped``) instead of
            raising the first ``DataError``.
        tokenizer: ``texts -> (tokens, mask)``; without one, batches carry only ``instruction``.
        stats: a ``NormStats``, a path to a saved one, or None: ``norm_stats.json`` in the data
            folder, computed from the episodes and saved there if absent.
        embodiments: the embodiment-id table (e.g. the pretraining robots); default: that of the
            statistics file, else the sorted robot names of the data.
    """

    def __init__(
        self,
        paths: str | os.PathLike | Sequence[str | os.PathLike],
        config: DatasetConfig | None = None,
        *,
        skip_bad_files: bool = False,
        tokenizer: Tokenizer | None = None,
        stats: NormStats | str | os.PathLike | None = None,
        embodiments: Sequence[str] | None = None,
    ):
        self.config = config or DatasetConfig()
        self.tokenizer = tokenizer
        self.skipped: list[tuple[Path, str]] = []
        self._cache: OrderedDict[int, Episode] = OrderedDict()
        self._cache_used = 0
        self._lock = threading.Lock()
        files, self.root = _resolve_files(paths)
        self.episodes: list[EpisodeInfo] = self._index(files, skip_bad_files)
        sizes = {info.image_size for info in self.episodes}
        if len(sizes) > 1:
            by_size = {s: [i.path.name for i in self.episodes if i.image_size == s] for s in sizes}
            raise DataError(
                f"episodes mix camera sizes {by_size}; record one resolution per dataset"
            )
        self.image_size: tuple[int, int] = sizes.pop()
        self.stats = self._resolve_stats(stats, embodiments)
        self.embodiments: tuple[str, ...] = self.stats.embodiments
        self._emb_id = np.array([self.stats.index(i.embodiment) for i in self.episodes], np.int32)
        self.group_names, self.group_probs, self._group_frames = self._mixture()

    # --- construction -------------------------------------------------------------------------

    def _index(self, files: list[Path], skip: bool) -> list[EpisodeInfo]:
        infos = []
        for path in files:
            try:
                info = read_episode_info(path)
                if self.config.verify:
                    self._remember(len(infos), read_episode(path))
            except DataError as err:
                if not skip:
                    raise
                self.skipped.append((path, str(err)))
                continue
            infos.append(info)
        if self.skipped:
            names = ", ".join(p.name for p, _ in self.skipped)
            warnings.warn(
                f"skipped {len(self.skipped)} bad episode file(s): {names} (see Dataset.skipped)",
                stacklevel=3,
            )
        if not infos:
            raise DataError(f"no readable episodes among {len(files)} file(s) under {self.root}")
        return infos

    def _resolve_stats(self, stats: Any, embodiments: Sequence[str] | None) -> NormStats:
        names = [info.path.relative_to(self.root).as_posix() for info in self.episodes]
        if isinstance(stats, NormStats):
            loaded = stats
        else:
            path = Path(stats) if stats is not None else self.root / STATS_FILENAME
            if path.is_file():
                loaded = NormStats.load(path)
                if loaded.files and set(loaded.files) != set(names):
                    warnings.warn(
                        f"{path} was computed over other episode files than these; delete it to "
                        "recompute the statistics",
                        stacklevel=3,
                    )
            else:
                loaded = compute_stats(
                    (self.episode(i) for i in range(len(self.episodes))),
                    embodiments=embodiments,
                    files=names,
                )
                try:
                    loaded.save(path)
                except OSError as err:
                    warnings.warn(f"could not save statistics to {path}: {err}", stacklevel=3)
        if embodiments is not None and tuple(embodiments) != loaded.embodiments:
            raise DataError(
                f"statistics list embodiments {loaded.embodiments}, expected {tuple(embodiments)};"
                " delete the statistics file to recompute it with this embodiment table"
            )
        missing = sorted({i.embodiment for i in self.episodes} - set(loaded.embodiments))
        if missing:
            raise DataError(
                f"statistics have no entry for embodiments {missing} (they cover "
                f"{loaded.embodiments}); delete the statistics file to recompute it"
            )
        return loaded

    def _mixture(self) -> tuple[tuple[str, ...], np.ndarray, list[np.ndarray]]:
        key = self.config.mix_by
        groups = sorted({getattr(info, key) for info in self.episodes})
        weights = self.config.weights
        if weights is None:
            w = np.array([self._frames_of(g).sum() for g in groups], np.float64)
        else:
            unknown = sorted(set(weights) - set(groups))
            if unknown:
                raise UnknownNameError(
                    key, unknown[0], groups, "in --weights (DatasetConfig.weights)"
                )
            w = np.array([float(weights.get(g, 0.0)) for g in groups], np.float64)
        if w.sum() <= 0:
            raise ConfigError(f"DatasetConfig.weights give every {key} weight 0: {dict(weights)}")
        return tuple(groups), w / w.sum(), [np.cumsum(self._frames_of(g)) for g in groups]

    def _frames_of(self, group: str) -> np.ndarray:
        """Steps of every episode, 0 for episodes outside ``group``: (num_episodes,)."""
        key = self.config.mix_by
        return np.array([i.length if getattr(i, key) == group else 0 for i in self.episodes])

    # --- episodes and the cache ---------------------------------------------------------------

    def __len__(self) -> int:
        """Number of steps (frames) in the dataset."""
        return sum(info.length for info in self.episodes)

    def episode(self, index: int) -> Episode:
        """Decoded episode ``index`` (from the cache, or read and cached)."""
        with self._lock:
            if index in self._cache:
                self._cache.move_to_end(index)
                return self._cache[index]
        ep = read_episode(self.episodes[index].path)
        self._remember(index, ep)
        return ep

    def _remember(self, index: int, ep: Episode) -> None:
        with self._lock:
            if index in self._cache or ep.nbytes > self.config.cache_bytes:
                return
            while self._cache and self._cache_used + ep.nbytes > self.config.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._cache_used -= old.nbytes
            self._cache[index] = ep
            self._cache_used += ep.nbytes

    # --- sampling -----------------------------------------------------------------------------

    def sample_indices(self, batch_index: int) -> tuple[np.ndarray, np.ndarray]:
        """(episode index, step) of each row of batch ``batch_index``: two (B,) int arrays."""
        rng = np.random.default_rng([self.config.seed, batch_index])
        b = self.config.batch_size
        groups = rng.choice(len(self.group_names), size=b, p=self.group_probs)  # (B,)
        episodes = np.empty(b, np.int64)
        steps = np.empty(b, np.int64)
        for row, g in enumerate(groups):
            cumulative = self._group_frames[g]  # (num_episodes,) steps up to each episode
            frame = rng.integers(cumulative[-1])
            e = int(np.searchsorted(cumulative, frame, side="right"))
            episodes[row] = e
            steps[row] = frame - (cumulative[e - 1] if e else 0)
        return episodes, steps

    def sample(self, batch_index: int) -> TrainBatch:
        """Batch ``batch_index`` of the stream (deterministic given the config's seed)."""
        episodes, steps = self.sample_indices(batch_index)
        samples = [
            Sample(self.episode(int(e)), int(e), int(self._emb_id[e]), int(t))
            for e, t in zip(episodes, steps, strict=True)
        ]
        cfg = self.config
        return assemble(
            samples,
            chunk_len=cfg.chunk_len,
            horizon=cfg.horizon,
            history=cfg.history,
            history_stride=cfg.history_stride,
            stats=self.stats if cfg.normalize else None,
            tokenizer=self.tokenizer,
        )

    def batches(self, start: int = 0, num: int | None = None) -> Iterator[TrainBatch]:
        """Batches ``start, start + 1, ...`` (``num`` of them, or endless), prefetched."""
        stop = None if num is None else start + num
        if self.config.prefetch == 0:
            i = start
            while stop is None or i < stop:
                yield self.sample(i)
                i += 1
            return
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="hexjax-data") as pool:
            pending = []
            i = start
            try:
                while stop is None or i < stop or pending:
                    while len(pending) <= self.config.prefetch and (stop is None or i < stop):
                        pending.append(pool.submit(self.sample, i))
                        i += 1
                    yield pending.pop(0).result()
            finally:
                for future in pending:
                    future.cancel()

    def unnormalize_actions(
        self,
        actions: Float[Any, "B T P Da"],
        action_mask: Bool[Any, "B T P Da"],
        embodiment_id: Int[Any, " B"],
    ) -> Float[Any, "B T P Da"]:
        """Normalised policy actions -> robot commands (identity when ``normalize`` is off)."""
        if not self.config.normalize:
            return actions
        return self.stats.unnormalize_actions(actions, action_mask, embodiment_id)


def _resolve_files(paths: Any) -> tuple[list[Path], Path]:
    """Episode files (sorted, hidden partial files excluded) and the folder holding them."""
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*.mcap") if not f.name.startswith("."))
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise DataError(f"{p}: no such episode file or folder")
    if not files:
        raise DataError(f"no *.mcap episode files under {[str(p) for p in map(Path, paths)]}")
    files = [f.resolve() for f in files]
    root = Path(os.path.commonpath([f.parent for f in files]))
    return files, root
