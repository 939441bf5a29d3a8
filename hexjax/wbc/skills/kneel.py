"""The half-kneel skill, trained with adversarial motion priors (AMP) instead of frame tracking.

The policy is not told *how* to move frame by frame. A discriminator, trained on state
transitions ``(s, s')`` of the kneel clip(s), scores how much the robot's own transitions look
like the clip; that style reward is mixed with a task reward for reaching and holding the
commanded posture (:class:`hexjax.wbc.amp_train.AMPConfig` holds the mix):

* command mode ``kneel``: the legs' joint angles and the torso height of the clip's lowest frame;
* command mode ``stand``: the stand keyframe, so when the command flips back the robot gets up.

The posture command flips every few seconds during training. Episodes start standing or, for
part of them, at a random frame of a kneel clip with its velocities (reference-state
initialisation), so the policy sees the whole motion early.

The half-kneel bends the knee 1.6 rad and the hip 1.4 rad from the stand, beyond what actions
scaled about the stand pose reach (``action_scale`` 0.5 rad). With ``posture_feedforward`` (the
default) the leg actions are residuals around the clip instead, as the tracking skills' are
around their reference: a posture phase runs down the clip's frames (one per control step) while
kneeling is commanded and back up them otherwise, the PD targets are that frame plus
``action_scale`` times the action, and the policy observes the frame's gap to its joints
(``reference_gap``, as the stand does, so a kneel started from the stand keeps what its stand
learnt of that input). The style and task rewards still decide how the robot moves; the
feed-forward only makes the posture reachable. With ``observe_position`` (the default) it also
observes where the clip's base path wants its base (``base_offset``), so that the reward's
``position`` term scores a place the policy can see, and with ``observe_heading`` how far it has
turned from the way the clip faces (``heading_offset``), which the ``heading`` term scores.

AMP features of one state (``F = 10 + 2 L + 3 C`` values, ``L`` leg joints, ``C = 2`` feet):
root height (1), gravity in the root frame (3), root linear and angular velocity in the root frame
(3 + 3), leg joint positions and velocities (2 L), foot positions in the root frame (3 C). Arms,
waist and hands are left out: they follow the upper-body command, not the clip, and a style
reward on them would fight that command.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from jaxtyping import Array, Float
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.sim.env import EnvConfig, PushConfig
from hexjax.sim.tasks import geometry as geo
from hexjax.wbc import rewards
from hexjax.wbc.skills.command import (
    KNEEL,
    STAND,
    Command,
    CommandConfig,
    SkillCarry,
    SkillEnv,
    SkillInfo,
    quat_to_mat,
)

FEET: tuple[str, ...] = ("left_foot", "right_foot")
LEG_PARTS: tuple[str, ...] = ("left_leg", "right_leg")
KNEEL_TERMS: tuple[str, ...] = (
    "pose",
    "height",
    "upper_body",
    "position",
    "heading",
    "action_rate",
    "torque",
    "joint_limit",
    "orientation",
)
# The posture terms are rewards in (0, 1] summing to 1, and the base holding its place (the
# clip's base path from the episode's start: a task kneels at a table) and its heading 0.2 more
# each; the regularisers are small: the per-step reward stays positive, so falling never pays.
# (A squared height cost, -10 (h - h*)^2, made it -0.45 per step at the start of every kneel;
# 16 M steps of AMP from the stand then learned to fall forward within a second of the kneel
# command, in every episode.)
# The pose kernel is wider than the tracking skills' (0.5 against 2 per rad^2): kneeling from the
# stand starts 6-7 rad^2 off.
KNEEL_REWARD = rewards.RewardConfig(
    pose=0.5,
    velocity=0.0,
    end_effector=0.0,
    com=0.0,
    upper_body=0.2,
    height=0.3,
    position=0.2,
    heading=0.2,
    action_rate=-0.01,
    torque=-1e-5,
    joint_limit=-1.0,
    orientation=-1.0,
    pose_scale=0.5,
)


@dataclass(frozen=True)
class KneelConfig:
    # Kneeling lowers the torso: the fall threshold sits below the kneel height.
    env: EnvConfig = EnvConfig(
        max_latency_steps=1,
        fall_height_fraction=0.35,
        push=PushConfig(enabled=True, max_speed=0.3),
    )
    command: CommandConfig = CommandConfig(interval_s=(3.0, 6.0))
    reward: rewards.RewardConfig = KNEEL_REWARD
    clip_start_prob: float = 0.5  # episodes starting at a random frame of a kneel clip
    # Leg (and every other non-upper-body joint's) actions are residuals around the clip frame the
    # posture command has reached (on the way down while kneeling is commanded, back up
    # otherwise), as the tracking skills' are around theirs. Off: offsets from the stand pose,
    # which at action_scale 0.5 rad cannot reach the half-kneel (knee +1.6, hip -1.4 rad).
    posture_feedforward: bool = True
    success_height_tol: float = 0.05  # torso height (m) within this of the target: posture reached
    # The policy observes where the clip's base path wants its base, from where the base is, in
    # its heading frame (``base_offset``, 2 values). Without it the ``position`` reward is all the
    # policy has of its place: it cannot see a drift, so it can only learn to drift less on
    # average, not to step back where it belongs. In a task this is odometry since the kneel
    # began (``SkillCarry.origin``). Runs of sidecar format 4 and older predate it (off).
    observe_position: bool = True
    # Early termination on the place (as DeepMimic's on the pose): a training episode ends once
    # the base is this far (m) from the clip's base path, so drifting off costs the rest of the
    # episode's reward, not only the ``position`` term's share. None: never (the evaluation never
    # ends on it either way).
    max_position_error: float | None = None
    # The policy observes how far (rad) its heading is from the clip's (``heading_offset``, 1
    # value): neither the AMP features (root frame) nor the posture terms see a turn about the
    # vertical, and under ``kneel_pick`` the 70 M release turned 95 deg while it knelt, its hands
    # away from the table. The ``heading`` reward term holds it; runs of sidecar format 5 and
    # older predate it (off).
    observe_heading: bool = True
    # Early termination on the heading, as on the place (rad); None: never.
    max_heading_error: float | None = None

    def __post_init__(self):
        if not 0.0 <= self.clip_start_prob <= 1.0:
            raise ConfigError("KneelConfig.clip_start_prob must be in [0, 1]")
        for name, unit in (("max_position_error", "m"), ("max_heading_error", "rad")):
            limit = getattr(self, name)
            if limit is not None and limit <= 0:
                raise ConfigError(
                    f"KneelConfig.{name} must be > 0 {unit} (or None: never), got {limit}"
                )


def _resample(clip, emb: Embodiment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, qvel, feet positions) of a clip at the control period (every ``stride``-th frame)."""
    ctrl_dt = emb.ctrl_dt
    stride = ctrl_dt / float(clip.dt)
    if abs(stride - round(stride)) > 1e-6 or round(stride) < 1:
        raise ConfigError(
            f"clip dt {clip.dt} s must divide the control period {ctrl_dt} s; regenerate the "
            "motions with dt = ctrl_dt / n"
        )
    names = list(clip.site_names)
    missing = [emb.sites[f] for f in FEET if emb.sites[f] not in names]
    if missing:
        raise ConfigError(f"kneel clip {clip.name!r} lacks sites {missing}; it has {names}")
    feet = np.asarray(clip.site_pos)[:, [names.index(emb.sites[f]) for f in FEET]]
    s = int(round(stride))
    return np.asarray(clip.qpos)[::s], np.asarray(clip.qvel)[::s], feet[::s]


