"""Dataset batches: the documented shapes and dtypes, chunk/history alignment and masking,
determinism, and mixture weights."""

import numpy as np
import pytest

from hexjax.data import Dataset, DatasetConfig, Sample, assemble, write_episode
from hexjax.errors import ConfigError, UnknownNameError

P, DS, DA = 9, 32, 16


def char_tokenizer(max_len):
    """A stand-in for ``ByteTokenizer(max_len).encode``: texts -> (tokens, mask)."""

    def encode(texts):
        tokens = np.zeros((len(texts), max_len), np.int64)
        for row, text in enumerate(texts):
            ids = [ord(c) for c in text[:max_len]]
            tokens[row, : len(ids)] = ids
        return tokens, tokens != 0

    return encode


@pytest.fixture
def data_dir(tmp_path, make_episode):
    """Two robots (alpha: all parts; beta: upper body) over two tasks, 96x96 frames."""
    specs = [("alpha", "pour", 40), ("alpha", "carry", 30), ("beta", "pour", 50)]
    for i, (emb, task, length) in enumerate(specs):
        write_episode(
            tmp_path / emb / f"ep_{i}.mcap",
            make_episode(length, embodiment=emb, task=task, image_hw=(96, 96)),
        )
    return tmp_path


def test_batch_has_the_documented_shapes_and_dtypes(data_dir):
    config = DatasetConfig(batch_size=3)  # chunk 100, horizon 50, history 2 (the defaults)
    ds = Dataset(data_dir, config, tokenizer=char_tokenizer(24))
    assert ds.embodiments == ("alpha", "beta")
    b = ds.sample(0)
    expected = {
        "state": ((3, P, DS), np.float32),
        "state_mask": ((3, P, DS), np.bool_),
        "part_present": ((3, P), np.bool_),
        "embodiment_id": ((3,), np.int32),
        "action_dim_mask": ((3, P, DA), np.bool_),
        "image": ((3, 96, 96, 3), np.uint8),
        "history_image": ((3, 2, 96, 96, 3), np.uint8),
        "history_valid": ((3, 2), np.bool_),
        "future_state": ((3, 50, P, DS), np.float32),
        "future_mask": ((3, 50, P, DS), np.bool_),
        "actions": ((3, 100, P, DA), np.float32),
        "action_mask": ((3, 100, P, DA), np.bool_),
        "stage": ((3,), np.int32),
        "tokens": ((3, 24), np.int32),
        "token_mask": ((3, 24), np.bool_),
    }
    for name, (shape, dtype) in expected.items():
        value = getattr(b, name)
        assert value.shape == shape and value.dtype == dtype, name
    assert len(b.instruction) == 3
    assert b.token_mask.sum(1).tolist() == [min(len(text), 24) for text in b.instruction]
    # Episodes hold at most 50 steps, so every action chunk of 100 runs past the end.
    assert not b.action_mask[:, 50:].any() and not b.actions[:, 50:].any()
    masks = {"state": "state_mask", "future_state": "future_mask", "actions": "action_mask"}
    for field, mask_field in masks.items():
        values, mask = getattr(b, field), getattr(b, mask_field)
        assert np.all(values[~mask] == 0), f"{field}: masked entries must be 0"
        assert np.abs(values).max() <= 1.0, f"{field}: normalised values must lie in [-1, 1]"
    beta_rows = b.embodiment_id == 1
    assert not b.part_present[beta_rows][:, 4:6].any()  # beta has no legs


def test_rows_are_the_right_windows_of_the_episode(data_dir):
    config = DatasetConfig(
        batch_size=8, chunk_len=6, horizon=4, history=2, history_stride=3, normalize=False
    )
    ds = Dataset(data_dir, config)
    b = ds.sample(5)
    for row in range(8):
        ep, t = ds.episode(b.episode_index[row]), b.timestep[row]
        n = len(ep)
        np.testing.assert_array_equal(b.image[row], ep.image[t])
        np.testing.assert_array_equal(b.state[row], np.where(ep.state_mask[t], ep.state[t], 0))
        for k in range(6):
            inside = t + k < n
            assert b.action_mask[row, k].any() == inside
            if inside:
                np.testing.assert_array_equal(b.action_mask[row, k], ep.action_mask[t + k])
                np.testing.assert_array_equal(
                    b.actions[row, k], np.where(ep.action_mask[t + k], ep.action[t + k], 0)
                )
        for h in range(4):
            assert b.future_mask[row, h].any() == (t + 1 + h < n)
        for k, lag in enumerate((6, 3)):  # oldest first
            assert b.history_valid[row, k] == (t - lag >= 0)
            want = ep.image[t - lag] if t - lag >= 0 else np.zeros_like(ep.image[0])
            np.testing.assert_array_equal(b.history_image[row, k], want)


