"""DeepMimic-style tracking skills: stand and walk follow a reference from a motion library.

The policy sees the reference phase (``sin``/``cos``) and the command; the reward compares the
robot with the reference clip the command selects (the library's nearest grid point) at the
current phase:

* DeepMimic terms (paper weights and kernel scales, :class:`hexjax.wbc.rewards.RewardConfig`):
  joint positions and velocities, foot positions and the centre of mass. As in DeepMimic, the
  pose term counts the root's orientation too: its tilt (gravity in the root frame, the squared
  chord between the robot's and the reference's, about the squared angle) is added to the joint
  errors, so leaning away from the reference costs what bending a joint as far does. Foot
  positions are relative to the root in its heading frame, so a walking robot that drifts sideways
  from the reference is judged on its posture, and the clip's own position in the world does not
  matter. The centre of mass is taken relative to the midpoint of the feet, in the same frame: its
  offset from the support is what balance depends on (relative to the root it barely moves, and
  the term would reward nothing).
* Command velocity tracking (``vx, vy, yaw_rate`` in the heading frame): the reference only exists
  at the library's grid points, and this term makes the policy move at commanded speeds between
  them.
* Upper-body tracking of the commanded arm and waist targets. These joints follow the command,
  not the reference, so the pose, velocity and end-effector terms leave them (and the hands, which
  they carry) out.
* Regularisers that make the policy deployable: action rate, torque, joint limits, foot slip,
  orientation (weights in the config).
* A stand may also be scored on holding the heading it started or took over with (the
  ``heading`` weight, 0 by default, with ``observe_heading``): feet relative to the root are
  cheapest to put back by turning the root, so a stand left with one foot ahead twists instead of
  stepping unless the turn costs something.

Episodes start from a random phase of the reference with its velocities (reference-state
initialisation) and end early on a fall or when the tracking error grows past a bound. A stand may
also start some episodes where a kneel hands over to it (``rise_start_prob``): from a frame of a
kneel clip's rise whose torso is within ``rise_window`` of standing height (the
``WholeBodyController`` hands a kneel over to the stand there), one foot still ahead of the
other, with the stand's reference at its first frame as the controller starts it.

Besides the phase, the policy observes the reference it is scored against
(``observe_reference``): the gap from its tracked joints to the reference's next frame, and the
command of the clip the command selected. Commands between the library's grid points switch
clips at the midpoints, which the policy could otherwise only learn from the reward.

Actions of the tracked joints are, by default, residuals around the reference pose
(``reference_feedforward``): the PD target is the clip's next frame plus ``action_scale`` times the
action, so an untrained policy already follows the gait (PD tracking of the reference alone keeps
the built-in robot up for about a second) and learning only has to add balance. With the switch
off they are offsets from the stand pose, as in the base env. The composed action carries
normalised absolute targets (as the commanded upper body does), so the latency queue, the
controller and the C MuJoCo evaluation apply it unchanged.

Shape letters: ``K`` clips, ``T`` frames, ``E`` tracked end effectors (feet), ``J`` tracked joints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.sim.env import EnvConfig, PushConfig
from hexjax.wbc import rewards
from hexjax.wbc.skills.command import (
    WALK,
    Command,
    CommandConfig,
    SkillCarry,
    SkillEnv,
    SkillInfo,
    heading_mat,
    quat_to_mat,
)

TRACKED_SITES: tuple[str, ...] = ("left_foot", "right_foot")
# every term, in the rewards module order, but the half-kneel's in-place position (the heading
# term holds a stand's heading; its weight is 0 unless set)
TRACKING_TERMS: tuple[str, ...] = tuple(n for n in rewards.TERM_NAMES if n != "position")

# The paper's DeepMimic weights and scales (RewardConfig's defaults), plus command tracking and
# the regularisers a deployable policy needs.
TRACKING_REWARD = rewards.RewardConfig(
    command_velocity=0.5,
    upper_body=0.2,
    action_rate=-0.01,
    torque=-1e-5,
    joint_limit=-1.0,
    feet_slip=-0.1,
    orientation=-1.0,
    base_height=0.0,
)


@dataclass(frozen=True)
class TrackingConfig:
    # The humanoid env: actions delayed by 0 or 1 control steps, random pushes on.
    env: EnvConfig = EnvConfig(
        max_latency_steps=1,
        push=PushConfig(enabled=True),
    )
    command: CommandConfig = CommandConfig()
    reward: rewards.RewardConfig = TRACKING_REWARD
    max_pose_error: float = 3.0  # sum of squared tracked-joint errors (rad^2) ending an episode
    max_ee_error: float = 0.3  # mean foot position error (m) ending an episode
    # Share of episodes that start at the stand pose instead of a random phase of the reference.
    stand_start_prob: float = 0.1
    # Stand only: share of episodes that start from a kneel clip's rise (frames with the torso
    # within rise_window of standing height), as WholeBodyController hands a kneel over to the
    # stand; the registry adds the robot's kneel clips to the stand's motions for them.
    rise_start_prob: float = 0.0
    rise_window: float = 0.05  # m below standing height (the controller's stand_tolerance)
    observe_base_velocity: bool = True  # heading-frame base velocity in the obs (a state estimate)
    contact_height: float = 0.02  # a foot site below this height (m) counts as in contact
    reference_feedforward: bool = True  # tracked-joint actions: residuals around the reference
    observe_reference: bool = True  # the reference's next joint targets and clip command in obs
    # Stand only: the policy observes how far (rad) its heading has turned from the one it started
    # or took over with (``SkillCarry.origin``), which the reward's ``heading`` term scores. A
    # stand that twists to bring a foot left ahead by a kneel back under it cannot see otherwise
    # what the term asks of it.
    observe_heading: bool = False

    def __post_init__(self):
        if self.max_pose_error <= 0 or self.max_ee_error <= 0:
            raise ConfigError("TrackingConfig.max_pose_error and max_ee_error must be > 0")
        starts = (self.stand_start_prob, self.rise_start_prob)
        if min(starts) < 0.0 or sum(starts) > 1.0:
            raise ConfigError(
                "TrackingConfig.stand_start_prob and rise_start_prob must be >= 0 and sum to at "
                f"most 1 (shares of the episodes), got {starts}"
            )
        if self.rise_window <= 0:
            raise ConfigError(f"TrackingConfig.rise_window must be > 0 m, got {self.rise_window}")


@struct.dataclass
class Reference:
    """A motion library as the env uses it: jnp arrays, positions in the root heading frame."""

    qpos: Float[Array, "K T nq"]
    qvel: Float[Array, "K T nv"]
    ee: Float[Array, "K T E 3"]  # tracked sites relative to the root, heading frame
    com: Float[Array, "K T 3"]  # centre of mass relative to the feet midpoint, heading frame
    gravity: Float[Array, "K T 3"]  # unit gravity in the root frame (the root's tilt)
    commands: Float[Array, "K 3"]  # walk commands (vx, vy, yaw_rate), zeros for stands
    # torso height (m) of each clip: the mean over a cycle, or the height a non-cyclic clip ends
    # at (the posture it holds); how stands are selected
    heights: Float[Array, " K"]
    torso: Float[Array, "K T"]  # torso height (m) of every frame
    period: Float[Array, " K"]  # clip duration (s)
    settle: Float[Array, " K"]  # phase from which the clip holds still (1 for cyclic clips)
    cyclic: bool = struct.field(pytree_node=False)


def last_moving_frame(qpos: Float[np.ndarray, "T nq"]) -> int:
    """The last frame of a clip that differs from its final one (0 if none does): the clip holds
    still after it."""
    moving = np.flatnonzero(np.any(np.abs(qpos - qpos[-1:]) > 1e-6, -1))
    return int(moving[-1]) if moving.size else 0


def root_relative(
    points: Float[Array, "... N 3"],
    root_pos: Float[Array, "... 3"],
    root_quat: Float[Array, "... 4"],
) -> Float[Array, "... N 3"]:
    """World points -> the root's heading frame, origin at the root."""
    rot = heading_mat(root_quat)  # (..., 3, 3)
    return jnp.einsum("...ji,...nj->...ni", rot, points - root_pos[..., None, :])