class KneelEnv(SkillEnv):
    """Half-kneel and stand back up on command; emits ``info["amp_features"]`` for AMP."""

    def __init__(
        self, embodiment: Embodiment, clips: Sequence, config: KneelConfig = KneelConfig()
    ):
        super().__init__(embodiment, config.env, config.command, KNEEL)
        if not clips:
            raise ConfigError("KneelEnv needs at least one kneel clip")
        self.kneel = config
        m = embodiment.mj_model
        legs = tuple(j for part in LEG_PARTS for j in embodiment.parts[part])
        self._leg_qadr = jnp.asarray(embodiment.qpos_adr(legs))
        self._leg_dadr = jnp.asarray(embodiment.dof_adr(legs))
        self._feet = jnp.asarray([embodiment.site_id(s) for s in FEET])

        frames = [_resample(c, embodiment) for c in clips]
        self.clips = frames
        self.clip_names = tuple(str(c.name) for c in clips)  # in clip-index order
        lengths = [f[0].shape[0] for f in frames]
        pad = max(lengths)
        self._clip_qpos = jnp.asarray(
            np.stack([np.pad(q, ((0, pad - len(q)), (0, 0)), mode="edge") for q, _, _ in frames])
        )  # (K, T, nq)
        self._clip_qvel = jnp.asarray(
            np.stack([np.pad(v, ((0, pad - len(v)), (0, 0)), mode="edge") for _, v, _ in frames])
        )  # (K, T, nv)
        # Each clip's lowest frame (torso height) is a kneel target (leg joints, torso height): a
        # clip may kneel down and stand back up. An episode kneels towards the clip it drew.
        data, heights, legs, lowest_frames = mujoco.MjData(m), [], [], []
        torso = embodiment.site_id("torso")
        for qpos, _, _ in frames:
            frame_heights = []
            for q in qpos:
                data.qpos[:] = q
                mujoco.mj_kinematics(m, data)
                frame_heights.append(float(data.site_xpos[torso, 2]))
            lowest = int(np.argmin(frame_heights))
            if lowest == 0:
                raise ConfigError(f"kneel clip {clips[len(heights)].name!r} never goes down")
            lowest_frames.append(lowest)
            heights.append(frame_heights[lowest])
            legs.append(qpos[lowest][np.asarray(self._leg_qadr)])
        self._kneel_heights = jnp.asarray(heights)  # (K,)
        self._kneel_legs = jnp.asarray(np.stack(legs))  # (K, L)
        # The posture phase runs from the clip's first frame (0) to its lowest (1) in real time.
        self._lowest = jnp.asarray(lowest_frames)  # (K,)
        if config.posture_feedforward:
            self._set_feedforward(self.lower_names)  # the stand's tracked joints, in its order
            self._fed_qadr = jnp.asarray(embodiment.qpos_adr(self.lower_names))
        self._stand_legs = self._default_qpos[self._leg_qadr]
        self.kneel_height = min(heights)
        if self.kneel_height < config.env.fall_height_fraction * self.stand_height + 0.05:
            raise ConfigError(
                f"the kneel torso height {self.kneel_height:.2f} m is within 5 cm of the fall "
                f"threshold ({config.env.fall_height_fraction} x {self.stand_height:.2f} m); "
                "lower KneelConfig.env.fall_height_fraction"
            )

    # --- posture command -----------------------------------------------------------------------
    def _posture(self, mode: jax.Array, clip: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(leg joint targets, torso height target) of a posture command."""
        kneeling = mode == KNEEL
        return (
            jnp.where(kneeling, self._kneel_legs[clip], self._stand_legs),
            jnp.where(kneeling, self._kneel_heights[clip], self.stand_height),
        )

    def posture_command(self, command: Command, kneel: jax.Array, clip=0) -> Command:
        """``command`` turned into the posture command kneel (towards ``clip``) or stand."""
        mode = jnp.where(kneel, KNEEL, STAND).astype(jnp.int32)
        height = self._posture(mode, jnp.asarray(clip))[1]
        return command.replace(mode=mode, height=height, velocity=jnp.zeros(3))

    def reference_base_xy(self, carry: SkillCarry) -> Float[Array, " 2"]:
        """Where the base should be (world frame): the clip's base path from its first frame to
        the posture phase's, laid from where the skill took over (``carry.origin``: the origin
        facing +x after a reset, as in training)."""
        xy = self._clip_qpos[carry.clip, :, self.root_qadr : self.root_qadr + 2]  # (T, 2)
        path = xy[self._frame(carry, carry.phase)] - xy[0]
        return carry.origin[:2] + geo.from_heading(carry.origin[2], path)

    def base_offset(self, data, carry: SkillCarry) -> Float[Array, " 2"]:
        """:meth:`reference_base_xy` from the base, in the base's heading frame (m)."""
        base = self.base_pose(data)
        return geo.to_heading(base[2], self.reference_base_xy(carry) - base[:2])

    def reference_heading(self, carry: SkillCarry) -> Float[Array, ""]:
        """Which way the base should face (world yaw): the clip's turn from its first frame to
        the posture phase's, from where the skill took over (``carry.origin``)."""
        quat = self._clip_qpos[carry.clip, :, self.root_qadr + 3 : self.root_qadr + 7]  # (T, 4)
        turn = geo.quat_yaw(quat[self._frame(carry, carry.phase)]) - geo.quat_yaw(quat[0])
        return carry.origin[2] + turn

    def _frame(self, carry: SkillCarry, phase: jax.Array) -> jax.Array:
        """The clip frame of a posture phase (0: the first frame, 1: the lowest)."""
        return jnp.round(phase * self._lowest[carry.clip]).astype(jnp.int32)

    def _advance_phase(self, carry: SkillCarry) -> jax.Array:
        """Down the clip while kneeling is commanded, back up it otherwise, one frame a step."""
        step = jnp.where(carry.command.mode == KNEEL, 1.0, -1.0) / self._lowest[carry.clip]
        return jnp.clip(carry.phase + step, 0.0, 1.0)

    def follow_command(self, carry: SkillCarry, fresh: bool | jax.Array = False) -> SkillCarry:
        """A fresh start (a reset, the controller switching here from a standing skill) is at the
        clip's first frame, and takes a clip of this skill's (the carry may hold another's)."""
        carry = super().follow_command(carry, fresh)
        clip = jnp.where(fresh, jnp.clip(carry.clip, 0, self._lowest.shape[0] - 1), carry.clip)
        phase = jnp.where(fresh, 0.0, carry.phase)
        return carry.replace(clip=clip, from_clip=clip, phase=phase)

    def feedforward(self, carry: SkillCarry) -> Float[Array, " J"]:
        """The clip's frame at the next control step's posture phase, at the fed joints."""
        frame = self._frame(carry, self._advance_phase(carry))
        return self._clip_qpos[carry.clip, frame][self._fed_qadr]

    def _sample_command(self, key: jax.Array, carry: SkillCarry) -> Command:
        """The posture flips at every resample: kneel, then stand back up, then kneel ..."""
        return self.posture_command(carry.command, carry.command.mode != KNEEL, carry.clip)

    def _initial_carry(self, key: jax.Array) -> SkillCarry:
        """A random clip and posture command; with ``clip_start_prob`` a random posture phase
        (the episode starts at that frame of the clip), else phase 0 (standing)."""
        key_carry, key_mode, key_clip, key_phase, key_start = jax.random.split(key, 5)
        carry = super()._initial_carry(key_carry)
        clip = jax.random.randint(key_clip, (), 0, self._clip_qpos.shape[0])
        command = self.posture_command(carry.command, jax.random.bernoulli(key_mode), clip)
        from_clip = jax.random.uniform(key_start) < self.kneel.clip_start_prob
        phase = jnp.where(from_clip, jax.random.uniform(key_phase, ()), 0.0)
        return carry.replace(command=command, clip=clip, from_clip=clip, phase=phase)

    def _initial_state(self, key: jax.Array, carry: SkillCarry) -> tuple[jax.Array, jax.Array]:
        """The clip's frame at the carry's posture phase (the way down: the way up passes the
        same poses), its base on the clip's path laid from the origin (where the position and
        heading terms want it), or at phase 0 the stand pose with joint noise."""
        k = self._frame(carry, carry.phase)
        base = self.reference_base_xy(carry)  # the origin is (0, 0), facing +x, at a reset
        qpos = self._clip_qpos[carry.clip, k].at[self.root_qadr : self.root_qadr + 2].set(base)
        qpos = qpos.at[self._upper_qadr].set(carry.command.upper)
        qvel = self._clip_qvel[carry.clip, k].at[self._upper_dadr].set(0.0)
        stand_qpos, stand_qvel = super()._initial_state(key, carry)
        from_clip = carry.phase > 0
        return jnp.where(from_clip, qpos, stand_qpos), jnp.where(from_clip, qvel, stand_qvel)

    def posture_error(self, data, carry: SkillCarry) -> dict[str, jax.Array]:
        """Leg pose error (sum of squares, rad^2) and torso height error (m) to the command, the
        base's distance (m) from where the clip puts it (:meth:`reference_base_xy`) and its turn
        (rad) from the way the clip faces (:meth:`reference_heading`)."""
        legs, height = self._posture(carry.command.mode, carry.clip)
        xy = data.qpos[self.root_qadr : self.root_qadr + 2]
        return {
            "pose": jnp.sum(jnp.square(data.qpos[self._leg_qadr] - legs)),
            "height": jnp.abs(self.torso_height(data) - height),
            "position": jnp.linalg.norm(xy - self.reference_base_xy(carry)),
            "heading": jnp.abs(self.heading_offset(data, carry)),
        }

    # --- AMP features --------------------------------------------------------------------------
    def features(
        self,
        qpos: Float[Array, "... nq"],
        qvel: Float[Array, "... nv"],
        feet: Float[Array, "... C 3"],
    ) -> Float[Array, "... F"]:
        """AMP features of states given as arrays (sim data or clip frames alike)."""
        root = qpos[..., self.root_qadr : self.root_qadr + 3]
        rot = quat_to_mat(qpos[..., self.root_qadr + 3 : self.root_qadr + 7])  # (..., 3, 3)
        rot_t = jnp.swapaxes(rot, -1, -2)
        gravity = -rot[..., 2, :]  # world -z in the root frame
        lin = jnp.einsum("...ij,...j->...i", rot_t, qvel[..., self.root_dadr : self.root_dadr + 3])
        ang = qvel[..., self.root_dadr + 3 : self.root_dadr + 6]  # already in the root frame
        feet_local = jnp.einsum("...ij,...nj->...ni", rot_t, feet - root[..., None, :])
        return jnp.concatenate(
            [
                root[..., 2:3],
                gravity,
                lin,
                ang,
                qpos[..., self._leg_qadr],
                qvel[..., self._leg_dadr],
                feet_local.reshape(*feet_local.shape[:-2], -1),
            ],
            axis=-1,
        )

    @property
    def feature_size(self) -> int:
        return 10 + 2 * int(self._leg_qadr.size) + 3 * len(FEET)

    def data_features(self, data) -> Float[Array, " F"]:
        return self.features(data.qpos, data.qvel, data.site_xpos[self._feet])

    def expert_pairs(self, hold_pairs: int = 16) -> np.ndarray:
        """(N, 2F) expert ``[s, s']`` pairs: each clip forwards (kneel down), backwards (stand up,
        velocities negated), and ``hold_pairs`` still pairs at its first and last frame."""
        rows = []
        for qpos, qvel, feet in self.clips:
            forward = np.asarray(self.features(qpos, qvel, feet))  # (T, F)
            backward = np.asarray(self.features(qpos, -qvel, feet))  # (T, F)
            still = np.asarray(self.features(qpos[[0, -1]], 0.0 * qvel[[0, -1]], feet[[0, -1]]))
            rows.append(np.concatenate([forward[:-1], forward[1:]], axis=-1))
            rows.append(np.concatenate([backward[1:], backward[:-1]], axis=-1))
            rows.append(np.repeat(np.concatenate([still, still], axis=-1), hold_pairs, axis=0))
        return np.concatenate(rows).astype(np.float32)

    # --- HumanoidEnv hooks ---------------------------------------------------------------------
    def _post_step(self, state: State) -> State:
        features = self.data_features(state.pipeline_state)
        return state.replace(info={**state.info, "amp_features": features})

    def _reward_names(self) -> tuple[str, ...]:
        return KNEEL_TERMS

    def _reward_terms(
        self, prev: mjx.Data, data: mjx.Data, action: jax.Array, info: SkillInfo
    ) -> dict[str, jax.Array]:
        cfg, carry = self.kneel.reward, info.skill
        legs, height = self._posture(carry.command.mode, carry.clip)
        gravity = -data.site_xmat[self._imu].reshape(3, 3)[2, :]
        terms = {
            "pose": rewards.pose_reward(data.qpos[self._leg_qadr], legs, cfg.pose_scale),
            "height": rewards.height_reward(self.torso_height(data), height, cfg.height_sigma),
            "upper_body": rewards.upper_body_reward(
                data.qpos[self._upper_qadr], carry.command.upper, cfg.upper_body_sigma
            ),
            "position": rewards.position_reward(
                data.qpos[self.root_qadr : self.root_qadr + 2],
                self.reference_base_xy(carry),
                cfg.position_sigma,
            ),
            "heading": rewards.heading_reward(
                self.base_pose(data)[2], self.reference_heading(carry), cfg.heading_sigma
            ),
            "action_rate": rewards.action_rate_cost(action, carry.prev_action),
            "torque": rewards.torque_cost(data.actuator_force),
            "joint_limit": rewards.joint_limit_cost(
                data.qpos[self._act_qadr], self._act_lo, self._act_hi, cfg.joint_limit_soft_fraction
            ),
            "orientation": rewards.orientation_cost(gravity),
        }
        _, metrics = rewards.combine_rewards(terms, cfg)
        return {name: metrics[f"reward/{name}"] for name in KNEEL_TERMS}

    def _limits(self, data: mjx.Data, info: SkillInfo) -> dict[str, jax.Array]:
        limits = {
            "position": self.kneel.max_position_error,
            "heading": self.kneel.max_heading_error,
        }
        limits = {name: limit for name, limit in limits.items() if limit is not None}
        if not limits:
            return {}
        error = self.posture_error(data, info.skill)
        return {name: error[name] > limit for name, limit in limits.items()}

    def _extra_obs_blocks(self) -> tuple[tuple[str, int], ...]:
        blocks = (("command", self.command_obs_size),)
        if self.feedforward_joints is not None:  # named as the tracking skills' (warm starts)
            blocks += (("reference_gap", len(self.feedforward_joints)),)
        if self.kneel.observe_position:
            blocks += (("base_offset", 2),)
        if self.kneel.observe_heading:
            blocks += (("heading_offset", 1),)
        return blocks

    def _extra_obs(self, data: mjx.Data, info: SkillInfo) -> jax.Array:
        parts = [self.command_obs(info.skill.command)]
        if self.feedforward_joints is not None:
            parts.append(self.feedforward(info.skill) - data.qpos[self._fed_qadr])
        if self.kneel.observe_position:
            parts.append(self.base_offset(data, info.skill))
        if self.kneel.observe_heading:
            parts.append(self.heading_offset(data, info.skill)[None])
        return jnp.concatenate(parts)


__all__ = ["FEET", "KNEEL_REWARD", "KNEEL_TERMS", "KneelConfig", "KneelEnv"]
