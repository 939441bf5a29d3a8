import dataclasses

import jax
import numpy as np
import pytest

from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS
from hexjax.errors import ConfigError, UnknownNameError
from hexjax.vla import HexPolicy, get_config, names, param_breakdown, param_count
from hexjax.vla.config import ActionConfig, UPPConfig, VLMConfig


def test_presets_are_registered_and_unknown_names_list_them():
    assert set(names()) == {"tiny", "small", "paper"}
    with pytest.raises(UnknownNameError, match="paper, small, tiny"):
        get_config("huge")


def test_paper_config_has_about_2_4b_parameters():
    abstract = HexPolicy(get_config("paper")).abstract_params()
    total = param_count(abstract)
    assert 2.3e9 < total < 2.5e9, total  # paper: 2.4B
    groups = param_breakdown(abstract)
    assert 1.9e9 < groups["vlm"] < 2.2e9  # Qwen3-VL-2B-shaped backbone
    assert 1.5e8 < groups["upp"] < 2.0e8  # 4 x 768 backbone + two 16-expert MoEs
    assert 1.3e8 < groups["action"] < 1.9e8  # 8 DiT-B blocks + banks
    leaves = jax.tree.leaves(abstract)
    assert all(isinstance(x, jax.ShapeDtypeStruct) for x in leaves)  # nothing allocated


def test_paper_values_and_switches():
    cfg = get_config("paper")
    assert (cfg.vlm.width, cfg.vlm.image_size, cfg.history) == (2048, 224, 2)
    assert (cfg.upp.width, cfg.upp.depth, cfg.upp.moe.num_experts) == (768, 4, 16)
    assert (cfg.upp.moe.num_shared_experts, cfg.upp.moe.aux_weight) == (2, 0.01)
    assert (cfg.action.chunk_len, cfg.upp.horizon, cfg.action.output_dim) == (100, 50, 1024)
    # paper defaults ...
    assert cfg.upp.time_slots == 51 and cfg.upp.predicted_steps == 50
    assert cfg.action.gate == "paper" and cfg.action.time_sampling == "uniform"
    # ... and the release's conventions behind switches
    official = dataclasses.replace(cfg.upp, horizon_convention="official")
    assert official.time_slots == 50 and official.predicted_steps == 49
    assert cfg.action.num_blocks == 8
    assert dataclasses.replace(cfg.action, layers_per_block=1).num_blocks == 16


def test_contract_dims_come_from_the_embodiment_layer():
    cfg = get_config("tiny")
    assert (cfg.num_parts, cfg.state_dim, cfg.action_dim) == (
        NUM_PARTS,
        MAX_PART_STATE_DIM,
        MAX_PART_ACTION_DIM,
    )
    assert cfg.vlm.image_size == 96 and get_config("small").vlm.image_size == 96


@pytest.mark.parametrize(
    "bad",
    [
        lambda: VLMConfig(image_size=100),
        lambda: VLMConfig(num_heads=16, num_kv_heads=6),
        lambda: VLMConfig(vocab_size=100),
        lambda: UPPConfig(dropout=1.0),
        lambda: ActionConfig(layers_per_block=3),
        lambda: dataclasses.replace(get_config("tiny"), num_embodiments=0),
    ],
)
def test_invalid_values_are_refused_with_a_config_error(bad):
    with pytest.raises(ConfigError):
        bad()


def test_fake_batch_follows_the_data_contract():
    cfg = get_config("tiny")
    b = cfg.fake_batch(3)
    p, ds, da = cfg.num_parts, cfg.state_dim, cfg.action_dim
    t, h, k, hw = cfg.action.chunk_len, cfg.upp.horizon, cfg.history, cfg.vlm.image_size
    assert b.obs.image.shape == (3, hw, hw, 3) and b.obs.image.dtype == np.uint8
    assert b.obs.state.shape == (3, p, ds) and b.obs.state_mask.dtype == bool
    assert b.obs.tokens.shape == b.obs.token_mask.shape == (3, cfg.vlm.max_text_len)
    assert b.obs.part_present.shape == (3, p) and b.obs.embodiment_id.tolist() == [0, 1, 2]
    assert b.obs.action_dim_mask.shape == (3, p, da)
    assert b.history_image.shape == (3, k, hw, hw, 3) and b.history_valid.shape == (3, k)
    assert b.actions.shape == b.action_mask.shape == (3, t, p, da)
    assert b.future_state.shape == b.future_mask.shape == (3, h, p, ds)
    # values live only where the masks say so; absent parts have no valid dims
    assert not np.any(np.asarray(b.obs.state)[~np.asarray(b.obs.state_mask)])
    assert not np.any(np.asarray(b.actions)[~np.asarray(b.action_mask)])
    absent = ~np.asarray(b.obs.part_present)
    assert absent.any() and not np.asarray(b.obs.state_mask)[absent].any()
    assert not np.asarray(b.history_valid)[0].any()  # row 0 starts its episode
    assert not np.asarray(b.action_mask)[-1, -1].any()  # the last row's episode ends early