def root_gravity(root_quat: Float[Array, "... 4"]) -> Float[Array, "... 3"]:
    """Gravity's direction in the root frame: the root's tilt (``(0, 0, -1)`` upright)."""
    return -quat_to_mat(root_quat)[..., 2, :]


def _site_index(library, emb: Embodiment, role: str) -> int:
    names = list(library.site_names)
    name = emb.sites.get(role, role)
    if name not in names:
        raise ConfigError(f"the motion library lacks the {role} site {name!r}; it has {names}")
    return names.index(name)


def make_reference(library, emb: Embodiment, root_qadr: int) -> Reference:
    """Stack a ``MotionLibrary`` into a :class:`Reference` (site names resolved, never ids)."""
    qpos = jnp.asarray(library.qpos, jnp.float32)  # (K, T, nq)
    if qpos.ndim != 3 or qpos.shape[-1] != emb.mj_model.nq:
        raise ConfigError(
            f"library qpos must be (K, T, nq={emb.mj_model.nq}) for {emb.name}, got {qpos.shape}"
        )
    index = [_site_index(library, emb, role) for role in TRACKED_SITES]
    site_pos = jnp.asarray(library.site_pos, jnp.float32)[:, :, index]  # (K, T, E, 3)
    torso = np.asarray(library.site_pos)[:, :, _site_index(library, emb, "torso"), 2]  # (K, T)
    root_pos = qpos[..., root_qadr : root_qadr + 3]  # (K, T, 3)
    root_quat = qpos[..., root_qadr + 3 : root_qadr + 7]  # (K, T, 4)
    com = jnp.asarray(library.com, jnp.float32)[..., None, :]  # (K, T, 1, 3)
    ee = root_relative(site_pos, root_pos, root_quat)
    cyclic = bool(np.all(np.asarray(library.cyclic)))
    frames = qpos.shape[1]
    settle = np.ones(qpos.shape[0])
    if not cyclic:  # the phase after the last frame that differs from the held final one
        last_move = np.asarray([last_moving_frame(clip) for clip in np.asarray(library.qpos)])
        settle = (last_move + 1) / frames
    return Reference(
        qpos=qpos,
        qvel=jnp.asarray(library.qvel, jnp.float32),
        ee=ee,
        com=root_relative(com, root_pos, root_quat)[..., 0, :] - jnp.mean(ee, axis=-2),
        gravity=root_gravity(root_quat),
        commands=jnp.asarray(library.commands, jnp.float32).reshape(qpos.shape[0], 3),
        heights=jnp.asarray(torso.mean(axis=1) if cyclic else torso[:, -1], jnp.float32),
        torso=jnp.asarray(torso, jnp.float32),
        period=jnp.full((qpos.shape[0],), frames * float(library.dt), jnp.float32),
        settle=jnp.asarray(settle, jnp.float32),
        cyclic=cyclic,
    )


