"""Loose objects of the task scenes: a can stands on its rounded end, a plain capsule does not."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax.errors import RobotModelError
from hexjax.sim.tasks import scene

RADIUS, HALF = 0.02, 0.016


def _settle(kind: str, tilt: float, seconds: float = 2.0) -> float:
    """Cosine between the object's axis and the vertical after ``seconds`` of MJX physics on a
    floor, started tipped by ``tilt`` rad about x."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(1, 1, 0.1))
    scene.add_object(spec, "can", kind, (RADIUS, HALF), (0, 0, RADIUS + HALF), (0, 0, 1, 1), 0.1)
    scene.add_pairs(spec, ["can"], ["floor"])
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[3:7] = (np.cos(tilt / 2), np.sin(tilt / 2), 0, 0)
    mx, dx = mjx.put_model(m), mjx.put_data(m, d)
    steps = int(seconds / m.opt.timestep)
    dx = jax.jit(lambda dx: jax.lax.fori_loop(0, steps, lambda _, d: mjx.step(mx, d), dx))(dx)
    q = np.asarray(dx.qpos[3:7])
    return float(1 - 2 * (q[1] ** 2 + q[2] ** 2))


def test_a_tipped_can_rights_itself_and_a_capsule_falls():
    assert _settle("can", 0.3) > 0.98
    assert _settle("capsule", 0.05) < 0.5


def test_can_ballast_is_low_and_keeps_the_mass():
    spec = mujoco.MjSpec()
    scene.add_object(spec, "can", "can", (RADIUS, HALF), (0, 0, 0.5), (0, 0, 1, 1), 0.1)
    m = spec.compile()
    assert m.ngeom == 1  # the ballast is an inertial, not a geom the camera or contacts see
    assert m.body_mass[1] == pytest.approx(0.1)
    assert m.body_ipos[1][2] < -HALF  # centre of mass below the bottom hemisphere's centre


def test_a_tall_can_is_refused():
    with pytest.raises(RobotModelError, match="kind 'capsule'"):
        scene.add_object(mujoco.MjSpec(), "tall", "can", (0.02, 0.05), (0, 0, 0.5), (0, 0, 1, 1), 1)
