"""Bring-and-pack expert: turn around, take the box by its side walls with both hands, lift it,
turn back the same way round, set it on the work table in front, let go by moving the hands
apart, then pack each object with the hand on its side (``pick_place``) into that side of the
box, while the other hand waits over the box.

From the grasp until the box is let go, both hands are driven a little inside its side walls
(``SQUEEZE``), so a held box turns with the torso and the hold survives the sway of a walk's last
steps. The box moves by moving both hands by the box's own position error (the grasp keeps it
rigid between the hands).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from hexjax.sim.tasks import bring_pack as bp
from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks.experts.ik import IKConfig
from hexjax.sim.tasks.experts.pick_place import pick_place, rest
from hexjax.sim.tasks.experts.program import Step, View, base_tolerance, settle

IK = IKConfig()
YAW_RATE = 1.2  # rad/s, the fastest turn commanded
# Both turns go anticlockwise (a full circle in all) while more than LONG_WAY rad is left; an
# overshoot is undone the short way. Under this program's turn, which also steers the base back
# to its start, the released compact walk turned clockwise at about a third of its anticlockwise
# rate (0.36 rad/s against 0.7-1.0, CPU; asked for a turn alone it turns 1.0 rad/s either way):
# when the robot came out of the first turn a little short of pi, the shorter way back was
# clockwise, and holding the box it ran out of time and fell forward as it set the box down
# (43 of 128 episodes fell, none solved).
TURN_WAY = +1
LONG_WAY = 2.0  # rad
# m the box is carried above its resting height: high enough for its floor to clear the upright
# can (0.072 m tall) on the work table while the robot turns back (at 0.07 it hung 8 mm lower)
LIFT = 0.1
OUTSIDE = 0.07  # m beside a side wall before the hands close in
# m inside each side wall that the hands are driven to while they carry the box, turn with it
# and stop. A box hold ends when the hands part by more than the grasp's release gap (0.06 m);
# with the arms left on their joint targets, the compact controllers' walk-to-stand hand-over
# at the end of the turn swung them apart by that much: each of the 6 failures among 24 CPU
# episodes (and one that was solved) dropped the box there, 11-16 cm onto the table, and two of
# them fell as the hands then chased it. Hand sites pass through the (visual) walls, so the
# squeeze costs no force; the held width stays 2 SQUEEZE under the box's.
SQUEEZE = 0.02
# rad of waist pitch (forward) while the box is held. Upright, the compact stand let the pelvis
# pitch forward by 0.1-0.25 rad in the 2-3 s after the turn, with the box at chest height, and
# went over as the box moved out over the table: 5 of 128 CPU episodes fell that way. Leaning
# back 0.1 rad, 5 of 5 of those episodes were solved, and 126 of the 128 (one fell).
CARRY_LEAN = -0.1
# m the hands part beyond the grasp's release gap to let go: enough to release the box, short of
# the objects 0.07 m beside its walls (a 0.1 m sweep pushed a can that had tipped over against the
# wall, and it rolled off the table)
RELEASE_MARGIN = 0.02
SLOT_Y = 0.05  # m: each object's spot, left or right of the box centre
CLEARANCE = 0.03  # m between an object's bottom and the box rim while carried
BOTH = jnp.ones(2, bool)
# 1/s: base velocity per metre of drift from the start while turning (at 2 the compact walk,
# holding the box, kept drifting 0.1 m off and turn_back always ran out of time)
HOLD_GAIN = 5.0
HOLD_SPEED = 0.3  # m/s, the fastest correction
# m above the box centre under which the idle hand is raised while the other one packs: a hand
# left by a wall let the two-hand grasp (which needs only both hands near the walls) take the box
# again. Above it the idle arm keeps its joint targets. A goal that followed the hand across the
# table let the IK's pull to its rest pose swing the arm down and back along the torso; in 3 of 3
# CPU episodes traced on the compact controllers that happened while the other hand carried the
# can 0.11-0.19 m past its slot, where it was dropped beside the box. With the arm left on its
# targets (and an object kept by the hand that holds it, ``arm``), 6 of 7 failed episodes rerun
# were solved.
PARK_DZ = 0.1
# A turn is done this close to its heading and to where it started (program.base_tolerance):
TURN_TOL = (0.03, 0.05)  # rad, (rigid base, trained controllers)
DRIFT_TOL = (0.03, 0.06)  # m


def program(env) -> tuple[Step, ...]:
    task = env.task
    lay = task._lay
    hy = task.box_half[1]
    box_body = task._body[0]
    turn_tol, drift_tol = base_tolerance(env, *TURN_TOL), base_tolerance(env, *DRIFT_TOL)

    def box(v: View):
        return v.d.xpos[box_body]

    def sides(v: View, out: float):
        """(2, 3) left-hand, right-hand grasp points on the box walls, ``out`` m outside them."""
        c = box(v)
        y_axis = v.d.xmat[box_body].reshape(3, 3)[:, 1]
        pts = jnp.stack([c + (hy + out) * y_axis, c - (hy + out) * y_axis])
        lateral = geo.to_heading(v.base_yaw, pts[:, :2] - v.base_xy[None])[:, 1]
        return jnp.where(lateral[0] >= lateral[1], pts, pts[::-1])

    def box_held(v: View):
        return v.info.grasp.holder[0] == 2  # both hands (grasp.GraspState.holder)

    def squeeze(v: View, shift=0.0):
        """Both hands ``SQUEEZE`` inside the walls of the held box (plus ``shift``), wherever the
        box is. A box that is not held (dropped) is not chased: the arms keep their targets."""
        return dict(hand=sides(v, -SQUEEZE) + shift, hand_on=BOTH & box_held(v), lean=CARRY_LEAN)

    def turn(yaw_goal: float, holding: bool = False):
        """Turn on the spot, ``TURN_WAY`` round: a walking controller drifts while it turns, so
        the base is also steered back to where the episode started (the kinematic base never
        drifts). ``holding``: the hands squeeze the box as it turns with them."""

        def fn(v: View):
            err = geo.wrap_angle(yaw_goal - v.base_yaw)
            long_way = (jnp.abs(err) > LONG_WAY) & (err * TURN_WAY < 0)
            err = jnp.where(long_way, err + TURN_WAY * 2 * jnp.pi, err)
            rate = jnp.clip(2.5 * err, -YAW_RATE, YAW_RATE)
            drift = geo.to_heading(v.base_yaw, v.carry.home - v.root_xy)
            step = jnp.clip(HOLD_GAIN * drift, -HOLD_SPEED, HOLD_SPEED)
            done = (jnp.abs(err) < turn_tol) & (jnp.linalg.norm(drift) < drift_tol)
            hands = squeeze(v) if holding else {}
            return v.goal(velocity=jnp.concatenate([step, rate[None]]), done=done, **hands)

        return fn

    def near(v, goal, tol):
        return jnp.all(jnp.linalg.norm(v.hands - goal, axis=-1) < tol)

    def pre(v):
        goal = sides(v, OUTSIDE)
        return v.goal(hand=goal, hand_on=BOTH, grip=jnp.zeros(2), done=near(v, goal, 0.03))

    def close_in(v):
        goal = sides(v, -0.005)
        return v.goal(hand=goal, hand_on=BOTH, done=box_held(v) & (v.carry.t_phase > 0.2))

    def move_box(v, goal, tol):
        """Both hands by the box's position error from their squeeze: the held box goes to
        ``goal``."""
        err = goal - box(v)
        return v.goal(**squeeze(v, err[None]), done=jnp.linalg.norm(err) < tol)

    def hold_still(v):
        return settle()(v).replace(**squeeze(v))

    def lift(v):
        return move_box(v, box(v).at[2].set(lay["box"][2] + LIFT), 0.015)

    def over(v):
        return move_box(v, jnp.asarray(lay["spot"]) + jnp.array([0.0, 0.0, LIFT]), 0.015)

    def lower(v):
        return move_box(v, jnp.asarray(lay["spot"]) + jnp.array([0.0, 0.0, 0.01]), 0.008)

    def let_go(v):
        gap = v.info.grasp.width[0] + env.grasp_spec.config.release_gap + RELEASE_MARGIN
        # Never below the box's resting height: a goal that followed a box pushed into the table
        # (the arms' IK error while parting) pulled it further in, until it fell through.
        goal = sides(v, 0.5 * gap - hy)
        goal = goal.at[:, 2].set(jnp.maximum(goal[:, 2], lay["spot"][2]))
        free = v.info.grasp.holder[0] < 0
        return v.goal(hand=goal, hand_on=BOTH, done=free & near(v, goal, 0.02))

    def raise_hands(v):
        goal = v.hands.at[:, 2].set(box(v)[2] + bp.BOX_HZ + 0.06)
        return v.goal(hand=goal, hand_on=BOTH, done=near(v, goal, 0.02))

    steps = [
        Step("turn_around", turn(jnp.pi), 6.0),  # a walking controller turns slower
        Step("box_pre", pre, 3.0),
        Step("box_close", close_in, 1.5),
        Step("box_lift", lift, 1.5),
        Step("turn_back", turn(0.0, holding=True), 6.0),
        Step("settle", hold_still, 1.0),  # the held box swung with a walk's last steps
        Step("box_over", over, 2.5),
        Step("box_lower", lower, 1.5),
        Step("box_release", let_go, 1.5),
        Step("hands_up", raise_hands, 1.0),
    ]

    def park_idle(fn, arm):
        """``fn``'s goal, with the hand other than ``arm(v)`` raised while it is under
        ``PARK_DZ`` over the box, and left on its joint targets above that."""

        def wrapped(v: View):
            g = fn(v)
            idle = jnp.arange(2) != arm(v)
            floor = box(v)[2] + PARK_DZ
            low = idle & (v.hands[:, 2] < floor)
            lifted = v.hands.at[:, 2].set(floor + 0.02)
            return g.replace(
                hand=jnp.where(low[:, None], lifted, g.hand),
                hand_on=jnp.where(idle, low, g.hand_on),
            )

        return wrapped

    for k, (name, *_rest) in enumerate(bp.OBJECTS):
        index = k + 1  # grasp object index (the box is 0)
        half = float(bp.HALF_HEIGHT[k])

        def arm(v: View, index=index):
            """The hand holding the object, else the one on its side (an object carried across
            the torso's midline stays with its hand)."""
            obj = v.d.xpos[task._body[index]]
            lateral = geo.to_heading(v.base_yaw, obj[:2] - v.base_xy)[1]
            holder = v.info.grasp.holder[index]
            return jnp.where(holder >= 0, holder, jnp.where(lateral >= 0, 0, 1))

        def target(v: View, arm=arm, half=half):
            c = box(v)
            y = jnp.where(arm(v) == 0, SLOT_Y, -SLOT_Y)
            return c + jnp.array([0.0, 0.0, 2 * bp.WALL - bp.BOX_HZ + half]).at[1].add(y)

        def carry_z(v: View, half=half):
            return box(v)[2] + bp.BOX_HZ + half + CLEARANCE

        picks = pick_place(name, index, arm, target, carry_z)
        steps += [dataclasses.replace(p, fn=park_idle(p.fn, arm)) for p in picks]
    return (*steps, Step("rest", rest, 1e6))