def test_chunks_past_the_end_and_history_before_the_start_are_masked(make_episode):
    ep = make_episode(10)
    b = assemble(
        [Sample(ep, 0, 0, 8), Sample(ep, 0, 0, 1)],
        chunk_len=5,
        horizon=4,
        history=2,
        history_stride=1,
    )
    assert b.action_mask[0].any(axis=(1, 2)).tolist() == [True, True, False, False, False]
    assert b.future_mask[0].any(axis=(1, 2)).tolist() == [True, False, False, False]
    assert not b.actions[0, 2:].any() and not b.future_state[0, 1:].any()
    np.testing.assert_array_equal(
        b.future_state[0, 0][ep.state_mask[9]], ep.state[9][ep.state_mask[9]]
    )
    assert b.history_valid.tolist() == [[True, True], [False, True]]
    assert not b.history_image[1, 0].any()
    np.testing.assert_array_equal(b.history_image[1, 1], ep.image[0])


def test_batches_are_deterministic_given_the_seed(data_dir):
    ds = Dataset(data_dir, DatasetConfig(batch_size=4, chunk_len=5, horizon=3, prefetch=2))
    streamed = list(ds.batches(start=3, num=3))
    for i, batch in enumerate(streamed):
        again = ds.sample(3 + i)
        np.testing.assert_array_equal(batch.actions, again.actions)
        np.testing.assert_array_equal(batch.timestep, again.timestep)
    other = Dataset(data_dir, DatasetConfig(batch_size=4, chunk_len=5, horizon=3, seed=1))
    pairs = [(ds.sample_indices(i), other.sample_indices(i)) for i in range(5)]
    assert any(not np.array_equal(a[1], b[1]) for a, b in pairs)


def _row_fractions(ds, key, batches=60):
    counts = {}
    for i in range(batches):
        episodes, _ = ds.sample_indices(i)
        for e in episodes:
            name = getattr(ds.episodes[e], key)
            counts[name] = counts.get(name, 0) + 1
    total = sum(counts.values())
    return {name: c / total for name, c in counts.items()}


def test_mixture_weights_bias_and_exclude(data_dir):
    base = DatasetConfig(batch_size=16, chunk_len=5, horizon=3)
    natural = _row_fractions(Dataset(data_dir, base), "embodiment")
    assert natural["alpha"] == pytest.approx(70 / 120, abs=0.06)  # frames: 70 alpha, 50 beta
    weighted = Dataset(data_dir, DatasetConfig(batch_size=16, weights={"alpha": 1, "beta": 3}))
    assert _row_fractions(weighted, "embodiment")["beta"] == pytest.approx(0.75, abs=0.06)
    only_alpha = Dataset(data_dir, DatasetConfig(batch_size=16, weights={"alpha": 1, "beta": 0}))
    assert _row_fractions(only_alpha, "embodiment") == {"alpha": 1.0}
    by_task = Dataset(
        data_dir, DatasetConfig(batch_size=16, mix_by="task", weights={"carry": 1, "pour": 1})
    )
    assert _row_fractions(by_task, "task")["carry"] == pytest.approx(0.5, abs=0.06)


def test_bad_weights_are_refused(data_dir):
    with pytest.raises(UnknownNameError, match="valid .*alpha, beta"):
        Dataset(data_dir, DatasetConfig(weights={"gamma": 1.0}))
    with pytest.raises(ConfigError, match="weight 0"):
        Dataset(data_dir, DatasetConfig(weights={"alpha": 0.0}))
    with pytest.raises(ConfigError, match=">= 0"):
        DatasetConfig(weights={"alpha": -1.0})
