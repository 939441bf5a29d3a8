"""Kneel-pick expert: kneel, then lean; per block (right hand first, then left): from behind
the block, in to it, close, lift, over the box, open, back; finally stand up.

The robot goes down upright and looking ahead, and leans and looks down only once it is down: on
the compact kneel trained from its stand (60 M steps), leaning 0.4 rad and looking down 0.7 rad on
the way down turned the base 0.7 rad left within 2 s, which took the left block out of the left
hand's reach (0 of 4 episodes); going down upright it turned about 0.2 rad.

The fingers stay at the stand pose on the way down and open only for the first pregrasp: a
trained kneel observes its fingers with the rest of the body, and on the released compact kneel
(70 M steps) fingers held open from the first step made it step back 1.7 m and fall in 4 of 4
episodes, where fingers at the stand pose fell in none.

Goals read the blocks' live poses, so a block that jumps (dynamic variant) is followed: the hand
keeps chasing it with the fingers closed until the assisted grasp takes it.
"""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import grasp, locomotion
from hexjax.sim.tasks.experts.program import Step, View

LEAN = 0.4  # rad of waist pitch while kneeling (brings the shoulders over the stool)
BEHIND = jnp.array([-0.07, 0.0, 0.03])  # pregrasp, relative to the block
LIFT = 0.12  # m above the block's start
ABOVE_BOX = 0.1  # m from the box floor to the hand when letting go
KNEEL = locomotion.MODES.index("kneel")


def program(env) -> tuple[Step, ...]:
    task = env.task
    legs = env.locomotion.legs
    depth = 0.95 * 0.6 * (legs["l1"] + legs["l2"])  # the deepest squat locomotion bends into
    low = env._stand_height - depth
    # A trained kneel goes down its own clip (3 s on compact) to its own height: the pick starts
    # once the torso is there, not while it is still on the way down.
    kneel_env = env.lower.controller.skill_env("kneel") if env.lower is not None else None
    down_to = low if kneel_env is None else max(low, kneel_env.kneel_height)
    rest = grasp.grip_fraction(env.grasp_spec, env._default_ctrl)  # fingers at the stand pose

    def down(v: View, **kw):
        return v.goal(**{"height": low, "lean": LEAN, "mode": KNEEL} | kw)

    def one(v: View, hand: int, goal, **kw):
        on = jnp.arange(2) == hand
        return down(v, hand=v.hands.at[hand].set(goal), hand_on=on, **kw)

    def near(v: View, hand: int, goal, tol):
        return jnp.linalg.norm(v.hands[hand] - goal) < tol

    def kneel(v: View):
        torso = v.d.site_xpos[env._torso, 2]
        done = (torso < down_to + 0.02) & (v.carry.t_phase > 0.5)
        return down(v, grip=rest, lean=0.0, head_pitch=0.0, done=done)

    def pick(i: int) -> tuple[Step, ...]:
        hand = 1 - i  # block 0 lies on the right
        side = -1.0 if hand == 1 else 1.0

        def block(v):
            return v.d.xpos[task._body[i]]

        def grip(closed):
            return jnp.zeros(2).at[hand].set(closed)

        def pregrasp(v):
            goal = block(v) + BEHIND
            return one(v, hand, goal, grip=grip(0.0), done=near(v, hand, goal, 0.025))

        def approach(v):
            goal = block(v)
            return one(v, hand, goal, done=near(v, hand, goal, 0.015))

        def close(v):
            held = v.info.grasp.holder[i] == hand
            return one(v, hand, block(v), grip=grip(1.0), done=held & (v.carry.t_phase > 0.2))

        def lift(v):
            goal = block(v).at[2].set(v.info.carry.start[i, 2] + LIFT)
            return one(v, hand, goal, done=near(v, hand, goal, 0.03))

        def over_box(v):
            goal = v.info.carry.box + jnp.array([0.0, side * 0.025, ABOVE_BOX])
            return one(v, hand, goal, done=near(v, hand, goal, 0.02))

        def release(v):
            goal = v.info.carry.box + jnp.array([0.0, side * 0.025, ABOVE_BOX])
            return one(v, hand, goal, grip=grip(0.0), done=v.carry.t_phase > 0.4)

        def retract(v):
            goal = v.info.carry.box + jnp.array([-0.12, side * 0.15, ABOVE_BOX + 0.05])
            return one(v, hand, goal, done=near(v, hand, goal, 0.04))

        return (
            Step(f"pregrasp_{i}", pregrasp, 2.5),
            Step(f"approach_{i}", approach, 1.5),
            Step(f"close_{i}", close, 1.5),
            Step(f"lift_{i}", lift, 1.5),
            Step(f"over_box_{i}", over_box, 2.0),
            Step(f"release_{i}", release, 1.0),
            Step(f"retract_{i}", retract, 1.0),
        )

    def stand(v: View):
        return v.goal(grip=jnp.zeros(2))

    steps = [Step("kneel", kneel, 4.0)]
    for i in range(len(task.grasp_objects)):
        steps += pick(i)
    return (*steps, Step("stand", stand, 1e6))
