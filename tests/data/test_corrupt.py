"""Truncated or corrupt files: a DataError that names the file; skip mode loads the rest."""

import pytest

from hexjax.data import Dataset, DatasetConfig, read_episode, read_episode_info, write_episode
from hexjax.errors import DataError


def _damage(path, how):
    data = path.read_bytes()
    if how == "truncated":
        data = data[: len(data) // 2]
    elif how == "garbage":
        data = bytes(range(256)) * 20
    elif how == "empty":
        data = b""
    elif how == "bitflip":  # one byte inside the (compressed) chunk data
        data = bytearray(data)
        data[len(data) // 3] ^= 0xFF
        data = bytes(data)
    path.write_bytes(data)


@pytest.mark.parametrize("how", ["truncated", "garbage", "empty", "bitflip"])
def test_damaged_file_raises_data_error_naming_it(tmp_path, make_episode, how):
    path = write_episode(tmp_path / f"ep_{how}.mcap", make_episode(30))
    _damage(path, how)
    with pytest.raises(DataError, match=f"ep_{how}.mcap.*(truncated or corrupt)"):
        read_episode(path)
    if how != "bitflip":  # the summary-only index cannot see inside chunks; read_episode does
        with pytest.raises(DataError, match=f"ep_{how}.mcap"):
            read_episode_info(path)


def test_missing_file_and_foreign_mcap(tmp_path):
    with pytest.raises(DataError, match="no such episode file"):
        read_episode(tmp_path / "nope.mcap")
    from mcap.writer import Writer

    with open(tmp_path / "foreign.mcap", "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.finish()
    with pytest.raises(DataError, match="foreign.mcap.*not a hexjax file"):
        read_episode_info(tmp_path / "foreign.mcap")


@pytest.mark.parametrize("how", ["truncated", "bitflip"])
def test_dataset_raises_or_skips_the_bad_file(tmp_path, make_episode, how):
    for i in range(3):
        write_episode(tmp_path / f"ep_{i}.mcap", make_episode(20 + i))
    _damage(tmp_path / "ep_1.mcap", how)
    config = DatasetConfig(batch_size=2, chunk_len=4, horizon=3, history_stride=2)
    with pytest.raises(DataError, match="ep_1.mcap"):
        Dataset(tmp_path, config)
    with pytest.warns(UserWarning, match="skipped 1 bad episode file.*ep_1.mcap"):
        ds = Dataset(tmp_path, config, skip_bad_files=True)
    assert [p.name for p, _ in ds.skipped] == ["ep_1.mcap"]
    assert "ep_1.mcap" in ds.skipped[0][1]
    assert [i.length for i in ds.episodes] == [20, 22]
    assert len(ds) == 42
    assert ds.sample(0).state.shape == (2, 9, 32)


def test_dataset_of_only_bad_files_raises(tmp_path, make_episode):
    _damage(write_episode(tmp_path / "a.mcap", make_episode(5)), "garbage")
    with pytest.raises(DataError, match="no readable episodes"), pytest.warns(UserWarning):
        Dataset(tmp_path, skip_bad_files=True)
