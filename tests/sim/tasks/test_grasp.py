"""Two-hand assisted grasp: when it starts, when it lets go, and that it is not retaken at once."""

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.sim.tasks import grasp, registry


@pytest.fixture(scope="module")
def scene():
    env = registry.make_env("bring_pack", "compact")
    m = env.embodiment.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # the box as the scene file places it (no jitted reset to compile)
    return env, mjx.put_data(m, d)


def _hands_at(env, d, out: float):
    """``d`` with both hand sites ``out`` m outside the box's side walls (negative: inside)."""
    spec = env.grasp_spec
    box = 0  # the box is bring_pack's first grasp object
    _, sides = grasp.grasp_points(spec, d)
    y_axis = d.xmat[spec.body[box]].reshape(3, 3)[:, 1]
    hands = np.stack([sides[box, 0] + out * y_axis, sides[box, 1] - out * y_axis])
    return d.replace(site_xpos=d.site_xpos.at[spec.hand_site].set(hands))


def test_box_is_released_by_parting_from_the_tightest_hold_and_not_taken_straight_back(scene):
    env, d = scene
    spec, ctrl = env.grasp_spec, env._default_ctrl
    radius, gap = spec.config.radius, spec.config.release_gap
    assert bool(spec.two_hands[0])

    def step(state, out):
        return grasp.update(spec, state, _hands_at(env, d, out), ctrl)

    state = step(grasp.initial(spec), radius - 0.01)  # the grasp starts inside the radius
    assert int(state.holder[0]) == 2
    state = step(state, 0.01)  # the hands close in on the walls
    assert int(state.holder[0]) == 2
    np.testing.assert_allclose(float(state.width[0]), 2 * (spec.half_width[0] + 0.01), atol=1e-5)
    state = step(state, -0.02)  # ... and sink into them: the hold is the box's own width
    np.testing.assert_allclose(float(state.width[0]), 2 * spec.half_width[0], atol=1e-5)
    # Back from there (a swaying arm), parted by less than the gap from the walls: still held.
    state = step(state, 0.5 * gap - 0.005)
    assert int(state.holder[0]) == 2
    # Parted by more than the gap from the tightest hold, yet closer than where it started (the
    # start width would still hold it): released.
    out = 0.5 * gap + 0.005
    assert out < radius - 0.01
    state = step(state, out)
    assert int(state.holder[0]) == -1
    for _ in range(2):  # the hands linger within the radius: not taken again
        state = step(state, out)
        assert int(state.holder[0]) == -1
    state = step(state, radius + 0.05)  # away from the box ...
    assert int(state.holder[0]) == -1
    state = step(state, radius - 0.01)  # ... and back: taken again
    assert int(state.holder[0]) == 2
    np.testing.assert_allclose(
        float(state.width[0]), 2 * (spec.half_width[0] + radius - 0.01), atol=1e-5
    )
