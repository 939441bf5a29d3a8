"""Pour expert (right hand): grasp the bottle from behind, lift it upright, wait for the
pointing, bring the mouth over the pointed cup, tilt the bottle (orientation IK), hold, right it.

The hand's orientation goal is the one that puts the held bottle at the wanted orientation
(upright, or turned about the world x axis), from the grasp's bottle-in-hand pose.
"""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks.experts.ik import IKConfig
from hexjax.sim.tasks.experts.program import Step, View

# The arm servos are lightly damped (damping ratio ~0.15 on ``wheeled``): at the default IK gain
# the integrated targets make the arm ring by +-4 cm and +-10 deg around a still goal, which swings
# the tilted bottle's mouth towards a neighbouring cup. A lower gain with a larger error clip
# keeps the hand's speed on long moves and stops the ringing near the goal.
IK = IKConfig(gain=0.15, max_error=0.045, max_rot_error=0.25)

TILT = 1.75  # rad the bottle turns about the world x axis (its mouth goes to +y)
TILT_S = 0.8  # s to reach the full tilt
LIFT = 0.12  # m above the grasp height
ABOVE_CUP = 0.07  # m from the cup top to the mouth while pouring


def _right(v: View, goal, **kw):
    hand = v.hands.at[1].set(goal)
    return v.goal(hand=hand, hand_on=jnp.array([False, True]), **kw)


def program(env) -> tuple[Step, ...]:
    task = env.task

    def bottle(v: View):
        return v.d.xpos[task._bottle]

    def near(v: View, goal, tol):
        return jnp.linalg.norm(v.hands[1] - goal) < tol

    def hand_rot(v: View, tilt):
        """Hand orientation that holds the bottle turned by ``tilt`` about world -x."""
        half = -0.5 * tilt
        want = jnp.array([jnp.cos(half), jnp.sin(half), 0.0, 0.0])
        rel = v.info.grasp.rel_quat[0]  # bottle in the hand frame
        return jnp.tile(geo.quat_mul(want, geo.quat_conj(rel)), (2, 1))

    def pregrasp(v):
        goal = bottle(v) + jnp.array([-0.09, 0.0, 0.03])
        return _right(v, goal, grip=jnp.zeros(2), done=near(v, goal, 0.03))

    def approach(v):
        goal = bottle(v)
        return _right(v, goal, done=near(v, goal, 0.02))

    def close(v):
        held = v.info.grasp.holder[0] == 1
        return _right(v, bottle(v), grip=jnp.array([0.0, 1.0]), done=held & (v.carry.t_phase > 0.2))

    def lift(v):
        goal = jnp.asarray(task._lay["bottle"]) + jnp.array([0.0, 0.0, LIFT])
        done = near(v, goal, 0.03) & (v.t > v.info.carry.point_t)
        return _right(v, goal, rot=hand_rot(v, 0.0), rot_on=jnp.array([False, True]), done=done)

    def over_cup(v, tilt):
        carry = v.info.carry
        mouth = v.d.site_xpos[task._mouth]
        goal_mouth = carry.cups[carry.target] + jnp.array([0.0, 0.0, ABOVE_CUP])
        offset = jnp.zeros((2, 3)).at[1].set(mouth - v.hands[1])
        hand = v.hands.at[1].set(goal_mouth)
        close_enough = jnp.linalg.norm(mouth[:2] - goal_mouth[:2]) < 0.015
        return v.goal(hand=hand, hand_on=jnp.array([False, True]), offset=offset,
                      rot=hand_rot(v, tilt), rot_on=jnp.array([False, True]),
                      done=close_enough)  # fmt: skip

    def move(v):
        return over_cup(v, 0.0)

    def tilt(v):
        g = over_cup(v, TILT * jnp.minimum(1.0, v.carry.t_phase / TILT_S))
        return g.replace(done=v.info.carry.poured >= task.params.pour_s + 0.2)

    def untilt(v):
        return over_cup(v, 0.0).replace(done=jnp.zeros((), bool))

    return (
        Step("pregrasp", pregrasp, 2.5),
        Step("approach", approach, 1.5),
        Step("close", close, 1.0),
        Step("lift", lift, 4.0),
        Step("move", move, 2.5),
        Step("tilt", tilt, 3.5),
        Step("untilt", untilt, 1e6),
    )
