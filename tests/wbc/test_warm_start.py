"""Starting a skill from another's policy: inputs the source lacks or never saw move are fitted,
inputs only the source has are dropped."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training import acme
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

from hexjax.errors import CheckpointError
from hexjax.wbc import warm_start
from hexjax.wbc.ppo import PPOConfig, make_network_factory

OBS, ACT = 6, 2
CONSTANT = {1: 0.0, 3: 2.5}  # what the source skill always observed there


def _source():
    """A trained-looking source: a normaliser that saw dims 1 and 3 constant, random networks."""
    rng = np.random.default_rng(0)
    batch = rng.normal(size=(4096, OBS)).astype(np.float32) * np.arange(1, OBS + 1)
    for dim, value in CONSTANT.items():
        batch[:, dim] = value
    normalizer = running_statistics.init_state(acme.specs.Array((OBS,), jnp.dtype("float32")))
    normalizer = running_statistics.update(normalizer, jnp.asarray(batch))
    cfg = PPOConfig(num_envs=4, batch_size=4, num_minibatches=1, policy_hidden_layer_sizes=(8, 8))
    nets = make_network_factory(cfg)(
        OBS, ACT, preprocess_observations_fn=running_statistics.normalize
    )
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))
    params = (normalizer, nets.policy_network.init(k1), nets.value_network.init(k2))
    return nets, params


def _new_skill_observations(n=512):
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(n, OBS)).astype(np.float32)
    obs[:, 1] = 0.3 + 0.05 * rng.normal(size=n)  # varies in the new skill
    obs[:, 3] = 1.0  # constant in the new skill too, at another value
    return obs


def test_unseen_inputs_get_the_new_skills_statistics_and_zero_weights():
    _, params = _source()
    adapted, rows = warm_start.adapt(params, _new_skill_observations())
    assert rows == [1, 3]
    before, after = params[0], adapted[0]
    seen = [0, 2, 4, 5]
    np.testing.assert_array_equal(np.asarray(after.mean)[seen], np.asarray(before.mean)[seen])
    np.testing.assert_array_equal(np.asarray(after.std)[seen], np.asarray(before.std)[seen])
    assert float(after.mean[1]) == pytest.approx(0.3, abs=0.01)
    assert float(after.std[1]) == pytest.approx(0.05, rel=0.1)
    assert float(after.mean[3]) == pytest.approx(1.0) and float(after.std[3]) == 1.0
    for net in (1, 2):  # policy, value
        kernel = np.asarray(adapted[net]["params"]["hidden_0"]["kernel"])
        source = np.asarray(params[net]["params"]["hidden_0"]["kernel"])
        assert np.all(kernel[rows] == 0.0) and np.all(source[rows] != 0.0)
        np.testing.assert_array_equal(kernel[seen], source[seen])
        later = jax.tree.leaves(
            {k: v for k, v in adapted[net]["params"].items() if k != "hidden_0"}
        )
        unchanged = {k: v for k, v in params[net]["params"].items() if k != "hidden_0"}
        for a, b in zip(later, jax.tree.leaves(unchanged), strict=True):
            np.testing.assert_array_equal(a, b)


def test_the_adapted_policy_acts_as_the_source_did_on_what_it_knew():
    nets, params = _source()
    adapted, _ = warm_start.adapt(params, _new_skill_observations())
    make = ppo_networks.make_inference_fn(nets)
    source = make((params[0], params[1]), deterministic=True)
    target = make((adapted[0], adapted[1]), deterministic=True)
    obs = jnp.asarray(_new_skill_observations(16))
    seen_as_before = obs.at[:, 1].set(CONSTANT[1]).at[:, 3].set(CONSTANT[3])
    key = jax.random.PRNGKey(0)
    np.testing.assert_allclose(
        target(obs, key)[0], source(seen_as_before, key)[0], rtol=1e-5, atol=1e-6
    )
    # The raw source is thrown far off by the same observations (the reason for adapting).
    assert float(jnp.abs(source(obs, key)[0] - target(obs, key)[0]).max()) > 0.1


def test_the_normaliser_stays_sane_as_brax_goes_on_updating_it():
    _, params = _source()
    adapted, _ = warm_start.adapt(params, _new_skill_observations())
    batch = jnp.asarray(_new_skill_observations(64))
    raw, fitted = (running_statistics.update(p[0], batch) for p in (params, adapted))
    # brax recomputes std from the Welford sums: the raw source's stays near zero, the fitted
    # one near the new skill's spread (the new batch is small against the source's count).
    assert float(raw.std[1]) < 0.05 and float(fitted.std[1]) == pytest.approx(0.05, rel=0.2)
    assert float(fitted.std[3]) == pytest.approx(1.0, rel=0.2)


def test_nothing_changes_without_unseen_inputs_and_bad_shapes_are_refused():
    _, params = _source()
    varied = params[0].replace(std=jnp.ones(OBS))
    same, rows = warm_start.adapt((varied, params[1], params[2]), _new_skill_observations())
    assert rows == [] and same[0] is varied and same[1] is params[1]
    with pytest.raises(CheckpointError, match="do not fit this skill's 6 inputs"):
        warm_start.adapt(params, np.zeros((4, OBS + 1)))
    with pytest.raises(CheckpointError, match="first layer"):
        bad = {"params": {"hidden_0": {"kernel": jnp.zeros((OBS + 1, 8))}}}
        warm_start.adapt((params[0], bad, params[2]), _new_skill_observations())


# Source observation: a(2) b(1) c(3); the target drops b, moves c before a and adds d(2).
SOURCE_BLOCKS = (("a", 2), ("b", 1), ("c", 3))
TARGET_BLOCKS = (("c", 3), ("a", 2), ("d", 2))
TAKEN = [3, 4, 5, 0, 1]  # source index of each target input from a and c


def test_blocks_map_inputs_by_name_and_refuse_other_sizes():
    np.testing.assert_array_equal(
        warm_start.input_map(SOURCE_BLOCKS, TARGET_BLOCKS), [*TAKEN, -1, -1]
    )
    with pytest.raises(CheckpointError, match="block 'c' has 3 entries in the source, 2 here"):
        warm_start.input_map(SOURCE_BLOCKS, (("c", 2),))


def test_a_policy_moves_to_another_observation_layout():
    nets, params = _source()
    rng = np.random.default_rng(3)
    target_obs = rng.normal(size=(512, 7)).astype(np.float32)
    adapted, fresh = warm_start.adapt(params, target_obs, SOURCE_BLOCKS, TARGET_BLOCKS)
    # Source dim 1 (in a) and 3 (in c) were constant; d is new. Target: c = 0..2, a = 3..4.
    assert fresh == [0, 4, 5, 6]
    kernel = np.asarray(adapted[1]["params"]["hidden_0"]["kernel"])
    assert kernel.shape[0] == 7 and np.all(kernel[fresh] == 0.0)
    source_kernel = np.asarray(params[1]["params"]["hidden_0"]["kernel"])
    np.testing.assert_array_equal(kernel[[1, 2, 3]], source_kernel[[4, 5, 0]])
    np.testing.assert_array_equal(
        np.asarray(adapted[0].mean)[[1, 2, 3]], np.asarray(params[0].mean)[[4, 5, 0]]
    )
    # On the target's inputs it knew, the adapted policy acts as the source did with the
    # dropped input b at its running mean and the fresh ones at what it always saw.
    make = ppo_networks.make_inference_fn(nets)
    source = make((params[0], params[1]), deterministic=True)
    target = make((adapted[0], adapted[1]), deterministic=True)
    obs = jnp.asarray(target_obs[:16])
    as_source = jnp.zeros((16, OBS)).at[:, jnp.asarray(TAKEN)].set(obs[:, :5])
    as_source = as_source.at[:, 2].set(params[0].mean[2])
    as_source = as_source.at[:, 1].set(CONSTANT[1]).at[:, 3].set(CONSTANT[3])
    key = jax.random.PRNGKey(0)
    np.testing.assert_allclose(target(obs, key)[0], source(as_source, key)[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(CheckpointError, match="observation blocks 5"):
        warm_start.adapt(params, target_obs, SOURCE_BLOCKS[:2] + (("c", 2),), TARGET_BLOCKS)
