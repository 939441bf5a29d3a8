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


def test_sampler_reaches_a_known_gaussian():
    """Oracle: for data ~ N(mu, s^2) and noise ~ N(0, 1) the exact velocity of the path is
    v(x, l) = mu + (l s^2 - (1 - l)) / V (x - l mu), V = (1 - l)^2 + l^2 s^2; integrating it from
    noise must give samples of N(mu, s^2)."""
    mu, s = 2.0, 0.5

    def velocity(x, lam):
        lam = lam[:, None]
        var = (1 - lam) ** 2 + lam**2 * s**2
        return mu + (lam * s**2 - (1 - lam)) / var * (x - lam * mu)

    x0 = jax.random.normal(jax.random.key(0), (20000, 1))
    x1 = euler_sample(velocity, x0, 200)
    assert abs(float(x1.mean()) - mu) < 0.02
    assert abs(float(x1.std()) - s) < 0.02
