"""One-hand pick-and-place as a run of program steps, shared by the sorting and packing experts.

``pick_place`` returns eight ``Step``s that move one loose object with one gripper:

1. ``above``: the open hand goes over the object;
2. ``down``: the hand site goes to ``grasp_dz`` above the object's centre (within the assisted
   grasp's radius, so the fingers never need to reach below the table);
3. ``close``: the fingers close; the step ends once the grasp has taken the object;
4. ``lift``: the *object* (IK on the hand site plus the current hand-to-object offset) rises to
   ``carry_z``, which clears the container's rim;
5. ``over``: it travels at that height until its centre is over the target;
6. ``lower``: it goes down to ``drop`` above its resting pose in the target;
7. ``release``: the fingers open and the object falls the last ``drop`` metres;
8. ``up``: the open hand rises clear of the rim before the next item.

Everything a step needs that depends on the episode (the object's pose, the target, which arm)
is a function of the ``View``: the target follows a container that was itself carried, and the
arm may be chosen per environment.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from hexjax.sim.tasks.experts.program import Step, View

GRASP_DZ = 0.02  # m the hand site stays above the object's centre while grasping
ABOVE = 0.08  # m above the object before the hand comes down
DROP = 0.012  # m above the resting pose where the gripper lets go

Point = Callable[[View], jnp.ndarray]


def pick_place(
    name: str,
    index: int,
    arm: Callable[[View], jnp.ndarray],
    target: Point,
    carry_z: Callable[[View], jnp.ndarray],
) -> tuple[Step, ...]:
    """Steps that move grasp object ``index`` (in ``task.grasp_objects``) with hand ``arm(v)``
    (0 left, 1 right) so that its centre rests at ``target(v)``, carried at height ``carry_z``."""

    def obj(v: View):
        return v.d.xpos[v.env.grasp_spec.body[index]]

    def on(v: View):
        return jnp.arange(2) == arm(v)

    def hand(v: View):
        return v.hands[arm(v)]

    def held(v: View):
        return v.info.grasp.holder[index] == arm(v)

    def grip(v: View, closed: float):
        return jnp.where(on(v), closed, v.carry.grip)

    def hand_to(v: View, goal, **kw):
        return v.goal(hand=jnp.where(on(v)[:, None], goal[None], v.hands), hand_on=on(v), **kw)

    def object_to(v: View, goal, **kw):
        """Drive the held object's centre (hand site + offset) to ``goal``."""
        offset = jnp.where(on(v)[:, None], (obj(v) - hand(v))[None], 0.0)
        return hand_to(v, goal, offset=offset, **kw)

    up = jnp.array([0.0, 0.0, 1.0])

    def above(v):
        goal = obj(v) + ABOVE * up
        near = jnp.linalg.norm(hand(v) - goal) < 0.03
        return hand_to(v, goal, grip=grip(v, 0.0), done=near)

    def down(v):
        goal = obj(v) + GRASP_DZ * up
        return hand_to(v, goal, done=jnp.linalg.norm(hand(v) - goal) < 0.012)

    def close(v):
        goal = obj(v) + GRASP_DZ * up
        return hand_to(v, goal, grip=grip(v, 1.0), done=held(v) & (v.carry.t_phase > 0.15))

    def lift(v):
        goal = obj(v).at[2].set(carry_z(v))
        return object_to(v, goal, done=jnp.abs(obj(v)[2] - carry_z(v)) < 0.02)

    def over(v):
        goal = target(v).at[2].set(carry_z(v))
        return object_to(v, goal, done=jnp.linalg.norm(obj(v) - goal) < 0.012)

    def lower(v):
        goal = target(v) + DROP * up
        return object_to(v, goal, done=jnp.linalg.norm(obj(v) - goal) < 0.012)

    def release(v):
        g = hand_to(v, hand(v), grip=grip(v, 0.0))
        return g.replace(done=~held(v) & (v.carry.t_phase > 0.3))

    def rise(v):
        goal = hand(v).at[2].set(carry_z(v) + GRASP_DZ + 0.02)
        return hand_to(v, goal, done=jnp.abs(hand(v)[2] - goal[2]) < 0.02)

    return (
        Step(f"{name}_above", above, 2.5),
        Step(f"{name}_down", down, 1.5),
        Step(f"{name}_close", close, 1.0),
        Step(f"{name}_lift", lift, 1.5),
        Step(f"{name}_over", over, 2.5),
        Step(f"{name}_lower", lower, 1.5),
        Step(f"{name}_release", release, 1.0),
        Step(f"{name}_up", rise, 1.0),
    )


def rest(v: View):
    """The last step: hold everything where it is for the rest of the episode."""
    return v.goal(grip=jnp.zeros(2))


__all__ = ["ABOVE", "DROP", "GRASP_DZ", "pick_place", "rest"]
