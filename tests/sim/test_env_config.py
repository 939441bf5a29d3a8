"""EnvConfig choices that need no MJX compile."""

import numpy as np
import pytest

from hexjax import embodiment
from hexjax.errors import ConfigError
from hexjax.sim.env import EnvConfig, HumanoidEnv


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
