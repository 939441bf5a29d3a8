"""Domain randomisation of the MJX model, as a brax ``randomization_fn``.

brax's training wrappers call ``fn(sys, rng)`` with one key per environment and vmap the env over
the returned batched model with the returned ``in_axes``; only the randomised fields get a batch
axis. Randomised: floor and foot friction, body masses, PD gains (kp and kd scaled together with
the position feedback, so the target pose is unchanged). Action latency and pushes are per-episode
env features (``EnvConfig``), not model fields.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
from mujoco import mjx

from hexjax.errors import ConfigError


@dataclass(frozen=True)
class RandomizeConfig:
    friction: tuple[float, float] = (0.4, 1.2)  # absolute sliding friction of contact pairs
    mass_scale: tuple[float, float] = (0.9, 1.1)  # per-body multiplicative factor
    kp_scale: tuple[float, float] = (0.9, 1.1)  # per-actuator stiffness factor
    kd_scale: tuple[float, float] = (0.9, 1.1)  # per-actuator damping factor

    def __post_init__(self):
        for name in ("friction", "mass_scale", "kp_scale", "kd_scale"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"{name} must satisfy 0 < low <= high, got {(lo, hi)}")


_FIELDS = ("pair_friction", "body_mass", "actuator_gainprm", "actuator_biasprm")


def _randomized_fields(sys: mjx.Model, rng: jax.Array, cfg: RandomizeConfig) -> dict:
    key_f, key_m, key_p, key_d = jax.random.split(rng, 4)
    del rng
    npair = sys.pair_friction.shape[0]
    friction = jax.random.uniform(key_f, (npair,), minval=cfg.friction[0], maxval=cfg.friction[1])
    body_mass = sys.body_mass * jax.random.uniform(
        key_m, sys.body_mass.shape, minval=cfg.mass_scale[0], maxval=cfg.mass_scale[1]
    )
    nu = sys.actuator_gainprm.shape[0]
    kp = jax.random.uniform(key_p, (nu,), minval=cfg.kp_scale[0], maxval=cfg.kp_scale[1])
    kd = jax.random.uniform(key_d, (nu,), minval=cfg.kd_scale[0], maxval=cfg.kd_scale[1])
    # Position actuators: force = kp * ctrl - kp * q - kd * qdot
    # (gainprm[0], biasprm[1], biasprm[2]).
    return {
        "pair_friction": sys.pair_friction.at[:, 0].set(friction).at[:, 1].set(friction),
        "body_mass": body_mass,
        "actuator_gainprm": sys.actuator_gainprm.at[:, 0].multiply(kp),
        "actuator_biasprm": sys.actuator_biasprm.at[:, 1].multiply(kp).at[:, 2].multiply(kd),
    }


def randomize_model(sys: mjx.Model, rng: jax.Array, cfg: RandomizeConfig) -> mjx.Model:
    """One randomised copy of ``sys``."""
    return sys.tree_replace(_randomized_fields(sys, rng, cfg))


def domain_randomizer(cfg: RandomizeConfig = RandomizeConfig()):
    """A brax ``randomization_fn(sys, rng) -> (batched_sys, in_axes)``.

    Only the randomised fields get a leading batch axis (one entry per key in ``rng``); every
    other field stays shared, and ``in_axes`` says so (0 for the randomised fields, else None).
    """

    def fn(sys: mjx.Model, rng: jax.Array):
        fields = jax.vmap(lambda key: _randomized_fields(sys, key, cfg))(rng)
        in_axes = jax.tree.map(lambda _: None, sys).tree_replace({f: 0 for f in _FIELDS})
        return sys.tree_replace(fields), in_axes

    return fn
