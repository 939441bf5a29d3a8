"""Human-assistant expert: take the box with both hands, lift it, step back, follow the person to
the second table, stand square to it, lower the box onto it, part the hands and step back.

The held box keeps its pose relative to the frame between the hands (``grasp``), so moving both
hands by the same vector moves the box by that vector: every carrying step asks for a box
position and sends both hands there by the box's error, plus a correction that keeps the hands
as far apart as when the grasp started (wider would release the box). Following: the robot walks
to the place pose at the second table (privileged: the table's pose), but no closer than
``FOLLOW_GAP`` to the person until the person has stopped.
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import human_assistant as ha
from hexjax.sim.tasks.experts.program import Step, View, base_tolerance

PREGRASP = 0.08  # m outside the box's sides before closing in
LIFT = 0.10  # m the box rises off the first table
PULL = 0.04  # m the lifted box comes towards the body
PLACE_IN = 0.08  # m from the second table's centre towards the robot, where the box goes
FOLLOW_GAP = 1.0  # m kept to the walking person
WALK = 0.6  # m/s
# Arrival at the place pose (program.base_tolerance), never slower than a walk still steps:
ARRIVE_TOL = (0.03, 0.06)  # m, (rigid base, trained controllers)
ARRIVE_YAW = (0.05, 0.1)  # rad
CREEP = 0.08  # m/s, the slowest approach speed (above actions.WALK_SPEED)
TURN = 1.0  # rad/s
PART = 0.1  # m each hand moves out to release the box


def _start_torso(env) -> np.ndarray:
    m, emb = env.embodiment.mj_model, env.embodiment
    data = mujoco.MjData(m)
    data.qpos[:] = emb.default_qpos
    mujoco.mj_kinematics(m, data)
    return np.array(data.site_xpos[emb.site_id("torso"), :2])


def program(env) -> tuple[Step, ...]:
    task = env.task
    lay = task.layout()
    hw = task.box_half[1]
    rest = lay["box"]
    torso0 = _start_torso(env)
    arrive_tol, arrive_yaw = base_tolerance(env, *ARRIVE_TOL), base_tolerance(env, *ARRIVE_YAW)
    # Box carried in the torso's heading frame: (forward, left, world height).
    carry_local = jnp.array([rest[0] - torso0[0] - PULL, -torso0[1], rest[2] + LIFT])

    def box(v: View):
        return v.d.xpos[task._box]

    def sides(v: View):
        """(2, 3) left and right side points of the box (its +y side for the left hand)."""
        y_axis = v.d.xmat[task._box].reshape(3, 3)[:, 1]
        return box(v)[None] + jnp.stack([y_axis, -y_axis]) * hw, y_axis

    def hands_to(v: View, goal, **kw):
        return v.goal(hand=goal, hand_on=jnp.ones(2, bool), **kw)

    def move_box(v: View, box_goal, **kw):
        """Both hands by the box's error; the gap between them held at the grasp's."""
        delta = box_goal - box(v)
        hands = v.hands
        apart = hands[0] - hands[1]
        gap = jnp.linalg.norm(apart)
        squeeze = 0.5 * (gap - v.info.grasp.width[0]) * apart / jnp.maximum(gap, 1e-6)
        goal = hands + delta[None] - jnp.stack([squeeze, -squeeze])
        done = jnp.linalg.norm(delta) < kw.pop("tol", 0.02)
        return hands_to(v, goal, done=done, **kw)

    def carried(v: View):
        xy = v.base_xy + geo.from_heading(v.base_yaw, carry_local[:2])
        return jnp.append(xy, carry_local[2])

    def held(v: View):
        return v.info.grasp.holder[0] == 2

    # --- grasp ---------------------------------------------------------------------------------
    def reach(v: View):
        points, y_axis = sides(v)
        goal = points + jnp.stack([y_axis, -y_axis]) * PREGRASP
        done = jnp.all(jnp.linalg.norm(v.hands - goal, axis=-1) < 0.03)
        return hands_to(v, goal, done=done)

    def close_in(v: View):
        points, _ = sides(v)
        return hands_to(v, points, done=held(v) & (v.carry.t_phase > 0.1))

    def lift(v: View):
        return move_box(v, carried(v), tol=0.03)

    def back_off(v: View):
        return move_box(v, carried(v), velocity=jnp.array([-0.3, 0.0, 0.0])).replace(
            done=jnp.zeros((), bool)
        )

    # --- follow and place ----------------------------------------------------------------------
    def place_box(v: View):
        table = v.info.carry.table
        u = jnp.stack([jnp.cos(table[2]), jnp.sin(table[2])])
        return table[:2] - PLACE_IN * u

    def place_pose(v: View):
        """Torso xy that puts the carried box over its place, squarely facing the table."""
        yaw = v.info.carry.table[2]
        return place_box(v) - geo.from_heading(yaw, carry_local[:2]), yaw

    def follow(v: View):
        carry = v.info.carry
        target, yaw_goal = place_pose(v)
        err = target - v.base_xy
        dist = jnp.linalg.norm(err)
        far = dist > 0.5
        heading = jnp.where(far, jnp.arctan2(err[1], err[0]), yaw_goal)
        yaw_err = geo.wrap_angle(heading - v.base_yaw)
        person, _, _ = ha.person_pose(carry, v.t)
        arrived = v.t >= ha.arrival_time(carry)
        gap = jnp.linalg.norm(person - v.base_xy) - FOLLOW_GAP
        limit = jnp.where(arrived, WALK, jnp.clip(0.8 * gap, 0.0, WALK))
        speed = jnp.minimum(limit, jnp.maximum(1.2 * dist, CREEP))
        facing = jnp.where(far, jnp.clip(jnp.cos(yaw_err), 0.0, 1.0) ** 4, 1.0)
        local = geo.to_heading(v.base_yaw, err) / jnp.maximum(dist, 1e-6) * speed * facing
        velocity = jnp.append(local, jnp.clip(2.0 * yaw_err, -TURN, TURN))
        done = arrived & (dist < arrive_tol) & (jnp.abs(yaw_err) < arrive_yaw)
        g = move_box(v, carried(v), velocity=velocity, head_pitch=0.15)
        return g.replace(done=done)

    def lower(v: View):
        goal = jnp.append(place_box(v), lay["top"] + ha.BOX_HALF_Z + 0.01)
        return move_box(v, goal, tol=0.015)

    def release(v: View):
        apart = v.hands[0] - v.hands[1]
        out = apart / jnp.maximum(jnp.linalg.norm(apart), 1e-6) * PART
        goal = v.hands + jnp.stack([out, -out]) + jnp.array([0.0, 0.0, 0.02])
        return hands_to(v, goal, done=~held(v) & (v.carry.t_phase > 0.3))

    def retreat(v: View):
        return v.goal(velocity=jnp.array([-0.25, 0.0, 0.0]))

    def stand(v: View):
        return v.goal(head_pitch=0.45)

    return (
        Step("reach", reach, 2.5),
        Step("close_in", close_in, 1.5),
        Step("lift", lift, 2.0),
        Step("back_off", back_off, 1.0),
        Step("follow", follow, 12.0),
        Step("lower", lower, 2.0),
        Step("release", release, 1.0),
        Step("retreat", retreat, 1.0),
        Step("stand", stand, 1e6),
    )
