import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hexjax.errors import ConfigError
from hexjax.vla.optim import OptimConfig, make_optimizer, param_labels, schedules, stage_at


def test_every_parameter_has_a_group(tiny_policy):
    labels = param_labels(tiny_policy.abstract_params())
    by_top = {}
    for path, label in jax.tree_util.tree_flatten_with_path(labels)[0]:
        by_top.setdefault(path[0].key, set()).add(label)
    assert by_top == {"vlm": {"vlm"}, "query_proj": {"vlm"}, "upp": {"upp"}, "action": {"action"}}


def test_schedules_warm_up_then_decay_to_the_minimum():
    cfg = OptimConfig()
    s = schedules(cfg)
    assert float(s["vlm"](0)) == 0.0
    assert np.isclose(s["vlm"](5_000), 1e-5) and np.isclose(s["action"](5_000), 2e-5)
    assert np.isclose(s["upp"](2_000), 2e-5) and float(s["upp"](1_000)) < 2e-5
    for sched in s.values():
        assert np.isclose(sched(200_000), 1e-6)
    ft = OptimConfig.finetune()
    assert np.isclose(schedules(ft)["upp"](1_000), 4e-5) and ft.total_steps == 20_000
    assert stage_at(0, cfg) == "upp_warmup" and stage_at(2_000, cfg) == "joint"
    with pytest.raises(ConfigError):
        OptimConfig(total_steps=100)


def test_group_learning_rates_and_clipping():
    """Adam's second step moves every weight by about its group's LR, whatever the gradient's
    scale; and the clipped gradient norm is at most 1."""
    cfg = OptimConfig(
        vlm_lr=1e-3,
        upp_lr=2e-3,
        action_lr=4e-3,
        min_lr=0.0,
        warmup_steps=1,
        upp_warmup_steps=1,
        total_steps=1_000_000,
        weight_decay=0.0,
    )
    params = {
        "vlm": jnp.ones(3),
        "query_proj": jnp.ones(2),
        "upp": jnp.ones(3),
        "action": jnp.ones(3),
    }
    opt = make_optimizer(cfg)
    state = opt.init(params)
    grads = jax.tree.map(lambda x: 1e4 * jnp.ones_like(x), params)
    _, state = opt.update(grads, state, params)  # step 0: learning rate 0 (warm-up start)
    updates, _ = opt.update(grads, state, params)
    for name, lr in {"vlm": 1e-3, "query_proj": 1e-3, "upp": 2e-3, "action": 4e-3}.items():
        np.testing.assert_allclose(updates[name], -lr, rtol=1e-3)
    # the chain clips first: Adam's first moment after step 0 is (1 - b1) * clipped gradient
    adam = [
        s
        for s in jax.tree.leaves(state, is_leaf=lambda x: isinstance(x, optax.ScaleByAdamState))
        if isinstance(s, optax.ScaleByAdamState)
    ]
    assert len(adam) == 3  # one Adam per group
    np.testing.assert_allclose(
        optax.tree.norm([s.mu for s in adam]), 0.1 * cfg.grad_clip, rtol=1e-4
    )
