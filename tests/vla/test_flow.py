import jax
import jax.numpy as jnp
import numpy as np

from hexjax.vla.flow import euler_sample, interpolate, sample_time, target_velocity


def test_path_endpoints_and_target():
    noise, data = jnp.full((2, 3), -1.0), jnp.full((2, 3), 3.0)
    np.testing.assert_allclose(
        interpolate(noise, data, jnp.array([0.0, 1.0])), [[-1.0] * 3, [3.0] * 3]
    )
    np.testing.assert_allclose(
        interpolate(noise, data, jnp.array([0.25, 0.5])), [[0.0] * 3, [1.0] * 3]
    )
    np.testing.assert_allclose(target_velocity(noise, data), 4.0)


def test_time_distributions():
    key = jax.random.key(0)
    u = sample_time(key, (20000,), "uniform")
    b = sample_time(key, (20000,), "beta")
    assert 0 <= u.min() and u.max() < 1 and abs(float(u.mean()) - 0.5) < 0.01
    # (0.999 - Beta(1.5, 1)) / 0.999: mean (0.999 - 0.6) / 0.999 = 0.3994, within (0, 1)
    assert 0 <= b.min() and b.max() <= 1 and abs(float(b.mean()) - 0.3994) < 0.01


def test_euler_is_exact_on_a_straight_path():
    noise, data = jnp.array([[0.3, -2.0]]), jnp.array([[1.0, 5.0]])
    out = euler_sample(lambda x, lam: jnp.broadcast_to(data - noise, x.shape), noise, 1)
    np.testing.assert_allclose(out, data, rtol=1e-6)


def test_sampler_recovers_a_gaussian_mixture():
    """Oracle: for data from a mixture of N(mu_k, s_k^2) and noise N(0, 1) the exact velocity of
    the path is the posterior-weighted sum over components of
    mu_k + (l s_k^2 - (1 - l)) / V_k (x - l mu_k), V_k = (1 - l)^2 + l^2 s_k^2, with weights
    w_k ~ pi_k N(x; l mu_k, V_k). Integrating it from noise must give the mixture's modes and
    moments (not their average)."""
    pi, mu, s = jnp.array([0.3, 0.7]), jnp.array([-2.0, 1.5]), jnp.array([0.3, 0.5])

    def velocity(x, lam):
        lam = lam[:, None]  # (N, 1) against components (1, K)
        var = (1 - lam) ** 2 + lam**2 * s**2
        log_w = jnp.log(pi) - 0.5 * jnp.log(var) - 0.5 * (x - lam * mu) ** 2 / var
        w = jax.nn.softmax(log_w, axis=-1)
        v = mu + (lam * s**2 - (1 - lam)) / var * (x - lam * mu)
        return jnp.sum(w * v, axis=-1, keepdims=True)

    x1 = euler_sample(velocity, jax.random.normal(jax.random.key(0), (20000, 1)), 200)[:, 0]
    left = x1 < 0
    assert abs(float(left.mean()) - 0.3) < 0.02  # mode weights
    assert abs(float(x1[left].mean()) + 2.0) < 0.05 and abs(float(x1[~left].mean()) - 1.5) < 0.05
    assert abs(float(x1[left].std()) - 0.3) < 0.05 and abs(float(x1[~left].std()) - 0.5) < 0.05
    assert float(jnp.mean(jnp.abs(x1) < 0.5)) < 0.02  # nothing at the average


def test_unrolled_euler_equals_the_scan_and_has_no_loop():
    """``unroll=True`` gives the scan's numbers with the steps written out: its program holds
    no scan, the default's holds one."""

    def velocity(x, lam):  # depends on x and lambda: any step out of order changes the result
        return jnp.sin(3.0 * x) * (1.0 + lam[:, None])

    x0 = jax.random.normal(jax.random.key(1), (3, 4))
    looped = euler_sample(velocity, x0, 5)
    unrolled = euler_sample(velocity, x0, 5, unroll=True)
    np.testing.assert_allclose(unrolled, looped, rtol=1e-6, atol=1e-6)
    assert not np.allclose(euler_sample(velocity, x0, 4, unroll=True), looped, atol=1e-3)

    def primitives(unroll):
        jaxpr = jax.make_jaxpr(lambda x: euler_sample(velocity, x, 5, unroll=unroll))(x0)
        return {eqn.primitive.name for eqn in jaxpr.jaxpr.eqns}

    assert "scan" in primitives(False)
    assert "scan" not in primitives(True)
