"""One command interface for every whole-body skill, and the env base that consumes it.

A :class:`Command` is what the high-level policy (or a user) sends the whole-body controller:
a mode (stand, walk, kneel), a base velocity ``(vx, vy, yaw_rate)`` in the heading frame, a torso
height, and absolute joint targets for the upper body (both arms and the waist, in the order of
:func:`upper_joint_names`). Every skill env takes the same struct, so the controller can hand one
command to whichever skill is active.

:class:`SkillEnv` is the base of the skill envs. It keeps the skill's carry (:class:`SkillCarry`:
the command, the reference phase and clip, the upper-body target schedule) inside the base env's
``EnvInfo`` and adds what every skill shares:

* upper-body targets are resampled every few seconds during training (uniform inside the joint
  limits, scaled towards the stand pose: the arms by ``upper_fraction``, the waist by
  ``waist_fraction``) and blended smoothly (smoothstep) from one sample to the next, over the
  whole interval or, with ``upper_move_s``, over a shorter move that then holds the target (fast
  arm swings, as the tasks' gestures make);
* the upper-body entries of the policy's action are *residuals around the commanded targets*: the
  env composes them into absolute targets (normalised to the actuator's control range) before the
  base env's latency queue, so the arms follow the command from the first step of training and the
  policy's job is to keep balance while they move;
* brax's ``AutoResetWrapper`` restores physics but not ``info``; when an episode ends, the skill
  carry is restored to the episode's first carry, so phase and command match the restored pose.

Shape letters: ``A`` actions, ``U`` upper-body joints, ``M`` modes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from flax import struct
from jaxtyping import Array, Float, Int
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError, UnknownNameError
from hexjax.sim.env import EnvConfig, EnvInfo, HumanoidEnv, with_env_precision
from hexjax.sim.tasks import geometry as geo

MODES: tuple[str, ...] = ("stand", "walk", "kneel")
STAND, WALK, KNEEL = range(len(MODES))
UPPER_PARTS: tuple[str, ...] = ("left_arm", "right_arm", "waist")
# Driven by the high level directly (its action's joint targets), not by the controller's skills
DIRECT_PARTS: tuple[str, ...] = ("left_hand", "right_hand", "head")


def mode_index(name: str) -> int:
    if name not in MODES:
        raise UnknownNameError("mode", name, MODES)
    return MODES.index(name)


def upper_joint_names(emb: Embodiment) -> tuple[str, ...]:
    """Joints the command drives directly: both arms, then the waist (canonical part order)."""
    return tuple(j for part in UPPER_PARTS for j in emb.parts[part])


def to_unit(target: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Absolute joint targets -> the normalised [-1, 1] action entries the env carries."""
    return jnp.clip(2.0 * (target - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def from_unit(action: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Normalised [-1, 1] action entries -> absolute joint targets in [lo, hi]."""
    return lo + 0.5 * (action + 1.0) * (hi - lo)


@struct.dataclass
class Command:
    """What the whole-body controller is asked to do. Any leading batch shape is allowed."""

    mode: Int[Array, ""]  # index into MODES
    velocity: Float[Array, " 3"]  # (vx, vy, yaw_rate) in the heading frame, m/s and rad/s
    height: Float[Array, ""]  # torso height target (m)
    upper: Float[Array, " U"]  # absolute joint targets of upper_joint_names(emb) (rad)


def make_command(
    emb: Embodiment,
    mode: str = "stand",
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
    height: float | None = None,
    upper: Mapping[str, np.ndarray] | np.ndarray | None = None,
) -> Command:
    """A command from names: ``upper`` is a joint vector, or ``{part: targets}`` per canonical part.

    Parts left out of the mapping keep the stand pose; ``height`` defaults to the stand height.
    """
    stand_upper = emb.default_qpos[emb.qpos_adr(upper_joint_names(emb))]
    if upper is None:
        upper_vec = stand_upper
    elif isinstance(upper, Mapping):
        unknown = set(upper) - set(UPPER_PARTS)
        if unknown:
            raise UnknownNameError("upper-body part", sorted(unknown)[0], UPPER_PARTS)
        pieces, start = [], 0
        for part in UPPER_PARTS:
            n = len(emb.parts[part])
            value = np.asarray(upper.get(part, stand_upper[start : start + n]), np.float32)
            if value.shape != (n,):
                raise ConfigError(f"upper[{part!r}] needs shape ({n},), got {value.shape}")
            pieces.append(value)
            start += n
        upper_vec = np.concatenate(pieces)
    else:
        upper_vec = np.asarray(upper, np.float32)
        if upper_vec.shape != stand_upper.shape:
            raise ConfigError(
                f"upper needs one target per joint of {upper_joint_names(emb)}, "
                f"shape {stand_upper.shape}, got {upper_vec.shape}"
            )
    if height is None:
        data = mujoco.MjData(emb.mj_model)
        data.qpos[:] = emb.default_qpos
        mujoco.mj_kinematics(emb.mj_model, data)
        height = float(data.site_xpos[emb.site_id("torso"), 2])
    return Command(
        mode=jnp.asarray(mode_index(mode), jnp.int32),
        velocity=jnp.asarray(velocity, jnp.float32),
        height=jnp.asarray(height, jnp.float32),
        upper=jnp.asarray(upper_vec, jnp.float32),
    )


@dataclass(frozen=True)
class CommandConfig:
    """How skill envs sample commands during training."""

    interval_s: tuple[float, float] = (4.0, 8.0)  # base command (velocity / posture) resampling
    upper_interval_s: tuple[float, float] = (2.0, 4.0)  # upper-body target resampling
    upper_fraction: float = 0.5  # arm targets = stand + f * (U(limits) - stand); 0: the stand pose
    waist_fraction: float | None = None  # the same for the waist joints; None: upper_fraction
    # seconds a new upper-body target takes to reach, uniform, at most the interval; None: the
    # whole interval (the slowest moves)
    upper_move_s: tuple[float, float] | None = None
    upper_hold_prob: float = 0.25  # chance that a new upper-body target is the stand pose
    # Head joints: targets drawn as the arms' are (stand + f * (U(limits) - stand)) on the
    # upper-body schedule, which the head's PD targets then follow whatever the policy outputs:
    # under the controller the high level drives the head (to look where a task needs), so a
    # policy trained with this learns to keep its balance with the head anywhere. 0: the head's
    # targets are the policy's own actions (the released walk and stand).
    head_fraction: float = 0.0
    # Hand joints (fingers), the same way: the high level opens and closes the hands to grasp,
    # and a policy observes its finger joints with the rest of its body, so one trained with the
    # fingers where its own actions put them meets finger positions under a task that it never
    # saw (kneel_pick opens the hands from its first step).
    hand_fraction: float = 0.0
    upper_residual_scale: float = 0.25  # rad of upper-body target offset per unit action
    height_offset: tuple[float, float] = (0.0, 0.0)  # commanded torso height - reference (m)

    def __post_init__(self):
        for name in ("interval_s", "upper_interval_s", "upper_move_s"):
            value = getattr(self, name)
            if value is not None and not 0 < value[0] <= value[1]:
                raise ConfigError(f"CommandConfig.{name} must satisfy 0 < low <= high")
        for name in ("upper_fraction", "waist_fraction", "head_fraction", "hand_fraction"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ConfigError(f"CommandConfig.{name} must be in [0, 1], got {value}")
        if self.upper_residual_scale < 0:
            raise ConfigError("CommandConfig.upper_residual_scale must be >= 0")


@struct.dataclass
class SkillCarry:
    """The per-episode state of a skill, besides the base env's ``EnvInfo``."""

    command: Command
    t: jax.Array  # () int, control steps since the episode started
    # () reference phase in [0, 1); a non-cyclic reference (the stand postures) runs a negative
    # phase while it retraces ``from_clip`` back to its first frame after the clip changed
    phase: jax.Array
    clip: jax.Array  # () int, reference clip index
    from_clip: jax.Array  # () int, the clip a negative phase retraces
    command_next: jax.Array  # () int, step of the next base-command resample
    upper_from: jax.Array  # (U,) upper-body target the blend starts from
    upper_to: jax.Array  # (U,) upper-body target the blend ends at
    upper_start: jax.Array  # () int, step the blend started
    upper_arrive: jax.Array  # () int, step the blend reaches upper_to (then holds it)
    upper_next: jax.Array  # () int, step a new target is drawn (>= upper_arrive)
    # (D,) targets of the directly driven joints (``DIRECT_PARTS``: hands, head) where the config
    # draws them (``CommandConfig.hand_fraction``, ``head_fraction``; the controller sets them)
    direct: jax.Array
    direct_from: jax.Array  # (D,) the blend's start (on the upper-body schedule)
    direct_to: jax.Array  # (D,) the blend's end
    prev_action: jax.Array  # (A,) the action applied one step before the last one
    # (3,) base (x, y, yaw) where the skill took over: the origin after a reset, where the robot
    # stood when the controller switched to it; the half-kneel keeps its base on its clip's path
    # from there (``KneelEnv.reference_base_xy``)
    origin: jax.Array


@struct.dataclass
class SkillInfo(EnvInfo):
    """``EnvInfo`` plus the skill carry and its copy from the episode's first step."""

    skill: SkillCarry
    first: SkillCarry


def quat_to_mat(quat: Float[Array, "... 4"]) -> Float[Array, "... 3 3"]:
    """Rotation matrix of a unit quaternion (w, x, y, z), MuJoCo's convention."""
    w, x, y, z = (quat[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def heading_mat(quat: Float[Array, "... 4"]) -> Float[Array, "... 3 3"]:
    """The yaw-only rotation of a body frame: the heading frame that tracking errors use."""
    yaw = geo.quat_yaw(quat)
    c, s, zero, one = jnp.cos(yaw), jnp.sin(yaw), jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack(
        [
            jnp.stack([c, -s, zero], -1),
            jnp.stack([s, c, zero], -1),
            jnp.stack([zero, zero, one], -1),
        ],
        axis=-2,
    )


def smoothstep(s: jax.Array) -> jax.Array:
    s = jnp.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class SkillEnv(HumanoidEnv):
    """A ``HumanoidEnv`` that takes a :class:`Command`. Subclasses are the skills."""

    def __init__(
        self, embodiment: Embodiment, env: EnvConfig, command: CommandConfig, mode: int = STAND
    ):
        if not (embodiment.floating_base and embodiment.legged):
            raise ConfigError(
                f"{type(self).__name__} needs a legged, floating-base robot; {embodiment.name} "
                "is not one (pick a legged robot, e.g. compact or g1)"
            )
        super().__init__(embodiment, env)
        self.mode = mode  # the command mode this skill serves
        self.command_config = command
        m = embodiment.mj_model
        self.upper_names = upper_joint_names(embodiment)
        # every other joint (legs, and hands where they are joints): what a reference drives
        self.lower_names = tuple(
            j for j in embodiment.joint_names if j not in set(self.upper_names)
        )
        self._upper_qadr = jnp.asarray(embodiment.qpos_adr(self.upper_names))
        self._upper_dadr = jnp.asarray(embodiment.dof_adr(self.upper_names))
        self._upper_act = jnp.asarray(embodiment.actuator_ids(self.upper_names))
        self._stand_upper = self._default_qpos[self._upper_qadr]
        self._upper_lo = self._ctrl_lo[self._upper_act]
        self._upper_hi = self._ctrl_hi[self._upper_act]
        # per upper-body joint: how far towards its limits a sampled target may go
        waist = np.isin(self.upper_names, embodiment.parts["waist"])
        arm_f, waist_f = command.upper_fraction, command.waist_fraction
        waist_f = arm_f if waist_f is None else waist_f
        self._upper_fraction = jnp.asarray(np.where(waist, waist_f, arm_f), jnp.float32)
        # The hands' and head's joints, which the high level drives: the carry holds targets
        # for all of them (one shape for every skill of a controller); the env's PD targets
        # follow those of the parts its config draws (fraction > 0), the policy's the others.
        fractions = {
            "left_hand": command.hand_fraction,
            "right_hand": command.hand_fraction,
            "head": command.head_fraction,
        }
        parts = [(p, j) for p in DIRECT_PARTS for j in embodiment.parts.get(p, ())]
        self.direct_names = tuple(j for _, j in parts)
        fraction = np.array([fractions[p] for p, _ in parts], np.float32)
        direct_act = np.asarray(embodiment.actuator_ids(self.direct_names), np.int32).reshape(-1)
        direct_qadr = np.asarray(embodiment.qpos_adr(self.direct_names), np.int32).reshape(-1)
        self._stand_direct = self._default_qpos[jnp.asarray(direct_qadr)]
        self._direct_lo, self._direct_hi = self._ctrl_lo[direct_act], self._ctrl_hi[direct_act]
        self._direct_fraction = jnp.asarray(fraction)
        self._driven = np.flatnonzero(fraction > 0)  # indices into the direct joints
        self.driven_names = tuple(self.direct_names[i] for i in self._driven)
        self._driven_act = jnp.asarray(direct_act[self._driven])
        self._driven_lo = self._direct_lo[self._driven]
        self._driven_hi = self._direct_hi[self._driven]
        # Every joint's position and control range, for the joint-limit regulariser.
        self._imu = embodiment.site_id("imu")
        joints = embodiment.joint_names
        self._act_qadr = jnp.asarray(embodiment.qpos_adr(joints))
        act = embodiment.actuator_ids(joints)
        self._act_lo, self._act_hi = self._ctrl_lo[act], self._ctrl_hi[act]
        free = int(np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0])
        self.root_qadr = int(m.jnt_qposadr[free])
        self.root_dadr = int(m.jnt_dofadr[free])
        self.root_body = int(m.jnt_bodyid[free])
        self.stand_height = self._stand_height
        self.feedforward_joints: tuple[str, ...] | None = None  # see _set_feedforward

    # --- commands ------------------------------------------------------------------------------
    @property
    def upper_size(self) -> int:
        return len(self.upper_names)

    def stand_command(self) -> Command:
        return Command(
            mode=jnp.asarray(self.mode, jnp.int32),
            velocity=jnp.zeros(3),
            height=jnp.asarray(self.stand_height, jnp.float32),
            upper=self._stand_upper,
        )

    def _draw_target(self, key: jax.Array, stand, lo, hi, fraction) -> jax.Array:
        """stand + fraction * (U(lo, hi) - stand), or (``upper_hold_prob``) the stand pose."""
        key_u, key_hold = jax.random.split(key)
        anywhere = lo + jax.random.uniform(key_u, stand.shape) * (hi - lo)
        target = stand + fraction * (anywhere - stand)
        hold = jax.random.uniform(key_hold) < self.command_config.upper_hold_prob
        return jnp.where(hold, stand, target)

    def _sample_upper(self, key: jax.Array) -> Float[Array, " U"]:
        return self._draw_target(
            key, self._stand_upper, self._upper_lo, self._upper_hi, self._upper_fraction
        )

    def _sample_direct(self, key: jax.Array) -> Float[Array, " D"]:
        return self._draw_target(
            key, self._stand_direct, self._direct_lo, self._direct_hi, self._direct_fraction
        )

    def _upper_schedule(self, key: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(arrive, next): the steps a blend starting at ``t`` reaches its target and ends. The
        interval draws from ``key`` itself, so without ``upper_move_s`` the schedule is the one
        the released skills were trained and evaluated with."""
        interval = self._steps(key, self.command_config.upper_interval_s)
        move_s = self.command_config.upper_move_s
        if move_s is None:
            return t + interval, t + interval
        move = jnp.minimum(self._steps(jax.random.fold_in(key, 1), move_s), interval)
        return t + move, t + interval

    def _steps(self, key: jax.Array, interval_s: tuple[float, float]) -> jax.Array:
        lo, hi = interval_s
        return jnp.maximum((jax.random.uniform(key, (), minval=lo, maxval=hi) / self.dt), 1).astype(
            jnp.int32
        )

    def _sample_command(self, key: jax.Array, carry: SkillCarry) -> Command:
        """A new base command (hook; the base keeps the current one)."""
        return carry.command

    def _clip_for(self, command: Command, clip: jax.Array) -> jax.Array:
        """The reference clip a command selects (hook; the base keeps the current one)."""
        return clip

    def _initial_carry(self, key: jax.Array) -> SkillCarry:
        key_cmd, key_next, key_upper, key_unext = jax.random.split(key, 4)
        zero_i = jnp.zeros((), jnp.int32)
        upper_arrive, upper_next = self._upper_schedule(key_unext, zero_i)
        blank = SkillCarry(
            command=self.stand_command(),
            t=zero_i,
            phase=jnp.zeros(()),
            clip=zero_i,
            from_clip=zero_i,
            command_next=self._steps(key_next, self.command_config.interval_s),
            upper_from=self._stand_upper,
            upper_to=self._sample_upper(key_upper),
            upper_start=zero_i,
            upper_arrive=upper_arrive,
            upper_next=upper_next,
            direct=self._stand_direct,
            direct_from=self._stand_direct,
            # its own stream: the other draws stay those the released skills were trained with
            direct_to=self._sample_direct(jax.random.fold_in(key_upper, 1)),
            prev_action=jnp.zeros(self.action_size),
            origin=jnp.zeros(3),  # every reset puts the base at the origin, facing +x
        )
        command = self._sample_command(key_cmd, blank)
        return self.follow_command(blank.replace(command=command), fresh=True)

    def follow_command(self, carry: SkillCarry, fresh: bool | jax.Array = False) -> SkillCarry:
        """The carry with the reference clip its command selects. ``fresh``: the skill starts
        on this carry (a reset, or the controller switching to it), so nothing is retraced."""
        clip = self._clip_for(carry.command, carry.clip)
        from_clip = jnp.where(fresh, clip, carry.from_clip)
        return carry.replace(clip=clip, from_clip=from_clip)

    def base_pose(self, data) -> Float[Array, " 3"]:
        """The base's (x, y, yaw) in ``data``: what ``SkillCarry.origin`` holds."""
        root = data.qpos[self.root_qadr : self.root_qadr + 7]
        return jnp.concatenate([root[:2], geo.quat_yaw(root[3:])[None]])

    def reference_heading(self, carry: SkillCarry) -> Float[Array, ""]:
        """Which way the base should face (world yaw): the heading the skill started or took
        over with (``carry.origin``); a skill whose clip turns adds the clip's turn."""
        return carry.origin[2]

    def heading_offset(self, data, carry: SkillCarry) -> Float[Array, ""]:
        """:meth:`reference_heading` from the base's heading, wrapped to [-pi, pi) (rad)."""
        return geo.wrap_angle(self.reference_heading(carry) - self.base_pose(data)[2])

    def advance(self, carry: SkillCarry, key: jax.Array, sample: bool = True) -> SkillCarry:
        """One control step of the carry: time, phase, and (if ``sample``) the command schedule.

        With ``sample=False`` the command is left as given (the controller sets it from outside);
        the reference clip always follows the command.
        """
        t = carry.t + 1
        carry = carry.replace(t=t, phase=self._advance_phase(carry))
        if not sample:
            return self.follow_command(carry)
        key_cmd, key_next, key_upper, key_unext = jax.random.split(key, 4)
        new_command = self._sample_command(key_cmd, carry)
        resample = t >= carry.command_next
        command = jax.tree.map(lambda a, b: jnp.where(resample, a, b), new_command, carry.command)
        carry = self.follow_command(carry.replace(command=command))
        command_next = jnp.where(
            resample, t + self._steps(key_next, self.command_config.interval_s), carry.command_next
        )
        # Upper-body targets: when a blend ends, the next one starts from where it ended.
        renew = t >= carry.upper_next
        upper_from = jnp.where(renew, carry.upper_to, carry.upper_from)
        upper_to = jnp.where(renew, self._sample_upper(key_upper), carry.upper_to)
        upper_start = jnp.where(renew, t, carry.upper_start)
        arrive, next_ = self._upper_schedule(key_unext, t)
        upper_arrive = jnp.where(renew, arrive, carry.upper_arrive)
        upper_next = jnp.where(renew, next_, carry.upper_next)
        s = smoothstep((t - upper_start) / jnp.maximum(upper_arrive - upper_start, 1))
        upper = upper_from + s * (upper_to - upper_from)  # (U,)
        direct_from = jnp.where(renew, carry.direct_to, carry.direct_from)
        direct_to = jnp.where(
            renew, self._sample_direct(jax.random.fold_in(key_upper, 1)), carry.direct_to
        )
        return carry.replace(
            command=command.replace(upper=upper),
            command_next=command_next,
            upper_from=upper_from,
            upper_to=upper_to,
            upper_start=upper_start,
            upper_arrive=upper_arrive,
            upper_next=upper_next,
            direct=direct_from + s * (direct_to - direct_from),
            direct_from=direct_from,
            direct_to=direct_to,
        )

    def _advance_phase(self, carry: SkillCarry) -> jax.Array:
        return carry.phase

    def command_obs(self, command: Command) -> Float[Array, " C"]:
        """Mode one-hot (M), velocity (3), height - stand height (1), upper targets - stand (U)."""
        return jnp.concatenate(
            [
                jax.nn.one_hot(command.mode, len(MODES)),
                command.velocity,
                (command.height - self.stand_height)[None],
                command.upper - self._stand_upper,
            ]
        )

    @property
    def command_obs_size(self) -> int:
        return len(MODES) + 3 + 1 + self.upper_size

    # --- actions -------------------------------------------------------------------------------
    def _set_feedforward(self, joints: tuple[str, ...]) -> None:
        """Make the actions of ``joints`` residuals around :meth:`feedforward` (skills call this
        in ``__init__``; without it those actions stay offsets from the stand pose)."""
        self.feedforward_joints = tuple(joints)
        self._fed_act = jnp.asarray(self.embodiment.actuator_ids(joints))
        self._fed_lo = self._ctrl_lo[self._fed_act]
        self._fed_hi = self._ctrl_hi[self._fed_act]

    def feedforward(self, carry: SkillCarry) -> Float[Array, " J"]:
        """Targets of ``feedforward_joints`` at the next control step, which their actions are
        residuals around (hook for the skills that call :meth:`_set_feedforward`)."""
        raise NotImplementedError(f"{type(self).__name__} has no feed-forward")

    def compose_action(self, action: Float[Array, " A"], carry: SkillCarry) -> Float[Array, " A"]:
        """Policy action -> env action: upper-body entries become normalised absolute targets, and
        so do the fed joints' (the feed-forward plus ``action_scale`` times the action) and those
        of the hands and head the env drives (``CommandConfig.hand_fraction``, ``head_fraction``:
        the carry's targets)."""
        action = jnp.clip(action, -1.0, 1.0)
        target = (
            carry.command.upper + self.command_config.upper_residual_scale * action[self._upper_act]
        )
        action = action.at[self._upper_act].set(to_unit(target, self._upper_lo, self._upper_hi))
        if self.feedforward_joints is not None:
            target = self.feedforward(carry) + self.config.action_scale * action[self._fed_act]
            action = action.at[self._fed_act].set(to_unit(target, self._fed_lo, self._fed_hi))
        if self.driven_names:
            driven = to_unit(carry.direct[self._driven], self._driven_lo, self._driven_hi)
            action = action.at[self._driven_act].set(driven)
        return action

    def _ctrl(self, action: Float[Array, " A"]) -> Float[Array, " nu"]:
        """The entries :meth:`compose_action` made absolute map back over their control ranges,
        in the same order (a later group overrides an earlier one where they share actuators)."""
        ctrl = super()._ctrl(action)
        groups = [(self._upper_act, self._upper_lo, self._upper_hi)]
        if self.feedforward_joints is not None:
            groups.append((self._fed_act, self._fed_lo, self._fed_hi))
        if self.driven_names:
            groups.append((self._driven_act, self._driven_lo, self._driven_hi))
        for act, lo, hi in groups:
            ctrl = ctrl.at[act].set(from_unit(action[act], lo, hi))
        return ctrl

    # --- brax Env interface --------------------------------------------------------------------
    def _initial_state(self, key: jax.Array, carry: SkillCarry) -> tuple[jax.Array, jax.Array]:
        """(qpos, qvel) to start from (hook): the stand pose with joint noise."""
        noise = jax.random.uniform(key, self._noise_adr.shape, minval=-1.0, maxval=1.0)
        qpos = self._default_qpos.at[self._noise_adr].add(noise * self.config.reset_noise)
        return qpos, jnp.zeros(self.embodiment.mj_model.nv)

    def _post_step(self, state: State) -> State:
        """Hook after each step (after the auto-reset restore of the carry)."""
        return state

    @with_env_precision
    def reset(self, rng: jax.Array) -> State:
        key_carry, key_state, key_latency, key_push, key_next = jax.random.split(rng, 5)
        del rng
        carry = self._initial_carry(key_carry)
        qpos, qvel = self._initial_state(key_state, carry)
        data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=qvel, ctrl=self._default_ctrl)
        data = mjx.forward(self.sys, data)
        info = SkillInfo(
            **self._initial_env_fields(key_latency, key_push, key_next),
            skill=carry,
            first=carry,
        )
        state = State(
            pipeline_state=data,
            obs=self._observation(data, info),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics=self._initial_metrics(data, info),
            info={"env": info},
        )
        return self._post_step(state)

    @with_env_precision
    def step(self, state: State, action: jax.Array) -> State:
        info: SkillInfo = state.info["env"]
        applied = self.compose_action(action, info.skill)
        key_skill, key_env = jax.random.split(info.rng)
        skill = self.advance(info.skill, key_skill).replace(prev_action=info.last_action)
        info = info.replace(rng=key_env, skill=skill)
        state = super().step(state.replace(info={**state.info, "env": info}), applied)
        info = state.info["env"]
        done = state.done > 0
        # brax's auto-reset restores the first physics state; restore the matching carry.
        skill = jax.tree.map(lambda a, b: jnp.where(done, a, b), info.first, info.skill)
        return self._post_step(state.replace(info={**state.info, "env": info.replace(skill=skill)}))


__all__ = [
    "DIRECT_PARTS",
    "KNEEL",
    "MODES",
    "STAND",
    "UPPER_PARTS",
    "WALK",
    "Command",
    "CommandConfig",
    "SkillCarry",
    "SkillEnv",
    "SkillInfo",
    "make_command",
    "from_unit",
    "mode_index",
    "to_unit",
    "upper_joint_names",
]
