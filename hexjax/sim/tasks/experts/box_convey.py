"""Box-convey expert: squat with the hands wide of the box, close them on its sides (the two-hand
grasp takes it), lift, stand up, turn to the table, walk until the box is over it, squat, bring
the box back over its place and down to the table top, part the hands, stand up.

While the robot rises on trained controllers the arms keep the hands on the box's side walls: left
on their joint targets, the hands drifted 6 cm apart as the compact controllers rose (all 4 envs),
where the two-hand grasp lets go. On the kinematic base the joint targets hold instead: there the
walls' goals, which move with the box the hands carry, set h1_2's hands swinging 0.32-0.45 m
apart about the box's 0.38 m, and the grasp let go as the rise ended (2 of 2 envs). While it
turns and walks the arms are not driven: their targets hold, so the hands (and the box between
them) move with the torso. (Goals about the box's centre there chase its offset from the hands'
midpoint, and the box drifted 0.47 m sideways in a walk; goals about that midpoint made the hands
oscillate against the box walls and drop it.)
"""

from __future__ import annotations

import jax.numpy as jnp

from hexjax.sim.tasks import box_convey, locomotion
from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks.experts.program import Step, View, base_tolerance, settle

WIDE = 0.07  # m outside the box's sides before closing in
LIFT = 0.04  # m the hands raise the box before the robot stands up
YAW_GAIN, MAX_YAW_RATE = 2.0, 1.2  # 1/s, rad/s
WALK_GAIN, MAX_SPEED = 1.5, 0.6  # 1/s, m/s
INSIDE = 0.08  # m from the table centre towards the robot where the box is put down
PLACE_STEP, PLACE_TOL = 0.05, 0.03  # m the hands' goal leads the box by at most; m it is done at
CLEARANCE = 0.01  # m above the table top the box's bottom is let go at
ARRIVE_TOL = (0.02, 0.05)  # m the walk is done at (rigid base, trained controllers)
WALK = box_convey.BoxConvey.stages.index("walk")
WALKING = locomotion.MODES.index("walk")  # leg mode while turning and walking


def program(env) -> tuple[Step, ...]:
    task = env.task
    stand = env._stand_height
    low = stand - box_convey.SQUAT_DROP * task.facts.base_height
    _, half_w, half_z = task.layout()["box_half"]
    both = jnp.ones(2, bool)
    arrive_tol = base_tolerance(env, *ARRIVE_TOL)

    def sides(v: View, out: float):
        """(2, 3) left/right hand goals on the box's +y / -y sides, ``out`` m outside them."""
        y_axis = v.d.xmat[task._box].reshape(3, 3)[:, 1]
        centre = v.d.xpos[task._box]
        return jnp.stack([centre + (half_w + out) * y_axis, centre - (half_w + out) * y_axis])

    def near(v: View, goal, tol):
        return jnp.all(jnp.linalg.norm(v.hands - goal, axis=-1) < tol)

    def torso_z(v: View):
        return v.d.site_xpos[env._torso, 2]

    def squat(v):
        goal = sides(v, WIDE)
        done = near(v, goal, 0.03) & (torso_z(v) < low + 0.02)
        return v.goal(hand=goal, hand_on=both, height=low, done=done)

    def close(v):
        held = v.info.grasp.holder[0] == 2
        return v.goal(hand=sides(v, 0.01), hand_on=both, height=low,
                      done=held & (v.carry.t_phase > 0.3))  # fmt: skip

    def lift(v):
        goal = sides(v, 0.0).at[:, 2].set(v.info.carry.stand_top + half_z + LIFT)
        return v.goal(hand=goal, hand_on=both, height=low, done=near(v, goal, 0.02))

    def rise(v):
        done = torso_z(v) > stand - 0.01
        if env.lower is None:  # kinematic base: the arms' targets hold, the box rises with them
            return v.goal(done=done)
        return v.goal(hand=sides(v, 0.0), hand_on=both, done=done)

    def yaw_rate(v: View):
        err = task.heading_error(task.features(v.d, v.info, v.t), v.info.carry)
        return jnp.clip(YAW_GAIN * err, -MAX_YAW_RATE, MAX_YAW_RATE), err

    def turn(v):
        rate, err = yaw_rate(v)
        velocity = jnp.array([0.0, 0.0, rate])
        return v.goal(velocity=velocity, mode=WALKING, done=jnp.abs(err) < 0.04)

    def place_point(v: View):
        """Where the box is put down: just inside the table's centre, towards the robot."""
        table = v.info.carry.table[:2]
        back = v.base_xy - table
        return table + INSIDE * back / (jnp.linalg.norm(back) + 1e-6)

    def walk(v):
        """Heading-frame velocity that brings the box to its place on the table."""
        box = v.d.xpos[task._box, :2]
        goal = place_point(v)
        vel = geo.to_heading(v.base_yaw, WALK_GAIN * (goal - box))
        vel = geo.clip_norm(vel, MAX_SPEED)
        rate, _ = yaw_rate(v)
        done = jnp.linalg.norm(goal - box) < arrive_tol
        return v.goal(velocity=jnp.concatenate([vel, rate[None]]), mode=WALKING, done=done)

    def lower(v):
        stopped = v.info.carry.stage_done[WALK]
        return v.goal(height=low, done=stopped & (torso_z(v) < low + 0.01))

    def place(v):
        """Squatted, the hands carry the box back over its place and down to just above the
        table top: a squat on trained legs sends the hips back, and the G1 stand's took the box
        0.1 m towards the robot, off the table's edge (2 of 2 envs let it go there)."""
        target = jnp.append(place_point(v), v.info.carry.table[2] + half_z + CLEARANCE)
        err = target - v.d.xpos[task._box]
        lead = geo.clip_norm(err, PLACE_STEP)
        done = jnp.linalg.norm(err) < PLACE_TOL
        return v.goal(hand=v.hands + lead, hand_on=both, height=low, done=done)

    def release(v):
        c, s = jnp.cos(v.base_yaw), jnp.sin(v.base_yaw)
        lateral = jnp.array([-s, c, 0.0])  # the robot's left, in world axes
        goal = v.hands + 0.1 * jnp.stack([lateral, -lateral])
        done = (v.info.grasp.holder[0] < 0) & (v.carry.t_phase > 0.5)
        return v.goal(hand=goal, hand_on=both, height=low, done=done)

    def stand_up(v):
        return v.goal()

    return (
        Step("squat", squat, 3.0),
        Step("close", close, 1.5),
        Step("lift", lift, 1.5),
        Step("rise", rise, 2.0),
        Step("turn", turn, 5.0),
        Step("walk", walk, 8.0),
        # Brake in walk mode (zero velocity) before the squat. Squatting straight out of the
        # walk's last steps, the compact controllers' base lurched forward 0.26 m in 0.5 s and
        # the robot fell (2 of 4); a settle in stand mode fell as often (the stand skill, handed
        # the walk's momentum, ran forward).
        Step("settle", settle(0.6, speed=None, mode=WALKING), 1.0),
        Step("lower", lower, 2.0),
        Step("place", place, 1.5),
        Step("release", release, 1.5),
        Step("stand", stand_up, 1e6),
    )
