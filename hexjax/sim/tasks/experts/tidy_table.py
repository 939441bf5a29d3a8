"""Tidy-table expert: the objects first, each into its own spot in the box, then the scraps into
the bin, every item moved by the hand on its container's side (so the arms never cross over the
far container). Each item is one ``pick_place`` run; the container positions are read from the
episode (they jitter), the item poses from the physics state.
"""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import tidy_table as tt
from hexjax.sim.tasks.experts.ik import IKConfig
from hexjax.sim.tasks.experts.pick_place import pick_place, rest
from hexjax.sim.tasks.experts.program import Step, View

IK = IKConfig()
BOX_SLOTS = ((-0.035, 0.0), (0.035, 0.0))  # object spots in the box (its frame, m)
BIN_SLOTS = ((-0.025, 0.0), (0.025, 0.0))
CLEARANCE = 0.03  # m between an item's bottom and a container's rim while carried


def program(env) -> tuple[Step, ...]:
    task = env.task
    box_arm = 1 if task.params.swap else 0  # the hand on the box's side
    steps: list[Step] = []
    for i, (name, *_rest) in enumerate(tt.ITEMS):
        is_object = i < tt.N_OBJECTS
        mocap = task._box if is_object else task._bin
        half = tt.BOX_HALF if is_object else tt.BIN_HALF
        slot = (BOX_SLOTS if is_object else BIN_SLOTS)[i if is_object else i - tt.N_OBJECTS]
        arm = box_arm if is_object else 1 - box_arm
        lift = float(tt.HALF_HEIGHT[i])

        def target(v: View, mocap=mocap, slot=slot, lift=lift):
            centre = v.d.mocap_pos[mocap]
            return centre + jnp.array([slot[0], slot[1], tt.WALL + lift])

        def carry_z(v: View, mocap=mocap, half=half, lift=lift):
            return v.d.mocap_pos[mocap, 2] + 2 * half[2] + lift + CLEARANCE

        steps += pick_place(name, i, lambda v, a=arm: jnp.asarray(a), target, carry_z)
    return (*steps, Step("rest", rest, 1e6))
