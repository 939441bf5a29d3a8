"""Assisted grasping: an object snaps to the hand that closes on it, and follows it until released.

Contact grasping with two-finger grippers in MJX needs many finger-object contact pairs, small
time steps and careful friction to hold a bottle through a pour; it is not reliable at the
pyramidal-cone, 5-iteration solver settings that keep MJX fast. So every task grasps the same
assisted way, which is what a weld that switches on would do, but per environment in ``Data``:

* **one hand** (robots with grippers): the grasp starts when the hand's fingers are commanded
  closed (mean finger target above ``close_threshold`` of its range) while the hand site is within
  ``radius`` of an object's grasp point; the object keeps its pose relative to the hand body from
  that instant. Opening the fingers releases it.
* **two hands** (boxes; any robot, with or without hands): the grasp starts when both hand sites
  are within ``radius`` of the box's left and right side points; the box then keeps its pose
  relative to the frame between the two hands (midpoint, heading of the torso). Moving the hands
  apart by more than ``release_gap`` from the narrowest they have held it releases it (the grasp
  starts up to ``radius`` outside the walls, and the hands then close in on them). The hold is
  never counted narrower than the box itself: hand sites that sink into its walls (an arm that
  sways as the robot walks) do not tighten it, or the sway back would drop the box. A released
  box is taken again only once both hands have been away from it (beyond ``radius``), so hands
  that let go beside the walls do not pick it straight back up.

While held, the object's free joint is written each control step before physics (pose from the
hand, zero velocity). A weld equality would do the same with physical load on the arm, but its
relative pose lives in ``mjx.Model`` and would have to be batched per environment; the held
object's mass therefore does not load the arm. Shapes: ``O`` objects, ``N`` hands (2).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float, Int
from mujoco import mjx

from hexjax.sim.tasks import geometry as geo


@dataclass(frozen=True)
class GraspConfig:
    radius: float = 0.06  # m, hand site to grasp point for a grasp to start
    close_threshold: float = 0.5  # fraction of the finger range (open -> closed) that means "grip"
    release_gap: float = 0.06  # m, a two-hand grasp ends when the hands part this much wider


@struct.dataclass
class GraspState:
    holder: Int[Array, " O"]  # -1 free, 0 left hand, 1 right hand, 2 both hands
    rel_pos: Float[Array, "O 3"]  # object position in the holder frame
    rel_quat: Float[Array, "O 4"]  # object orientation in the holder frame
    width: Float[Array, " O"]  # the narrowest hand distance of a two-hand grasp so far, >= the box
    armed: Bool[Array, " O"]  # a two-hand grasp may start: the hands left it since its release


@dataclass(frozen=True, eq=False)
class GraspSpec:
    """Static index tables: which objects can be grasped, how, and where (numpy)."""

    qpos_adr: np.ndarray  # (O,) free-joint qpos address of each object
    dof_adr: np.ndarray  # (O,)
    body: np.ndarray  # (O,) body ids
    two_hands: np.ndarray  # (O,) bool: grasped with both hands (boxes)
    half_width: np.ndarray  # (O,) m, half the box width along its y axis (two-hand objects)
    hand_site: np.ndarray  # (2,) left, right hand sites
    hand_body: np.ndarray  # (2,)
    finger_act: np.ndarray  # (2, F) actuator ids of each hand's fingers; F = 0 without grippers
    finger_lo: np.ndarray  # (2, F)
    finger_hi: np.ndarray  # (2, F)
    torso_site: int
    config: GraspConfig

    @property
    def n(self) -> int:
        return int(self.qpos_adr.size)


def initial(spec: GraspSpec) -> GraspState:
    n = spec.n
    return GraspState(
        holder=jnp.full((n,), -1, jnp.int32),
        rel_pos=jnp.zeros((n, 3)),
        rel_quat=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)),
        width=jnp.zeros((n,)),
        armed=jnp.ones((n,), bool),
    )


def grip_fraction(spec: GraspSpec, ctrl: Float[Array, " nu"]) -> Float[Array, " 2"]:
    """Per hand: how closed ``ctrl`` commands its fingers, 0 open .. 1 closed (the mean over the
    hand's fingers); zeros for robots without grippers."""
    if spec.finger_act.shape[1] == 0:
        return jnp.zeros((2,))
    frac = (ctrl[spec.finger_act] - spec.finger_lo) / (spec.finger_hi - spec.finger_lo)  # (2, F)
    return frac.mean(-1)


def gripping(spec: GraspSpec, ctrl: Float[Array, " nu"]) -> Bool[Array, " 2"]:
    """Per hand: are its fingers commanded closed? Always False for robots without grippers."""
    if spec.finger_act.shape[1] == 0:
        return jnp.zeros((2,), bool)
    return grip_fraction(spec, ctrl) > spec.config.close_threshold


def _holder_frames(spec: GraspSpec, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """(3, 3) world positions and (3, 4) quaternions of the frames: left, right, both hands."""
    hands = d.site_xpos[spec.hand_site]  # (2, 3)
    quats = d.xquat[spec.hand_body]  # (2, 4)
    torso = d.site_xmat[spec.torso_site].reshape(3, 3)
    mid_quat = geo.yaw_quat(jnp.arctan2(torso[1, 0], torso[0, 0]))
    pos = jnp.concatenate([hands, hands.mean(0, keepdims=True)], 0)
    return pos, jnp.concatenate([quats, mid_quat[None]], 0)


def grasp_points(spec: GraspSpec, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """(O, 3) one-hand grasp points (object centres) and (O, 2, 3) left/right side points."""
    centre = d.xpos[spec.body]  # (O, 3)
    y_axis = d.xmat[spec.body].reshape(-1, 3, 3)[:, :, 1]  # (O, 3)
    offset = y_axis * spec.half_width[:, None]
    return centre, jnp.stack([centre + offset, centre - offset], 1)


def update(
    spec: GraspSpec, state: GraspState, d: mjx.Data, ctrl: Float[Array, " nu"]
) -> GraspState:
    """Start and end grasps from the state after physics and the commanded finger targets."""
    if spec.n == 0:
        return state
    cfg = spec.config
    grip = gripping(spec, ctrl)  # (2,)
    hands = d.site_xpos[spec.hand_site]  # (2, 3)
    centre, sides = grasp_points(spec, d)
    one_dist = jnp.linalg.norm(centre[None] - hands[:, None], axis=-1)  # (2, O)
    # Either hand may take either side of a box.
    side_a = jnp.linalg.norm(sides - hands[None], axis=-1).max(-1)  # (O,) left on +y side
    side_b = jnp.linalg.norm(sides[:, ::-1] - hands[None], axis=-1).max(-1)
    both_near = jnp.minimum(side_a, side_b) < cfg.radius
    hand_gap = jnp.linalg.norm(hands[0] - hands[1])

    free = state.holder < 0
    busy = jnp.stack([jnp.any(state.holder == h) | jnp.any(state.holder == 2) for h in (0, 1)])
    can_take = (~spec.two_hands)[None] & (one_dist < cfg.radius) & (grip & ~busy)[:, None]
    # Each hand takes its nearest free object; ties go to the left hand.
    masked = jnp.where(can_take & free[None], one_dist, jnp.inf)  # (2, O)
    nearest = jnp.argmin(masked, axis=1)  # (2,)
    takes = jnp.isfinite(masked[jnp.arange(2), nearest])  # (2,)
    new_holder = state.holder
    for h in (1, 0):  # left written last wins a tie
        hit = (jnp.arange(spec.n) == nearest[h]) & takes[h]
        new_holder = jnp.where(hit & free, h, new_holder)
    armed = state.armed | ~both_near
    take_both = spec.two_hands & free & both_near & armed & ~jnp.any(state.holder == 2)
    new_holder = jnp.where(take_both & ~busy.any(), 2, new_holder)

    # Releases: open fingers (one hand), hands apart (two hands).
    keep_one = jnp.where(new_holder == 0, grip[0], jnp.where(new_holder == 1, grip[1], True))
    keep_two = (new_holder != 2) | take_both | (hand_gap < state.width + cfg.release_gap)
    started = (new_holder >= 0) & free
    new_holder = jnp.where(keep_one & keep_two, new_holder, -1)

    frame_pos, frame_quat = _holder_frames(spec, d)
    h = jnp.maximum(new_holder, 0)
    rel_pos, rel_quat = geo.relative_pose(
        frame_pos[h], frame_quat[h], d.xpos[spec.body], d.xquat[spec.body]
    )
    started = started & (new_holder >= 0)
    return GraspState(
        holder=new_holder,
        rel_pos=jnp.where(started[:, None], rel_pos, state.rel_pos),
        rel_quat=jnp.where(started[:, None], rel_quat, state.rel_quat),
        width=jnp.where(
            started,
            hand_gap,
            jnp.where(
                new_holder == 2,
                jnp.maximum(jnp.minimum(state.width, hand_gap), 2.0 * spec.half_width),
                state.width,
            ),
        ),
        armed=armed & ~((state.holder == 2) & (new_holder < 0)),
    )


def attach(spec: GraspSpec, state: GraspState, d: mjx.Data) -> mjx.Data:
    """Write every held object's pose from its holder (before physics); others untouched."""
    if spec.n == 0:
        return d
    frame_pos, frame_quat = _holder_frames(spec, d)
    h = jnp.maximum(state.holder, 0)
    pos, quat = geo.compose_pose(frame_pos[h], frame_quat[h], state.rel_pos, state.rel_quat)
    held = state.holder >= 0  # (O,)
    qpos, qvel = d.qpos, d.qvel
    for i in range(spec.n):
        a, v = int(spec.qpos_adr[i]), int(spec.dof_adr[i])
        pose = jnp.concatenate([pos[i], quat[i]])
        qpos = qpos.at[a : a + 7].set(jnp.where(held[i], pose, qpos[a : a + 7]))
        qvel = qvel.at[v : v + 6].set(jnp.where(held[i], 0.0, qvel[v : v + 6]))
    return d.replace(qpos=qpos, qvel=qvel)