def nearest(table: Float[Array, "K C"], query: Float[Array, " C"]) -> Int[Array, ""]:
    """The row of ``table`` nearest to ``query``, each column scaled by the table's span (so m/s
    and rad/s weigh alike; the motion library's own rule)."""
    span = jnp.max(table, axis=0) - jnp.min(table, axis=0)
    scale = 1.0 / jnp.where(span > 1e-9, span, 1.0)
    return jnp.argmin(jnp.sum(jnp.square((table - query) * scale), axis=-1))


def select_clip(ref: Reference, command: Command, by_velocity: bool) -> Int[Array, ""]:
    """The reference clip a command asks for: walks by (vx, vy, yaw_rate), stands by height."""
    if by_velocity:
        return nearest(ref.commands, command.velocity)
    return nearest(ref.heights[:, None], command.height[None])


def frame_index(ref: Reference, phase: jax.Array) -> jax.Array:
    """The frame a phase plays; a negative (retracing) phase counts back from its magnitude, with
    a thousandth of a frame of slack so that float error never skips a frame on the way back."""
    frames = ref.qpos.shape[1]
    at = jnp.where(phase < 0, -phase * frames + 1e-3, phase * frames)
    return jnp.clip(jnp.floor(at).astype(jnp.int32), 0, frames - 1)


def played_clip(carry: SkillCarry) -> Int[Array, ""]:
    """The clip a carry's phase plays: ``from_clip``, retraced, while the phase is negative."""
    return jnp.where(carry.phase < 0, carry.from_clip, carry.clip)


