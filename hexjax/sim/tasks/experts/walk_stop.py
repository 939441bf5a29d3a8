"""Walk-and-stop expert: walk towards the goal; while the crosser has not passed, slow down into a
stop line kept ``MARGIN`` outside the danger radius of the crossing line, wait there until the
crosser has left the path on its far side, then walk on to the goal and stand.

It waits stepping in place (walk mode, no velocity), not standing. On the trained compact
controllers a wait in the stand made the walk hand the robot to the stand with its momentum and
take it back a moment later: 2 of 48 CPU episodes (seed 0) fell just after walking on, and 18 of
256 on an H100 fell 4-7 s in; a wait of at least a second in the stand, and a gentler walk on,
made 6 of 48 fall. Stepping in place, all 48 succeeded and none fell. On the kinematic base and
wheels the walk mode with no velocity stands still.

It reads the crosser's line, side and position (privileged); it never tries to beat the crosser
through the crossing, which is what a cautious walker does.
"""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import walk_stop
from hexjax.sim.tasks.experts.program import WALK, Step, View

CRUISE = 0.7  # m/s
MARGIN = 0.15  # m the stop line keeps outside the danger radius
SETTLE = 1.5  # 1/s: speed per metre left near a stop line or the goal


def program(env) -> tuple[Step, ...]:
    task = env.task
    clearance = task.params.clearance

    def blocked(v: View):
        carry = v.info.carry
        feats = walk_stop.Features(
            robot=v.base_xy, speed=jnp.zeros(()), crosser=walk_stop.crosser_xy(carry, v.t), t=v.t
        )
        return ~walk_stop.passed(feats, carry, clearance + MARGIN) & (v.base_xy[0] < carry.line_x)

    def stop_x(v: View):
        carry = v.info.carry
        return carry.line_x - walk_stop.danger_radius(carry, clearance) - MARGIN

    def drive(v: View, limit):
        """Heading-frame command to the goal: forward up to ``limit``, on the line y = 0, yaw 0."""
        err = geo.to_heading(v.base_yaw, v.info.carry.goal - v.base_xy)
        vx = jnp.clip(SETTLE * err[0], -limit, limit)
        vy = jnp.clip(SETTLE * err[1], -0.2, 0.2)
        wz = jnp.clip(-2.0 * geo.wrap_angle(v.base_yaw), -0.5, 0.5)
        return jnp.stack([vx, vy, wz])

    def walk(v: View):
        gap = stop_x(v) - v.base_xy[0]
        limit = jnp.where(blocked(v), jnp.clip(SETTLE * gap, 0.0, CRUISE), CRUISE)
        at_line = blocked(v) & (gap < 0.04)
        return v.goal(velocity=drive(v, limit), done=at_line | ~blocked(v))

    def wait(v: View):
        return v.goal(mode=WALK, done=~blocked(v))

    def walk_on(v: View):
        at_goal = jnp.linalg.norm(v.info.carry.goal - v.base_xy) < 0.08
        return v.goal(velocity=drive(v, CRUISE), done=at_goal)

    def stand(v: View):
        return v.goal()

    return (
        Step("walk", walk, 1e6),
        Step("wait", wait, 1e6),
        Step("walk_on", walk_on, 1e6),
        Step("stand", stand, 1e6),
    )
