"""The high-level action contract (``hexjax.sim.tasks.actions``): no MJX compile."""

import jax.numpy as jnp
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.embodiment import state as part_state
from hexjax.embodiment.parts import PART_INDEX
from hexjax.sim.tasks import actions, locomotion


@pytest.fixture(scope="module", params=["compact", "wheeled"])
def layout(request):
    return part_state.layout(embodiment.load(request.param))


def test_encode_decode_round_trip(layout):
    rng = np.random.default_rng(0)
    targets = jnp.asarray(rng.normal(size=len(layout.act_part)), jnp.float32)
    cmd = locomotion.command(1, jnp.array([0.4, -0.1, 0.3]), 0.62)
    encoded = actions.encode(layout, targets, cmd)
    assert encoded.shape == (9, 16)
    others = np.asarray(encoded[actions.COMMAND_SLOT])
    np.testing.assert_allclose(others[:5], [0.4, -0.1, 0.3, 0.62, 0.0], atol=1e-6)
    assert not others[5:].any()
    fallback = jnp.full_like(targets, 7.0)
    back, cmd_back = actions.decode(layout, encoded, fallback)
    base = layout.act_part == actions.COMMAND_SLOT  # wheeled base servos: fed by the command
    np.testing.assert_allclose(np.asarray(back)[~base], np.asarray(targets)[~base], atol=1e-6)
    assert np.all(np.asarray(back)[base] == 7.0)
    assert int(cmd_back.mode) == locomotion.MODES.index("walk")
    np.testing.assert_allclose(np.asarray(cmd_back.velocity), [0.4, -0.1, 0.3], atol=1e-6)


def test_mode_comes_from_the_kneel_flag_and_the_speed():
    stand = actions.command_from_vector(jnp.array([0.01, 0.0, 0.02, 0.7, 0.2]))
    walk = actions.command_from_vector(jnp.array([0.3, 0.0, 0.0, 0.7, 0.0]))
    kneel = actions.command_from_vector(jnp.array([0.3, 0.0, 0.0, 0.4, 0.9]))
    assert [int(c.mode) for c in (stand, walk, kneel)] == [0, 1, 2]
    k = actions.command_vector(locomotion.command(2, jnp.zeros(3), 0.4))
    assert float(k[4]) == 1.0


def test_mask_marks_actuators_and_command_only(layout):
    mask = actions.mask(layout)
    joints = part_state.action_mask(layout)
    joints[actions.COMMAND_SLOT] = False
    assert mask.sum() == joints.sum() + len(actions.COMMAND_FIELDS)
    assert mask[PART_INDEX["others"], :5].all() and not mask[PART_INDEX["others"], 5:].any()
    assert np.array_equal(mask[: actions.COMMAND_SLOT], joints[: actions.COMMAND_SLOT])
