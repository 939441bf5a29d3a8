"""Scripted experts: one program per task (``experts/<task module>.py``), run by ``program``.

    env = registry.make_env("pour", "compact")
    expert = experts.make(env)
    final, records = experts.rollout(env, expert, key, n_envs=64)

Arm motion is JAX damped-least-squares IK (``ik``), batched with the envs; legs and base follow
the program's leg command through ``hexjax.sim.tasks.locomotion`` (kinematic until the WBC skills
are trained).
"""

from __future__ import annotations

import importlib

from hexjax.sim.tasks.experts.ik import ArmIK, IKConfig
from hexjax.sim.tasks.experts.program import (
    ExpertCarry,
    Goal,
    ScriptedExpert,
    Step,
    View,
    rollout,
    success_rate,
)


def make(env, ik: IKConfig | None = None) -> ScriptedExpert:
    """The scripted expert of ``env``'s task (``ik`` overrides the program's own IK settings)."""
    from hexjax.sim.tasks import registry

    module = importlib.import_module(f"{__name__}.{registry.entry(env.task.name).module}")
    return ScriptedExpert(env, module.program(env), ik or getattr(module, "IK", None))


__all__ = [
    "ArmIK",
    "ExpertCarry",
    "Goal",
    "IKConfig",
    "ScriptedExpert",
    "Step",
    "View",
    "make",
    "rollout",
    "success_rate",
]
