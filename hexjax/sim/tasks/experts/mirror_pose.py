"""Mirror-pose expert: each hand goes to 90% of the arm's reach along the gesture on show."""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import mirror_pose
from hexjax.sim.tasks.experts.ik import IKConfig
from hexjax.sim.tasks.experts.program import Step, View

# Fast, free-space arm moves (no held object): the pose must be reached within react_s.
IK = IKConfig(gain=0.6, max_error=0.05, max_lead=0.35)


def program(env) -> tuple[Step, ...]:
    task = env.task
    reach = jnp.asarray(0.9 * task.facts.arm_length)  # (2,)

    def mirror(v: View):
        k = mirror_pose.segment(v.info.carry, v.t)
        gesture = v.info.carry.gesture[jnp.maximum(k, 0)]
        local = jnp.asarray(mirror_pose.DIRECTIONS)[gesture]  # (2, 3) heading frame
        c, s = jnp.cos(v.base_yaw), jnp.sin(v.base_yaw)
        world = jnp.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1],
                           local[:, 2]], -1)  # fmt: skip
        shoulder = v.d.xanchor[task._shoulder_jnt]  # (2, 3)
        goal = shoulder + reach[:, None] * world
        on = jnp.broadcast_to(k >= 0, (2,))
        return v.goal(hand=goal, hand_on=on)

    return (Step("mirror", mirror, max_s=1e6),)
