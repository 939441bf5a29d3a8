"""Reward terms for whole-body control skills, as free functions of arrays.

Every term is a pure function of arrays with any leading batch shape ``...``; the last axis (or
the last two, for per-site positions) is reduced. Tracking terms are *rewards* in ``(0, 1]``
(``exp(-k * error)``); regularisers are *costs* ``>= 0`` and get a negative weight in
:class:`RewardConfig`. :func:`combine_rewards` looks each named term's weight up in the config,
sums the weighted terms, and returns them per term under ``reward/<name>`` for logging, so a skill
env only has to build a ``{name: term}`` dict.

Shape letters: ``J`` joints, ``U`` commanded upper-body joints, ``E`` end-effector sites,
``C`` feet, ``A`` actions.

The four DeepMimic terms and their weights and kernel scales are the paper's
(``0.65 exp(-2 sum|dq|^2) + 0.1 exp(-0.1 sum|dqdot|^2) + 0.15 exp(-40 sum|dp_ee|^2)
+ 0.1 exp(-10 |dp_com|^2)``). The regularisers are not in the paper: their weights default to
zero, so the default config is exactly the paper's tracking reward, and each skill config turns on
the regularisers it needs with ``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax.numpy as jnp
from jaxtyping import Array, Float

from hexjax.errors import ConfigError, UnknownNameError
from hexjax.sim.tasks import geometry as geo

# ---------------------------------------------------------------------------------------------
# DeepMimic tracking terms: exp(-k * squared error), in (0, 1].


def pose_reward(
    q: Float[Array, "... J"], q_ref: Float[Array, "... J"], scale: float
) -> Float[Array, "..."]:
    """``exp(-scale * sum_j (q_j - q_ref_j)^2)``: joint positions against the reference pose."""
    return jnp.exp(-scale * jnp.sum(jnp.square(q - q_ref), axis=-1))


def velocity_reward(
    qd: Float[Array, "... J"], qd_ref: Float[Array, "... J"], scale: float
) -> Float[Array, "..."]:
    """``exp(-scale * sum_j (qd_j - qd_ref_j)^2)``: joint velocities against the reference."""
    return jnp.exp(-scale * jnp.sum(jnp.square(qd - qd_ref), axis=-1))


def end_effector_reward(
    p_ee: Float[Array, "... E 3"], p_ee_ref: Float[Array, "... E 3"], scale: float
) -> Float[Array, "..."]:
    """``exp(-scale * sum_e |p_e - p_ref_e|^2)``: hand and foot positions against the reference.

    Positions should be expressed in a frame that makes the skill's error meaningful (DeepMimic
    uses the character's heading frame), which is the env's choice, not this function's.
    """
    return jnp.exp(-scale * jnp.sum(jnp.square(p_ee - p_ee_ref), axis=(-2, -1)))


def com_reward(
    p_com: Float[Array, "... 3"], p_com_ref: Float[Array, "... 3"], scale: float
) -> Float[Array, "..."]:
    """``exp(-scale * |p_com - p_com_ref|^2)``: the centre of mass against the reference."""
    return jnp.exp(-scale * jnp.sum(jnp.square(p_com - p_com_ref), axis=-1))


# ---------------------------------------------------------------------------------------------
# Command tracking terms: exp(-error / sigma), in (0, 1].


def command_velocity_reward(
    v: Float[Array, "... D"], v_cmd: Float[Array, "... D"], sigma: float
) -> Float[Array, "..."]:
    """``exp(-|v - v_cmd|^2 / sigma)``: base velocity (e.g. planar linear, or yaw rate) vs command.

    ``sigma`` is the squared error at which the reward falls to ``1/e``; a smaller sigma asks for
    tighter tracking but gives a weaker gradient far from the command.
    """
    return jnp.exp(-jnp.sum(jnp.square(v - v_cmd), axis=-1) / sigma)


def upper_body_reward(
    q_upper: Float[Array, "... U"], q_upper_target: Float[Array, "... U"], sigma: float
) -> Float[Array, "..."]:
    """``exp(-sum_u (q_u - q_target_u)^2 / sigma)``: commanded arm/waist joint targets.

    The high-level policy drives arms and waist through commands; the legs must keep balance while
    these joints follow them, so the WBC is rewarded for reaching the commanded targets.
    """
    return jnp.exp(-jnp.sum(jnp.square(q_upper - q_upper_target), axis=-1) / sigma)


def position_reward(
    xy: Float[Array, "... 2"], target_xy: Float[Array, "... 2"], sigma: float
) -> Float[Array, "..."]:
    """``exp(-|p - p_target|^2 / sigma)`` on the base's horizontal position: a skill done in place
    (the half-kneel) stays where it started, as a task that kneels at a table needs."""
    return jnp.exp(-jnp.sum(jnp.square(xy - target_xy), axis=-1) / sigma)


def heading_reward(
    yaw: Float[Array, "..."], target_yaw: Float[Array, "..."], sigma: float
) -> Float[Array, "..."]:
    """``exp(-wrap(yaw - yaw_target)^2 / sigma)`` on the base's heading: a skill done in place
    keeps facing the way it started (the table a task kneels at), whichever way it turned."""
    return jnp.exp(-jnp.square(geo.wrap_angle(yaw - target_yaw)) / sigma)


def height_reward(
    height: Float[Array, "..."], target_height: Float[Array, "..."] | float, sigma: float
) -> Float[Array, "..."]:
    """``exp(-(h - h_target)^2 / sigma)``: the commanded torso height (stand tall, half-kneel).

    The bounded counterpart of :func:`base_height_cost`: a skill whose per-step reward can go
    negative teaches the policy to end its episodes early (falling stops the cost), so a skill
    that must travel far in height (the half-kneel, 0.3 m) rewards it instead.
    """
    return jnp.exp(-jnp.square(height - target_height) / sigma)


# ---------------------------------------------------------------------------------------------
# Regularisers: costs >= 0 (weight them negatively).


def action_rate_cost(
    action: Float[Array, "... A"], last_action: Float[Array, "... A"]
) -> Float[Array, "..."]:
    """``sum (a_t - a_{t-1})^2``: discourages jerky actions that excite the real actuators."""
    return jnp.sum(jnp.square(action - last_action), axis=-1)


def torque_cost(torque: Float[Array, "... J"]) -> Float[Array, "..."]:
    """``sum tau^2``: actuator effort, a proxy for energy and heat."""
    return jnp.sum(jnp.square(torque), axis=-1)


def joint_limit_cost(
    q: Float[Array, "... J"],
    lower: Float[Array, " J"],
    upper: Float[Array, " J"],
    soft_fraction: float = 0.9,
) -> Float[Array, "..."]:
    """Summed distance by which joints pass their soft limits (``soft_fraction`` of the range).

    Zero inside the soft range, so the policy is free there; linear outside, so it is pushed back
    before the hard limits (where MuJoCo's constraint forces would act) are reached.
    """
    mid = 0.5 * (lower + upper)  # (J,)
    half = 0.5 * (upper - lower) * soft_fraction  # (J,)
    below = jnp.maximum(mid - half - q, 0.0)  # (..., J)
    above = jnp.maximum(q - (mid + half), 0.0)  # (..., J)
    return jnp.sum(below + above, axis=-1)


def feet_slip_cost(
    foot_velocity_xy: Float[Array, "... C 2"], foot_contact: Float[Array, "... C"]
) -> Float[Array, "..."]:
    """``sum_c contact_c * |v_xy,c|^2``: feet that touch the ground should not slide on it."""
    return jnp.sum(foot_contact * jnp.sum(jnp.square(foot_velocity_xy), axis=-1), axis=-1)


def orientation_cost(gravity_in_base: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """``g_x^2 + g_y^2`` of the unit gravity vector in the base frame: zero when upright."""
    return jnp.sum(jnp.square(gravity_in_base[..., :2]), axis=-1)


def base_height_cost(
    height: Float[Array, "..."], target_height: Float[Array, "..."] | float
) -> Float[Array, "..."]:
    """``(h - h_target)^2``: the commanded base height (stand tall, crouch, half-kneel)."""
    return jnp.square(height - target_height)


# ---------------------------------------------------------------------------------------------
# Configuration and combination.


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Weights (one field per term name) and kernel scales of the WBC reward.

    A term named ``n`` in the dict given to :func:`combine_rewards` is multiplied by the field
    ``n`` here. Tracking rewards carry positive weights; regulariser costs carry negative ones.
    Defaults: the paper's DeepMimic reward, every command term and regulariser off. The four
    DeepMimic weights (pose, velocity, end_effector, com) sum to 1, so a perfect imitation earns
    1 per step; their kernel scales (``*_scale``, the paper's) are sharper when larger.
    """

    pose: float = 0.65  # DeepMimic weight of the joint positions against the reference
    velocity: float = 0.1  # DeepMimic weight of the joint velocities against the reference
    end_effector: float = 0.15  # DeepMimic weight of hand and foot positions against the reference
    com: float = 0.1  # DeepMimic weight of the centre of mass against the reference
    command_velocity: float = 0.0  # weight of the base velocity against its command
    upper_body: float = 0.0  # weight of the arm and waist joints against their commanded targets
    height: float = 0.0  # weight of the torso height against its command (a bounded reward)
    position: float = 0.0  # weight of the base's horizontal position against the reference's
    heading: float = 0.0  # weight of the base's heading against the reference's
    action_rate: float = 0.0  # cost weight (negative) of sum (a_t - a_{t-1})^2: jerky actions
    torque: float = 0.0  # cost weight (negative) of sum tau^2: actuator effort
    joint_limit: float = 0.0  # cost weight (negative) of joint travel past the soft limits
    feet_slip: float = 0.0  # cost weight (negative) of the sliding of feet in ground contact
    orientation: float = 0.0  # cost weight (negative) of base tilt (g_x^2 + g_y^2, base frame)
    base_height: float = 0.0  # cost weight (negative) of (h - h_target)^2, the commanded height

    pose_scale: float = 2.0  # k of the pose term exp(-k sum (q - q_ref)^2), 1/rad^2
    velocity_scale: float = 0.1  # k of the velocity term exp(-k sum (qd - qd_ref)^2)
    end_effector_scale: float = 40.0  # k of the end-effector term exp(-k sum |dp|^2), 1/m^2
    com_scale: float = 10.0  # k of the centre-of-mass term exp(-k |dp|^2), 1/m^2
    # Squared velocity error at which the command_velocity reward falls to 1/e.
    command_velocity_sigma: float = 0.25
    upper_body_sigma: float = 0.25  # rad^2: squared joint error at which upper_body is 1/e
    height_sigma: float = 0.02  # m^2: 1/e at 0.14 m from the commanded height
    position_sigma: float = 0.05  # m^2: 1/e at 0.22 m from the reference's base position
    heading_sigma: float = 0.5  # rad^2: 1/e at 0.71 rad (40 deg) from the reference's heading
    # Soft joint range as a fraction of the hard range, for joint_limit_cost.
    joint_limit_soft_fraction: float = 0.9

    def __post_init__(self):
        for name in ("pose_scale", "velocity_scale", "end_effector_scale", "com_scale"):
            if getattr(self, name) < 0:
                raise ConfigError(f"RewardConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in (
            "command_velocity_sigma",
            "upper_body_sigma",
            "height_sigma",
            "position_sigma",
            "heading_sigma",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"RewardConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.joint_limit_soft_fraction <= 1.0:
            raise ConfigError(
                "RewardConfig.joint_limit_soft_fraction must be in (0, 1], got "
                f"{self.joint_limit_soft_fraction}"
            )


TERM_NAMES: tuple[str, ...] = (
    "pose",
    "velocity",
    "end_effector",
    "com",
    "command_velocity",
    "upper_body",
    "height",
    "position",
    "heading",
    "action_rate",
    "torque",
    "joint_limit",
    "feet_slip",
    "orientation",
    "base_height",
)
"""The term names :func:`combine_rewards` accepts: the weight fields of :class:`RewardConfig`."""


def deepmimic_terms(
    cfg: RewardConfig,
    q: Float[Array, "... J"],
    q_ref: Float[Array, "... J"],
    qd: Float[Array, "... J"],
    qd_ref: Float[Array, "... J"],
    p_ee: Float[Array, "... E 3"],
    p_ee_ref: Float[Array, "... E 3"],
    p_com: Float[Array, "... 3"],
    p_com_ref: Float[Array, "... 3"],
) -> dict[str, Float[Array, "..."]]:
    """The four DeepMimic tracking terms, unweighted, with the config's kernel scales."""
    return {
        "pose": pose_reward(q, q_ref, cfg.pose_scale),
        "velocity": velocity_reward(qd, qd_ref, cfg.velocity_scale),
        "end_effector": end_effector_reward(p_ee, p_ee_ref, cfg.end_effector_scale),
        "com": com_reward(p_com, p_com_ref, cfg.com_scale),
    }


def combine_rewards(
    terms: Mapping[str, Float[Array, "..."]], cfg: RewardConfig
) -> tuple[Float[Array, "..."], dict[str, Float[Array, "..."]]]:
    """Weight each named term by its config field and sum them.

    Returns ``(reward, metrics)`` where ``metrics["reward/<name>"]`` is the *weighted* term, so
    the logged terms add up to the reward and show which term dominates it. Unknown names raise
    (at trace time) rather than being silently dropped.
    """
    if not terms:
        raise ConfigError("combine_rewards needs at least one term; got an empty dict")
    weighted = {}
    for name, value in terms.items():
        if name not in TERM_NAMES:
            raise UnknownNameError("reward term", name, TERM_NAMES)
        weighted[name] = getattr(cfg, name) * value
    reward = sum(weighted.values())
    return reward, {f"reward/{name}": value for name, value in weighted.items()}