def rise_frames(
    clips, emb: Embodiment, stand_height: float, window: float
) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of the frames of kneel clips where the rise back to standing has brought the
    torso within ``window`` of ``stand_height``, up to the last frame that still moves: the states
    in which a kneel hands over to the stand."""
    qpos, qvel = [], []
    for clip in clips:
        torso = np.asarray(clip.site_pos)[:, _site_index(clip, emb, "torso"), 2]  # (T,)
        held = np.asarray(clip.qpos)
        last_move = last_moving_frame(held)
        low_end = int(np.flatnonzero(torso <= torso.min() + 1e-3)[-1])  # the kneel's hold ends
        t = np.arange(torso.size)
        pick = (t > low_end) & (t <= last_move) & (torso >= stand_height - window)
        qpos.append(held[pick])
        qvel.append(np.asarray(clip.qvel)[pick])
    qpos, qvel = np.concatenate(qpos), np.concatenate(qvel)
    if not len(qpos):
        raise ConfigError(
            f"the kneel clips have no rise frame within {window} m of standing height "
            f"({stand_height:.3f} m): raise TrackingConfig.rise_window"
        )
    return qpos, qvel


class TrackingEnv(SkillEnv):
    """Stand or walk by tracking clips of a ``MotionLibrary`` (one env class, two skills).

    ``rise_clips``: kneel clips, for a stand's ``rise_start_prob`` (they give start states only;
    the reference is always the library's)."""

    def __init__(
        self,
        embodiment: Embodiment,
        library,
        config: TrackingConfig = TrackingConfig(),
        mode=WALK,
        rise_clips=(),
    ):
        super().__init__(embodiment, config.env, config.command, mode)
        self.tracking = config
        self.ref = make_reference(library, embodiment, self.root_qadr)
        if self.ref.cyclic and (config.reward.heading != 0 or config.observe_heading):
            raise ConfigError(
                "the heading term and observe_heading hold a stand's heading; a walk turns on its "
                "yaw-rate commands: set --tracking.reward.heading 0, --tracking.no-observe-heading"
            )
        self._rise = None
        if config.rise_start_prob > 0:
            if self.ref.cyclic:
                raise ConfigError(
                    "TrackingConfig.rise_start_prob is for the stand skill (a kneel hands over "
                    "to the stand); set it to 0 for the walk"
                )
            if not rise_clips:
                raise ConfigError(
                    "TrackingConfig.rise_start_prob > 0 needs the robot's kneel clips: train "
                    "without --motions (the generated motions hold them) or set "
                    "--tracking.rise-start-prob 0"
                )
            rise_qpos, rise_qvel = rise_frames(
                rise_clips, embodiment, self.stand_height, config.rise_window
            )
            self._rise = (jnp.asarray(rise_qpos, jnp.float32), jnp.asarray(rise_qvel, jnp.float32))
        tracked = self.lower_names
        self.tracked_joints = tracked
        self._track_qadr = jnp.asarray(embodiment.qpos_adr(tracked))
        self._track_dadr = jnp.asarray(embodiment.dof_adr(tracked))
        if config.reference_feedforward:
            self._set_feedforward(tracked)  # every joint is actuated
        self._sites = jnp.asarray([embodiment.site_id(s) for s in TRACKED_SITES])
        self.by_velocity = mode == WALK
        # the deepest upright stand posture (no pitch, no waist turn): what take_over_low retraces
        postures = np.asarray(library.postures)
        upright = np.all(np.abs(postures[:, 1:]) < 1e-6, axis=1)
        depth = np.where(upright, np.asarray(self.ref.heights), np.inf)
        self._squat_clip = int(np.argmin(depth)) if upright.any() else 0
        self._cmd_lo = jnp.min(self.ref.commands, axis=0)
        self._cmd_hi = jnp.max(self.ref.commands, axis=0)

    # --- commands, phase, initial state --------------------------------------------------------
    def _sample_command(self, key: jax.Array, carry: SkillCarry) -> Command:
        """Walk: a velocity inside the library's command box (zero for a stand); stand: a height
        inside the range of the library's stand clips."""
        key_v, key_h = jax.random.split(key)
        velocity = jax.random.uniform(key_v, (3,), minval=self._cmd_lo, maxval=self._cmd_hi)
        lo, hi = self.command_config.height_offset
        offset = jax.random.uniform(key_h, (), minval=lo, maxval=hi)
        if self.by_velocity:
            height = self.stand_height + offset
        else:
            height = jax.random.uniform(
                key_h, (), minval=jnp.min(self.ref.heights), maxval=jnp.max(self.ref.heights)
            )
        return carry.command.replace(velocity=velocity, height=height)

    def _clip_for(self, command: Command, clip: jax.Array) -> jax.Array:
        return select_clip(self.ref, command, self.by_velocity)

    def follow_command(self, carry: SkillCarry, fresh: bool | jax.Array = False) -> SkillCarry:
        """Walk clips (cycles of one gait) switch at the same phase. A stand clip ramps from the
        stand pose to its posture and holds it, so jumping to another clip's frame would jump
        the reference from one posture to another: instead the reference retraces the clip it
        was on back to the stand pose (negative phase, from where its motion ends) and then runs
        the new one. ``fresh`` starts the new clip at its first frame."""
        if self.ref.cyclic:
            return super().follow_command(carry, fresh)
        clip = self._clip_for(carry.command, carry.clip)
        back = carry.phase < 0
        leave = (clip != carry.clip) & ~back  # forward on a clip the command no longer asks for
        resume = back & (clip == carry.from_clip)  # asked again for the clip being retraced
        phase = jnp.where(
            leave, -jnp.minimum(carry.phase, self.ref.settle[carry.clip]), carry.phase
        )
        phase = jnp.where(resume, -phase, phase)
        from_clip = jnp.where(leave, carry.clip, carry.from_clip)
        return carry.replace(
            clip=clip,
            phase=jnp.where(fresh, 0.0, phase),
            from_clip=jnp.where(fresh, clip, from_clip),
        )

    def take_over_low(self, carry: SkillCarry, height: jax.Array) -> SkillCarry:
        """The carry of a stand taking over a robot whose torso is ``height`` high, below
        standing (a kneel getting up): the clip its command selects, reached by retracing the
        deepest upright posture clip from its frame at that height back to the stand pose, at that
        clip's pace, so that the reference rises with the robot instead of starting straight-legged
        above it. At or above standing height it is :meth:`follow_command`'s fresh start."""
        carry = self.follow_command(carry, fresh=True)
        if self.ref.cyclic:
            return carry
        squat = self._squat_clip
        torso, frames = self.ref.torso[squat], self.ref.torso.shape[1]
        index = jnp.arange(frames)
        ramp = index < self.ref.settle[squat] * frames  # the clip's way down, before its hold
        frame = jnp.max(jnp.where(ramp & (torso >= height), index, 0))
        return carry.replace(
            phase=jnp.where(frame > 0, -frame / frames, carry.phase),
            from_clip=jnp.where(frame > 0, squat, carry.from_clip),
        )

    def _advance_phase(self, carry: SkillCarry) -> jax.Array:
        phase = carry.phase + self.dt / self.ref.period[played_clip(carry)]
        return jnp.mod(phase, 1.0) if self.ref.cyclic else jnp.minimum(phase, 1.0 - 1e-6)

    def _initial_carry(self, key: jax.Array) -> SkillCarry:
        """A random phase of the commanded clip; a stand episode starts at its clip's first frame
        (the stand pose) with probability ``stand_start_prob + rise_start_prob``, and
        :meth:`_initial_state` makes ``rise_start_prob`` of all episodes rise starts."""
        key_carry, key_phase = jax.random.split(key)
        carry = super()._initial_carry(key_carry)
        phase = jax.random.uniform(key_phase, ())
        if not self.ref.cyclic:
            key_stand = jax.random.fold_in(key_phase, 1)
            first = self.tracking.stand_start_prob + self.tracking.rise_start_prob
            phase = jnp.where(jax.random.uniform(key_stand) < first, 0.0, phase)
        return carry.replace(phase=phase)

    def _initial_state(self, key: jax.Array, carry: SkillCarry) -> tuple[jax.Array, jax.Array]:
        """Reference-state initialisation: the clip's pose and velocities at the carry's phase
        (walk: the stand keyframe instead with probability ``stand_start_prob``; stand: a rise
        frame of a kneel clip for ``rise_start_prob`` of the episodes, drawn among those that
        start at the first frame)."""
        key_stand, key_noise = jax.random.split(key)
        k = frame_index(self.ref, carry.phase)
        qpos = self.ref.qpos[carry.clip, k]
        qvel = self.ref.qvel[carry.clip, k]
        if self._rise is not None:  # own streams: the other draws stay as without rise starts
            key_rise, key_frame = jax.random.split(jax.random.fold_in(key, 2))
            first = self.tracking.stand_start_prob + self.tracking.rise_start_prob
            share = self.tracking.rise_start_prob / first
            rise = (carry.phase == 0.0) & (jax.random.uniform(key_rise) < share)
            f = jax.random.randint(key_frame, (), 0, self._rise[0].shape[0])
            qpos = jnp.where(rise, self._rise[0][f], qpos)
            qvel = jnp.where(rise, self._rise[1][f], qvel)
        qpos = qpos.at[self.root_qadr : self.root_qadr + 2].set(0.0)  # start over the origin
        qpos = qpos.at[self._upper_qadr].set(carry.command.upper)  # arms follow the command
        qvel = qvel.at[self._upper_dadr].set(0.0)
        stand_qpos, stand_qvel = super()._initial_state(key_noise, carry)
        noise = stand_qpos - self._default_qpos
        if not self.ref.cyclic:  # the phase decided (see _initial_carry)
            return qpos + noise, qvel
        from_stand = jax.random.uniform(key_stand) < self.tracking.stand_start_prob
        return (
            jnp.where(from_stand, stand_qpos, qpos + noise),
            jnp.where(from_stand, stand_qvel, qvel),
        )

    # --- actions: residuals around the reference -----------------------------------------------
    def next_reference(self, carry: SkillCarry) -> Float[Array, " J"]:
        """The tracked joints of the reference's frame at the next control step."""
        ahead = carry.replace(phase=self._advance_phase(carry))
        k = frame_index(self.ref, ahead.phase)
        return self.ref.qpos[played_clip(ahead), k][self._track_qadr]

    def feedforward(self, carry: SkillCarry) -> Float[Array, " J"]:
        """With ``reference_feedforward``, tracked-joint actions are residuals around the
        reference pose at the next control step."""
        return self.next_reference(carry)

    # --- what the robot does vs the reference --------------------------------------------------
    def base_velocity(self, data) -> Float[Array, " 3"]:
        """(vx, vy, yaw_rate): root linear velocity in the heading frame, world yaw rate."""
        quat = data.qpos[self.root_qadr + 3 : self.root_qadr + 7]
        lin = heading_mat(quat).T @ data.qvel[self.root_dadr : self.root_dadr + 3]
        ang_world = quat_to_mat(quat) @ data.qvel[self.root_dadr + 3 : self.root_dadr + 6]
        return jnp.concatenate([lin[:2], ang_world[2:]])

    def tracking_state(self, data) -> dict[str, jax.Array]:
        """Robot quantities the DeepMimic terms compare (works on mjx.Data and mujoco.MjData)."""
        root_pos = data.qpos[self.root_qadr : self.root_qadr + 3]
        root_quat = data.qpos[self.root_qadr + 3 : self.root_qadr + 7]
        points = jnp.concatenate(
            [data.site_xpos[self._sites], data.subtree_com[self.root_body][None]]
        )
        rel = root_relative(points, root_pos, root_quat)  # (E + 1, 3)
        return {
            "q": data.qpos[self._track_qadr],
            "qd": data.qvel[self._track_dadr],
            "ee": rel[:-1],
            "com": rel[-1] - jnp.mean(rel[:-1], axis=0),
            "gravity": root_gravity(root_quat),
        }

    def reference_state(self, carry: SkillCarry) -> dict[str, jax.Array]:
        """The reference frame the phase plays (a retraced clip runs with negated velocities)."""
        clip, k = played_clip(carry), frame_index(self.ref, carry.phase)
        return {
            "q": self.ref.qpos[clip, k][self._track_qadr],
            "qd": jnp.where(carry.phase < 0, -1.0, 1.0) * self.ref.qvel[clip, k][self._track_dadr],
            "ee": self.ref.ee[clip, k],
            "com": self.ref.com[clip, k],
            "gravity": self.ref.gravity[clip, k],
        }

    def tracking_errors(self, data, carry: SkillCarry) -> dict[str, jax.Array]:
        """Joint pose error (sum of squares, rad^2), root tilt error (squared chord between the
        gravity directions, about rad^2) and mean foot position error (m)."""
        now, ref = self.tracking_state(data), self.reference_state(carry)
        return {
            "pose": jnp.sum(jnp.square(now["q"] - ref["q"])),
            "tilt": jnp.sum(jnp.square(now["gravity"] - ref["gravity"])),
            "ee": jnp.mean(jnp.linalg.norm(now["ee"] - ref["ee"], axis=-1)),
        }

    # --- HumanoidEnv hooks ---------------------------------------------------------------------
    def _reward_names(self) -> tuple[str, ...]:
        return TRACKING_TERMS

    def _reward_terms(
        self, prev: mjx.Data, data: mjx.Data, action: jax.Array, info: SkillInfo
    ) -> dict[str, jax.Array]:
        cfg, carry = self.tracking.reward, info.skill
        now, ref = self.tracking_state(data), self.reference_state(carry)
        terms = rewards.deepmimic_terms(
            cfg,
            jnp.concatenate([now["q"], now["gravity"]]),  # DeepMimic's pose includes the root
            jnp.concatenate([ref["q"], ref["gravity"]]),
            now["qd"],
            ref["qd"],
            now["ee"],
            ref["ee"],
            now["com"],
            ref["com"],
        )
        feet = data.site_xpos[self._sites]  # (E, 3)
        feet_velocity = (feet - prev.site_xpos[self._sites])[:, :2] / self.dt  # (E, 2)
        contact = (feet[:, 2] < self.tracking.contact_height).astype(jnp.float32)
        gravity = -data.site_xmat[self._imu].reshape(3, 3)[2, :]
        terms |= {
            "command_velocity": rewards.command_velocity_reward(
                self.base_velocity(data), carry.command.velocity, cfg.command_velocity_sigma
            ),
            "upper_body": rewards.upper_body_reward(
                data.qpos[self._upper_qadr], carry.command.upper, cfg.upper_body_sigma
            ),
            "height": rewards.height_reward(
                self.torso_height(data), carry.command.height, cfg.height_sigma
            ),
            "action_rate": rewards.action_rate_cost(action, carry.prev_action),
            "torque": rewards.torque_cost(data.actuator_force),
            "joint_limit": rewards.joint_limit_cost(
                data.qpos[self._act_qadr], self._act_lo, self._act_hi, cfg.joint_limit_soft_fraction
            ),
            "feet_slip": rewards.feet_slip_cost(feet_velocity, contact),
            "orientation": rewards.orientation_cost(gravity),
            "base_height": rewards.base_height_cost(self.torso_height(data), carry.command.height),
            "heading": rewards.heading_reward(
                self.base_pose(data)[2], self.reference_heading(carry), cfg.heading_sigma
            ),
        }
        _, metrics = rewards.combine_rewards(terms, cfg)
        return {name: metrics[f"reward/{name}"] for name in TRACKING_TERMS}

    def _limits(self, data: mjx.Data, info: SkillInfo) -> dict[str, jax.Array]:
        errors = self.tracking_errors(data, info.skill)
        return {
            "pose": errors["pose"] > self.tracking.max_pose_error,
            "ee": errors["ee"] > self.tracking.max_ee_error,
        }

    def _extra_obs_blocks(self) -> tuple[tuple[str, int], ...]:
        blocks = [("command", self.command_obs_size), ("phase", 2)]
        if self.tracking.observe_base_velocity:
            blocks.append(("base_velocity", 3))
        if self.tracking.observe_reference:
            blocks += [("reference_gap", len(self.tracked_joints)), ("reference_command", 3)]
        if self.tracking.observe_heading:
            blocks.append(("heading_offset", 1))
        return tuple(blocks)

    def _extra_obs(self, data: mjx.Data, info: SkillInfo) -> jax.Array:
        carry = info.skill
        angle = 2.0 * jnp.pi * carry.phase
        parts = [self.command_obs(carry.command), jnp.stack([jnp.sin(angle), jnp.cos(angle)])]
        if self.tracking.observe_base_velocity:
            parts.append(self.base_velocity(data))
        if self.tracking.observe_reference:
            gap = self.next_reference(carry) - data.qpos[self._track_qadr]
            parts += [gap, self.ref.commands[carry.clip]]
        if self.tracking.observe_heading:
            parts.append(self.heading_offset(data, carry)[None])
        return jnp.concatenate(parts)


def with_eval_termination(config: TrackingConfig) -> TrackingConfig:
    """The config for evaluation: only falls end an episode (tracking errors are measured), and
    every episode starts as the stand and walk were always evaluated (no rise starts)."""
    return dataclasses.replace(
        config, max_pose_error=float("inf"), max_ee_error=float("inf"), rise_start_prob=0.0
    )


__all__ = [
    "TRACKED_SITES",
    "TRACKING_REWARD",
    "TRACKING_TERMS",
    "Reference",
    "TrackingConfig",
    "TrackingEnv",
    "frame_index",
    "make_reference",
    "played_clip",
    "rise_frames",
    "root_gravity",
    "root_relative",
    "nearest",
    "select_clip",
    "with_eval_termination",
]
