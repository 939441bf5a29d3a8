"""EnvConfig choices that need no MJX compile."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.errors import ConfigError
from hexjax.sim.env import EnvConfig, HumanoidEnv
from hexjax.vla.program import dot_precisions


def test_sim_dt_override_sets_the_physics_step_and_the_substeps():
    emb = embodiment.load("compact")
    plain = HumanoidEnv(emb)
    coarse = HumanoidEnv(emb, EnvConfig(sim_dt=0.004))
    assert plain._n_substeps == 10 and float(plain.sys.opt.timestep) == pytest.approx(0.002)
    assert coarse._n_substeps == 5 and float(coarse.sys.opt.timestep) == pytest.approx(0.004)
    assert coarse.dt == plain.dt == emb.ctrl_dt  # the control period does not change
    assert emb.mj_model.opt.timestep == pytest.approx(0.002)  # the embodiment is untouched
    np.testing.assert_array_equal(coarse._default_ctrl, plain._default_ctrl)


@pytest.mark.parametrize("dt", [0.003, 0.05, -0.001])
def test_a_sim_dt_that_does_not_divide_ctrl_dt_is_refused(dt):
    with pytest.raises(ConfigError, match="sim_dt"):
        HumanoidEnv(embodiment.load("compact"), EnvConfig(sim_dt=dt))


def test_every_matrix_product_of_reset_and_step_runs_at_the_configured_precision():
    """Traced, not compiled: the physics' products carry HIGHEST by default (float32 on a TF32
    GPU too), and none do at "default"; products outside the env keep JAX's default."""
    emb = embodiment.load("compact")
    for precision, expected in (("highest", "HIGHEST"), ("default", "default")):
        env = HumanoidEnv(emb, EnvConfig(matmul_precision=precision))
        state = jax.eval_shape(env.reset, jax.random.key(0))
        step = jax.make_jaxpr(env.step)(state, jnp.zeros(env.action_size))
        reset = jax.make_jaxpr(env.reset)(jax.random.key(0))
        for jaxpr in (step.jaxpr, reset.jaxpr):
            counts = dot_precisions(jaxpr)
            assert counts[expected] > 0 and set(counts) == {expected}, counts
    outside = jax.make_jaxpr(lambda a: a @ a)(jnp.ones((2, 2)))
    assert set(dot_precisions(outside.jaxpr)) == {"default"}


def test_an_unknown_matmul_precision_is_refused():
    with pytest.raises(ConfigError, match="matmul_precision.*'highest' or 'default'"):
        EnvConfig(matmul_precision="tf32")
