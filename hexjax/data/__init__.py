"""Demonstration data: episodes recorded to MCAP, and VLA training batches streamed from them.

Recording (what ``python -m hexjax.make_data`` builds on)::

    from hexjax import data
    data.write_episode("out/ep_0000.mcap", episode)         # a whole ``data.Episode``
    with data.EpisodeWriter(path, embodiment="g1", task="pour", instruction="...") as w:
        w.add_step(state=..., state_mask=..., part_present=..., action=..., action_mask=...,
                   image=..., stage=0, success=False)        # one step at a time
        # optional, on every step or none: depth=(H, W) float32, qpos=(nq,) float32 (the raw
        # MuJoCo qpos, floating base included, for the viewer's replay)

Both write to a temporary file renamed on success, and refuse to replace a file unless
``overwrite=True``. File layout and why it is JSON + jsonschema (Foxglove opens it as is):
``hexjax.data.schemas``; writer and reader: ``hexjax.data.mcap_writer``, ``.mcap_reader``.

Training::

    ds = data.Dataset("out/", data.DatasetConfig(weights={"g1": 3, "h1": 1}),
                      tokenizer=ByteTokenizer(64).encode, skip_bad_files=True)
    for batch in ds.batches():   # TrainBatch of numpy arrays
        ...
    commands = ds.unnormalize_actions(actions, action_mask, embodiment_id)   # for the rollout

Batch contract (matches ``hexjax.vla.batch.Batch``; letters of ``hexjax.embodiment.parts``):
    B = batch_size, P = 9 parts, Ds = 32, Da = 16, T = chunk_len (100), H = horizon (50),
    K = history (tau_v = 2), Hi x Wi = the recorded camera size (96 x 96 by default), L tokens.

    state           (B, P, Ds) float32   s_t, normalised to [-1, 1]; 0 where masked
    state_mask      (B, P, Ds) bool      dims the embodiment has
    part_present    (B, P) bool          False -> absent part (the policy's missing-part token)
    embodiment_id   (B,) int32           index into ``Dataset.embodiments`` (= the stats table)
    action_dim_mask (B, P, Da) bool      action dims the embodiment drives at step t
    image           (B, Hi, Wi, 3) uint8 current frame
    history_image   (B, K, Hi, Wi, 3) uint8  frames t - K*stride .. t - stride, oldest first
    history_valid   (B, K) bool          False before the episode start (frame is zeros)
    future_state    (B, H, P, Ds) float32    s_{t+1} .. s_{t+H}, normalised
    future_mask     (B, H, P, Ds) bool   dim present AND step inside the episode
    actions         (B, T, P, Da) float32    a_t .. a_{t+T-1}, normalised
    action_mask     (B, T, P, Da) bool   dim driven AND step inside the episode
    stage           (B,) int32           stage label of step t
    tokens          (B, L) int32         from the tokenizer callable (None without one)
    token_mask      (B, L) bool          True on real tokens (None without a tokenizer)
    instruction     tuple of B str       always present, for callers that tokenize themselves
    episode_index, timestep  (B,) int32  where each row came from (debugging, not for the model)

Normalisation: q01/q99 per (embodiment, part, dim) -> [-1, 1], clipped, masked entries 0
(``hexjax.data.normalize``); computed once, saved as ``norm_stats.json`` beside the episodes,
switched by ``DatasetConfig.normalize``. Bad files raise ``hexjax.errors.DataError`` naming the
file; ``Dataset(..., skip_bad_files=True)`` loads the rest and lists what it left out in
``Dataset.skipped``.
"""

from hexjax.data.batch import Sample, TrainBatch, assemble
from hexjax.data.dataset import Dataset, DatasetConfig
from hexjax.data.episode import DEFAULT_FPS, Episode, InvalidEpisodeError
from hexjax.data.mcap_reader import EpisodeInfo, read_episode, read_episode_info
from hexjax.data.mcap_writer import EpisodeWriter, write_episode
from hexjax.data.normalize import STATS_FILENAME, NormStats, compute_stats

__all__ = [
    "DEFAULT_FPS",
    "STATS_FILENAME",
    "Dataset",
    "DatasetConfig",
    "Episode",
    "EpisodeInfo",
    "EpisodeWriter",
    "InvalidEpisodeError",
    "NormStats",
    "Sample",
    "TrainBatch",
    "assemble",
    "compute_stats",
    "read_episode",
    "read_episode_info",
    "write_episode",
]
