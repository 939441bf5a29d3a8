"""The high-level action: what a VLA (or a scripted expert) sends to a task env, per body part.

HEX's high-level policy drives the arms and hands directly and commands the lower body through
the whole-body controller. In the canonical action array ``(P, Da)`` (``hexjax.embodiment.parts``)
that reads:

* joint parts (arms, hands, head, waist, legs): absolute joint position targets (rad), one entry
  per actuator, as ``hexjax.embodiment.state.ctrl_to_actions`` packs them. The leg entries are
  the targets the lower level produced (recorded so the policy sees whole-body coordination); on
  legged robots they are *not* executed from the policy: the kinematic legs or the trained
  controller write the legs every step.
* ``others``: the lower-body command, the same for every robot: ``COMMAND_FIELDS`` = heading-frame
  base velocity (vx, vy in m/s, yaw rate in rad/s), torso height target (m) and a kneel flag
  (1 kneel, 0 otherwise). The wheeled robot's base servos are fed from it (by
  ``hexjax.sim.tasks.locomotion``), so its world-frame velocity targets never appear in the data.

``encode`` turns an executed ``TaskAction`` into that array (demonstration recording), ``decode``
turns a policy's array back into a ``TaskAction`` (the hierarchical rollout), and ``mask`` says
which entries carry data (the dataset's ``action_mask``). Walk versus stand is not a field: the
command is "walk" whenever its speed exceeds ``WALK_SPEED``.
"""

from __future__ import annotations

from typing import Final

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from hexjax.embodiment import state as part_state
from hexjax.embodiment.parts import PART_INDEX
from hexjax.sim.tasks.locomotion import MODES, LegCommand

COMMAND_FIELDS: Final[tuple[str, ...]] = ("vx", "vy", "yaw_rate", "height", "kneel")
COMMAND_SLOT: Final[int] = PART_INDEX["others"]
WALK_SPEED: Final[float] = 0.05  # |(vx, vy, yaw rate)| above this commands the walk skill
_STAND, _WALK, _KNEEL = (MODES.index(m) for m in ("stand", "walk", "kneel"))


def command_vector(command: LegCommand) -> Float[Array, " 5"]:
    """A ``LegCommand`` as the ``others`` action entries (``COMMAND_FIELDS``)."""
    kneel = (command.mode == _KNEEL).astype(jnp.float32)
    return jnp.concatenate([command.velocity, command.height[None], kneel[None]])


def command_from_vector(vector: Float[Array, " 5"]) -> LegCommand:
    """Inverse of ``command_vector`` on a policy's (continuous) output."""
    velocity, height, kneel = vector[:3], vector[3], vector[4]
    walking = jnp.linalg.norm(velocity) > WALK_SPEED
    mode = jnp.where(kneel > 0.5, _KNEEL, jnp.where(walking, _WALK, _STAND))
    return LegCommand(mode=mode.astype(jnp.int32), velocity=velocity, height=height)


def encode(
    lay: part_state.PartLayout, targets: Float[Array, " nu"], command: LegCommand
) -> Float[Array, "P Da"]:
    """The canonical action of one executed step (absolute targets + the lower-body command)."""
    actions = part_state.ctrl_to_actions(lay, targets)
    n = len(COMMAND_FIELDS)
    return actions.at[COMMAND_SLOT].set(0.0).at[COMMAND_SLOT, :n].set(command_vector(command))


def decode(
    lay: part_state.PartLayout, actions: Float[Array, "P Da"], fallback: Float[Array, " nu"]
) -> tuple[Float[Array, " nu"], LegCommand]:
    """(actuator targets, command) from a canonical action.

    Actuators fed from the ``others`` slot (the wheeled base) take ``fallback`` (the lower level
    overwrites them from the command anyway); every other actuator reads its joint entry.
    """
    targets = part_state.actions_to_ctrl(lay, actions)
    targets = jnp.where(jnp.asarray(lay.act_part) == COMMAND_SLOT, fallback, targets)
    return targets, command_from_vector(actions[COMMAND_SLOT, : len(COMMAND_FIELDS)])


def mask(lay: part_state.PartLayout) -> Bool[np.ndarray, "P Da"]:
    """(P, Da) bool: the entries ``encode`` fills (joint actuators + the command fields)."""
    out = part_state.action_mask(lay)
    out[COMMAND_SLOT] = False
    out[COMMAND_SLOT, : len(COMMAND_FIELDS)] = True
    return out


__all__ = [
    "COMMAND_FIELDS",
    "COMMAND_SLOT",
    "WALK_SPEED",
    "command_from_vector",
    "command_vector",
    "decode",
    "encode",
    "mask",
]
