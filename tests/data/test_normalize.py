"""q01/q99 normalisation: known quantiles map to -1/+1, unnormalize inverts, files round-trip."""

import dataclasses

import numpy as np
import pytest

from hexjax.data import Dataset, DatasetConfig, NormStats, compute_stats, write_episode
from hexjax.errors import DataError, UnknownNameError


def ramp_episode(make_episode, embodiment, scale):
    """State dim (0, 0) and action dim (0, 0) run through scale * 0..100 over 101 steps, so
    q01 = scale and q99 = 99 * scale exactly (linear interpolation of the sorted values)."""
    ep = make_episode(101, embodiment=embodiment)
    ramp = scale * np.arange(101, dtype=np.float32)
    ep.state[:, 0, 0] = ramp
    ep.action[:, 0, 0] = ramp
    ep.state[:, 0, 1] = 4.5  # a joint that never moves
    return ep


@pytest.fixture
def stats(make_episode):
    eps = [ramp_episode(make_episode, "alpha", 1.0), ramp_episode(make_episode, "beta", 10.0)]
    return compute_stats(eps), eps


def test_known_quantiles_map_to_minus_one_and_one(stats):
    st, _ = stats
    assert st.embodiments == ("alpha", "beta") and st.num_frames == (101, 101)
    np.testing.assert_allclose(st.state_q01[:, 0, 0], [1.0, 10.0], rtol=1e-6)
    np.testing.assert_allclose(st.action_q99[:, 0, 0], [99.0, 990.0], rtol=1e-6)
    x = np.zeros((2, 5, 9, 16), np.float32)  # (B, T, P, Da)
    x[0, :, 0, 0] = [1.0, 99.0, 50.0, 0.0, 200.0]
    x[1, :, 0, 0] = [10.0, 990.0, 500.0, 0.0, 2000.0]
    mask = np.zeros_like(x, bool)
    mask[:, :, 0, 0] = True
    mask[:, :, 0, 1] = True
    x[:, :, 0, 1] = 123.0
    y = st.normalize_actions(x, mask, np.array([0, 1]))
    np.testing.assert_allclose(y[:, :, 0, 0], [[-1, 1, 0, -1, 1]] * 2, atol=1e-6)  # clipped
    assert not y[~mask].any(), "masked entries must stay 0"
    state = np.zeros((1, 9, 32), np.float32)
    state[0, 0, 1] = 4.5
    smask = np.zeros_like(state, bool)
    smask[0, 0, 1] = True
    assert st.normalize_state(state, smask, np.array([0]))[0, 0, 1] == 0.0  # constant dim -> 0


def test_unnormalize_inverts_on_valid_entries(stats, rng):
    st, _ = stats
    emb = np.array([1, 0, 1])
    lo, hi = st.action_q01[emb][:, None], st.action_q99[emb][:, None]  # (B, 1, P, Da)
    x = (lo + (hi - lo) * rng.uniform(size=(3, 7, 9, 16))).astype(np.float32)
    mask = rng.uniform(size=x.shape) < 0.7
    mask[:, :, 0, 0] = True
    back = st.unnormalize_actions(st.normalize_actions(x, mask, emb), mask, emb)
    np.testing.assert_allclose(back[mask], x[mask], rtol=1e-5, atol=1e-5)
    assert not back[~mask].any()


def test_jax_arrays_work_under_jit(stats):
    import jax
    import jax.numpy as jnp

    st, _ = stats
    x = np.full((2, 9, 16), 99.0, np.float32)
    mask = np.ones_like(x, bool)
    emb = np.array([0, 0])
    fn = jax.jit(lambda a, m, e: st.normalize_actions(a, m, e))
    out = fn(jnp.asarray(x), jnp.asarray(mask), jnp.asarray(emb))
    np.testing.assert_allclose(np.asarray(out), st.normalize_actions(x, mask, emb), atol=1e-6)


def test_save_load_is_exact_and_refuses_overwrite(tmp_path, stats):
    st, _ = stats
    path = st.save(tmp_path / "norm_stats.json")
    back = NormStats.load(path)
    for field in ("state_q01", "state_q99", "action_q01", "action_q99"):
        assert getattr(back, field).tobytes() == getattr(st, field).tobytes()
    assert back.embodiments == st.embodiments and back.index("beta") == 1
    with pytest.raises(UnknownNameError, match="gamma"):
        back.index("gamma")
    with pytest.raises(DataError, match="overwrite=True"):
        st.save(path)
    path.write_text("{not json")
    with pytest.raises(DataError, match="norm_stats.json.*delete the file"):
        NormStats.load(path)


def test_dataset_computes_saves_and_reuses_the_statistics(tmp_path, make_episode):
    for i, emb in enumerate(("alpha", "beta")):
        write_episode(tmp_path / f"{emb}.mcap", ramp_episode(make_episode, emb, 1.0 + 9 * i))
    config = DatasetConfig(batch_size=8, chunk_len=4, horizon=2)
    ds = Dataset(tmp_path, config)
    saved = tmp_path / "norm_stats.json"
    assert saved.is_file() and set(NormStats.load(saved).files) == {"alpha.mcap", "beta.mcap"}
    np.testing.assert_allclose(ds.stats.state_q01[:, 0, 0], [1.0, 10.0], rtol=1e-6)
    # A second dataset reads the saved file instead of recomputing: prove it by editing it.
    edited = dataclasses.replace(ds.stats, action_q99=ds.stats.action_q99 * 2)
    edited.save(saved, overwrite=True)
    again = Dataset(tmp_path, config)
    np.testing.assert_array_equal(again.stats.action_q99, edited.action_q99)
    b = again.sample(0)
    raw = Dataset(tmp_path, dataclasses.replace(config, normalize=False)).sample(0)
    np.testing.assert_array_equal(b.timestep, raw.timestep)
    inside = b.action_mask & (np.abs(b.actions) < 1)  # clipped entries cannot be inverted
    back = again.unnormalize_actions(b.actions, b.action_mask, b.embodiment_id)
    np.testing.assert_allclose(back[inside], raw.actions[inside], rtol=1e-5, atol=1e-4)
    with pytest.raises(DataError, match="expected \\('beta', 'alpha'\\)"):
        Dataset(tmp_path, config, embodiments=("beta", "alpha"))


def test_stale_statistics_are_reported(tmp_path, make_episode):
    write_episode(tmp_path / "a.mcap", make_episode(5))
    config = DatasetConfig(batch_size=2, chunk_len=3, horizon=2)
    Dataset(tmp_path, config)
    write_episode(tmp_path / "b.mcap", make_episode(5))
    with pytest.warns(UserWarning, match="norm_stats.json was computed over other episode files"):
        Dataset(tmp_path, config)
    write_episode(tmp_path / "c.mcap", make_episode(5, embodiment="beta"))
    with (
        pytest.raises(DataError, match="no entry for embodiments \\['beta'\\]"),
        pytest.warns(UserWarning),
    ):
        Dataset(tmp_path, config)
