"""Oracle: MJX forward kinematics of random configurations against C MuJoCo."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hexjax import embodiment

TOL = 2e-4  # metres; MJX runs in float32


def _random_qpos(m, rng, n):
    qs = []
    for _ in range(n):
        q = m.key("stand").qpos.copy()
        for j in range(m.njnt):
            adr = m.jnt_qposadr[j]
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                q[adr : adr + 3] = rng.uniform(-1, 1, 3)
                quat = rng.normal(size=4)
                q[adr + 3 : adr + 7] = quat / np.linalg.norm(quat)
            elif m.jnt_limited[j]:
                q[adr] = rng.uniform(*m.jnt_range[j])
            else:
                q[adr] = rng.uniform(-np.pi, np.pi)
        qs.append(q)
    return np.stack(qs)


@pytest.mark.parametrize("name", embodiment.names())
def test_mjx_kinematics_matches_c_mujoco(name):
    m = embodiment.load(name).mj_model
    qpos = _random_qpos(m, np.random.default_rng(0), 4)
    mx = mjx.put_model(m)

    @jax.jit
    @jax.vmap
    def fk(q):
        d = mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=q))
        return d.xpos, d.site_xpos, d.geom_xpos

    xpos, site_xpos, geom_xpos = (np.asarray(a) for a in fk(qpos))
    d = mujoco.MjData(m)
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(xpos[i], d.xpos, atol=TOL)
        np.testing.assert_allclose(site_xpos[i], d.site_xpos, atol=TOL)
        np.testing.assert_allclose(geom_xpos[i], d.geom_xpos, atol=TOL)
