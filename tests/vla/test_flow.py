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
