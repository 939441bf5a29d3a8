"""The dataset -> policy boundary (``hexjax.vla.from_data``) on small synthetic MCAP episodes.

``write_dataset`` is shared with the training CLI tests.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from hexjax.data import Dataset, Episode, write_episode
from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS, PART_INDEX
from hexjax.errors import ConfigError
from hexjax.vla import get_config
from hexjax.vla.from_data import (
    check_dataset,
    dataset_config,
    extend_stats,
    to_batch,
    tokenizer_for,
)

# robot -> {part: (state dims, action dims)}; parts not listed are absent
LAYOUTS = {
    "alpha": {"left_arm": (8, 7), "right_arm": (8, 7), "waist": (3, 3), "others": (6, 0)},
    "beta": {"left_arm": (5, 4), "right_arm": (5, 4), "head": (2, 2)},
    "gamma": {"left_arm": (7, 6), "right_arm": (7, 6), "left_leg": (6, 6), "right_leg": (6, 6)},
}


def synthetic_episode(rng, length: int, robot: str, image: int = 96) -> Episode:
    state_mask = np.zeros((length, NUM_PARTS, MAX_PART_STATE_DIM), bool)
    action_mask = np.zeros((length, NUM_PARTS, MAX_PART_ACTION_DIM), bool)
    for part, (ds, da) in LAYOUTS[robot].items():
        state_mask[:, PART_INDEX[part], :ds] = True
        action_mask[:, PART_INDEX[part], :da] = True
    return Episode(
        state=(rng.normal(size=state_mask.shape) * state_mask).astype(np.float32),
        state_mask=state_mask,
        part_present=state_mask.any(-1),
        action=(rng.normal(size=action_mask.shape) * action_mask).astype(np.float32),
        action_mask=action_mask,
        image=rng.integers(0, 256, (length, image, image, 3), dtype=np.uint8),
        stage=np.zeros(length, np.int32),
        success=np.arange(length) == length - 1,
        instruction=f"wave with {robot}",
        embodiment=robot,
        task="wave",
    )


def write_dataset(folder: Path, robots=("alpha", "beta"), per_robot=2, length=24, seed=0) -> Path:
    """``per_robot`` episodes of each robot under ``folder`` (one sub-folder per robot)."""
    rng = np.random.default_rng(seed)
    for robot in robots:
        for i in range(per_robot):
            ep = synthetic_episode(rng, length, robot)
            write_episode(folder / robot / f"ep_{i:03d}.mcap", ep, image_format="jpeg")
    return folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    cfg = get_config("tiny")
    folder = write_dataset(tmp_path_factory.mktemp("vla_data"))
    return cfg, Dataset(folder, dataset_config(cfg, batch_size=6), tokenizer=tokenizer_for(cfg))


def test_batch_has_the_fake_batch_shapes_and_dtypes(dataset):
    cfg, ds = dataset
    check_dataset(cfg, ds)
    batch = to_batch(ds.sample(0), cfg)
    oracle = cfg.fake_batch(6)  # the policy's own contract, built independently of the data
    flat_b = jax.tree_util.tree_flatten_with_path(batch)[0]
    flat_o = jax.tree.leaves(oracle)
    assert len(flat_b) == len(flat_o)
    for (path, got), want in zip(flat_b, flat_o, strict=True):
        assert got.shape == want.shape, jax.tree_util.keystr(path)
        assert got.dtype == want.dtype, jax.tree_util.keystr(path)


def test_masks_follow_each_robot_and_the_episode_end(dataset):
    cfg, ds = dataset
    tb = ds.sample(3)
    batch = to_batch(tb, cfg)
    obs = batch.obs
    assert set(ds.embodiments) == {"alpha", "beta"}
    for row in range(obs.batch_size):
        robot = ds.embodiments[int(obs.embodiment_id[row])]
        layout = LAYOUTS[robot]
        present = {p for p in PART_INDEX if obs.part_present[row, PART_INDEX[p]]}
        assert present == set(layout)
        for part, (ds_dim, da_dim) in layout.items():
            i = PART_INDEX[part]
            assert obs.state_mask[row, i].sum() == ds_dim
            assert obs.action_dim_mask[row, i].sum() == da_dim
        # a chunk of 100 steps from an episode of 24: steps past the end are masked and zero
        steps_left = 24 - int(tb.timestep[row])
        in_episode = batch.action_mask[row].any(axis=(1, 2))  # (T,)
        assert in_episode.sum() == steps_left and in_episode[:steps_left].all()
        assert not batch.actions[row][~batch.action_mask[row]].any()
        assert not (batch.action_mask[row] & ~obs.action_dim_mask[row][None]).any()
        # history frames before the episode start are invalid
        t = int(tb.timestep[row])
        expected = [t - 20 * k >= 0 for k in (2, 1)]
        assert batch.history_valid[row].tolist() == expected
    assert obs.token_mask[:, 0].all() and obs.tokens.shape == (6, cfg.vlm.max_text_len)
    # the adapter passes the normalised arrays through untouched
    np.testing.assert_array_equal(batch.actions, tb.actions)
    assert np.abs(batch.obs.state).max() <= 1.0


def test_a_dataset_cut_for_another_model_is_refused(dataset):
    cfg, ds = dataset
    other = dataclasses.replace(cfg, vlm=dataclasses.replace(cfg.vlm, image_size=64))
    with pytest.raises(ConfigError, match="image-size 96"):
        check_dataset(other, ds)
    with pytest.raises(ConfigError, match="image"):
        to_batch(ds.sample(0), other)
    with pytest.raises(ConfigError, match="num-embodiments 2"):
        check_dataset(dataclasses.replace(cfg, num_embodiments=1), ds)
    no_tokens = Dataset(ds.root, ds.config)
    with pytest.raises(ConfigError, match="tokenizer"):
        to_batch(no_tokens.sample(0), cfg)


def test_extend_stats_keeps_the_pretrained_ids_and_appends_new_robots(dataset):
    _, ds = dataset
    base = ds.stats  # ("alpha", "beta")
    new = ds.stats.__class__(
        embodiments=("gamma", "beta"),
        state_q01=base.state_q01[::-1] - 1,
        state_q99=base.state_q99[::-1] + 1,
        action_q01=base.action_q01[::-1] - 1,
        action_q99=base.action_q99[::-1] + 1,
        num_frames=(7, 9),
    )
    merged = extend_stats(base, new)
    assert merged.embodiments == ("alpha", "beta", "gamma")
    np.testing.assert_array_equal(merged.state_q01[0], base.state_q01[0])  # alpha: pretrain
    np.testing.assert_array_equal(merged.state_q01[1], new.state_q01[1])  # beta: fine-tune data
    np.testing.assert_array_equal(merged.action_q99[2], new.action_q99[0])  # gamma: new id 2
    assert merged.num_frames == (base.num_frames[0], 9, 7)
