"""The whole-body controller: one policy per skill, switched by the command's mode inside jit.

Each control step the controller picks the active skill from the :class:`Command`'s mode with
``lax.switch``, builds that skill's observation from the physics state (the skill env's own
observation function), runs its policy and composes the action into actuator targets. Physics is
stepped once per control step, whatever the skill, so switching never forks the state.

All skills share one carry (:class:`hexjax.wbc.skills.command.SkillInfo`: last action, command,
phase), so a switch hands the new skill a consistent history. Stand and walk switch at once; the
kneel skill hands over only after it has brought the robot back up (torso height within
``stand_tolerance`` of standing): until then it keeps running with the posture command "stand",
because the stand and walk policies were never trained to get up from a kneel. The stand then
takes over with its reference at the robot's torso height (``rise_reference``,
``TrackingEnv.take_over_low``): it retraces a squat from there to the stand pose rather than
starting straight-legged above a robot still 5 cm low.

A controller may hold a subset of the skills (a robot without a trained kneel, say): a mode
without a skill runs the stand skill (or, without one, the first skill held), and
``WholeBodyController.modes`` says which are real, so that a caller can refuse a task that needs
the others.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Float, Int
from mujoco import mjx

from hexjax.errors import ConfigError, UnknownNameError
from hexjax.wbc.skills.command import KNEEL, MODES, Command, SkillEnv, SkillInfo
from hexjax.wbc.skills.kneel import KneelEnv
from hexjax.wbc.skills.tracking import TrackingEnv

Policy = Callable[[Float[Array, " O"]], Float[Array, " A"]]


@struct.dataclass
class ControllerState:
    info: SkillInfo  # the carry every skill reads (last action, command, phase)
    active: Int[Array, ""]  # index into MODES of the skill driving the robot


class WholeBodyController:
    """Holds one (env, policy) per skill; ``act`` and ``step`` are pure and jit-able."""

    def __init__(
        self,
        envs: Mapping[str, SkillEnv],
        policies: Mapping[str, Policy],
        stand_tolerance: float = 0.05,
        rise_reference: bool = True,
    ):
        unknown = sorted((set(envs) | set(policies)) - set(MODES))
        if unknown:
            raise UnknownNameError("skill", unknown[0], MODES)
        unpaired = sorted(set(envs) ^ set(policies))
        if unpaired:
            raise ConfigError(f"each skill needs both an env and a policy; {unpaired} has one")
        if not envs:
            raise ConfigError(f"the controller needs at least one skill of {list(MODES)}")
        robots = {env.embodiment.name for env in envs.values()}
        if len(robots) != 1:
            raise ConfigError(f"all skills must be of one robot, got {sorted(robots)}")
        self.modes = tuple(m for m in MODES if m in envs)  # the skills held, in MODES order
        self.envs = [envs[m] for m in self.modes]
        self.policies = [policies[m] for m in self.modes]
        self.stand_tolerance = stand_tolerance
        self.rise_reference = rise_reference
        self.physics = self.envs[0]
        fallback = "stand" if "stand" in envs else self.modes[0]
        runs = [m if m in envs else fallback for m in MODES]
        # Per requested mode (index into MODES): the mode that runs; per mode, its branch.
        self._runs = jnp.asarray([MODES.index(m) for m in runs], jnp.int32)
        self._branch = jnp.asarray([self.modes.index(m) for m in runs], jnp.int32)

    @classmethod
    def from_checkpoints(cls, runs: Mapping[str, str | Path], robot: str | None = None):
        """Load one trained run per skill (``{"stand": dir, "walk": dir, "kneel": dir}``, or a
        subset of them)."""
        from hexjax import embodiment
        from hexjax.wbc import checkpoint
        from hexjax.wbc.skills import registry

        envs, policies = {}, {}
        for mode, run in runs.items():
            policy = checkpoint.load_policy(run, robot=robot, skill=mode)
            cfg = checkpoint.from_jsonable(registry.TrainConfig, policy.sidecar["config"])
            emb = embodiment.load(policy.sidecar["robot"])
            robot = robot or emb.name
            motions = registry.load_run_motions(policy.run, emb, mode)
            envs[mode], policies[mode] = registry.make_env(emb, cfg, motions), policy.apply
        return cls(envs, policies)

    @classmethod
    def from_release(cls, folder: str | Path, robot: str | None = None):
        """The skills released in ``folder`` (``ckpts/<robot>``: one sub-folder per skill)."""
        folder = Path(folder)
        runs = {m: folder / m for m in MODES if (folder / m).is_dir()}
        if not runs:
            raise ConfigError(
                f"{folder} holds no skill folder ({', '.join(MODES)}); pass a folder like "
                "ckpts/compact, with one released run per skill (python -m hexjax.release)"
            )
        return cls.from_checkpoints(runs, robot)

    # --- state ---------------------------------------------------------------------------------
    def init(self, command: Command, key: jax.Array) -> ControllerState:
        """A fresh carry for a robot that stands still; the active skill is the command's."""
        env = self.envs[0]
        carry = env._initial_carry(key).replace(command=command, phase=jnp.zeros(()))
        carry = env.follow_command(carry, fresh=True)
        zeros = jnp.zeros(env.action_size)
        info = SkillInfo(
            rng=key,
            step=jnp.zeros((), jnp.int32),
            last_action=zeros,
            action_queue=zeros[None],
            latency=jnp.zeros((), jnp.int32),
            next_push=jnp.full((), jnp.iinfo(jnp.int32).max, jnp.int32),
            nonfinite=jnp.zeros((), bool),
            skill=carry,
            first=carry,
        )
        return ControllerState(info=info, active=self._runs[command.mode])

    def skill_env(self, mode: str) -> SkillEnv | None:
        """The env of the skill serving ``mode`` (stand, walk, kneel), None if none is held."""
        return self.envs[self.modes.index(mode)] if mode in self.modes else None

    def _next_active(self, active: jax.Array, requested: jax.Array, data) -> jax.Array:
        requested = self._runs[requested]
        kneel_env = self.skill_env("kneel")
        if kneel_env is None:
            return requested.astype(jnp.int32)
        standing = jnp.abs(kneel_env.torso_height(data) - kneel_env.stand_height) < (
            self.stand_tolerance
        )
        leaving_kneel = (active == KNEEL) & (requested != KNEEL)
        return jnp.where(leaving_kneel & ~standing, KNEEL, requested).astype(jnp.int32)

    # --- control -------------------------------------------------------------------------------
    def act(
        self, state: ControllerState, data, command: Command, direct: jax.Array | None = None
    ) -> tuple[Float[Array, " nu"], ControllerState]:
        """Actuator targets for ``data`` under ``command``, and the next controller state.

        ``direct``: targets of the hands' and head's joints (``physics.direct_names``), which the
        high level drives; a skill trained with randomised targets for them
        (``CommandConfig.hand_fraction``, ``head_fraction``) sees these as it saw those, the others
        ignore them (the caller puts its own targets for these joints in place of the returned).

        Its matrix products run at the physics env's ``EnvConfig.matmul_precision``, as the
        skill envs' own steps do."""
        with jax.default_matmul_precision(self.physics.config.matmul_precision):
            return self._act(state, data, command, direct)

    def _act(self, state: ControllerState, data, command: Command, direct):
        active = self._next_active(state.active, command.mode, data)
        entering = active != state.active
        info = state.info
        key, key_next = jax.random.split(info.rng)

        def branch(i: int):
            env, policy = self.envs[i], self.policies[i]

            def run(info: SkillInfo):
                skill_command = command
                if isinstance(env, KneelEnv):  # posture: kneel while asked, else get up
                    skill_command = env.posture_command(
                        command, command.mode == KNEEL, info.skill.clip
                    )
                # The skill's own clip for this command; a skill switched to starts it afresh
                # (the carry holds the previous skill's clip, an index into another library).
                skill = info.skill.replace(command=skill_command)
                if direct is not None:
                    skill = skill.replace(direct=jnp.asarray(direct, skill.direct.dtype))
                taken = env.follow_command(skill, fresh=entering)
                if self.rise_reference and isinstance(env, TrackingEnv):
                    # from a kneel: the stand's reference rises from the robot's height
                    low = env.take_over_low(skill, env.torso_height(data))
                    from_kneel = entering & (state.active == KNEEL)
                    taken = jax.tree.map(lambda a, b: jnp.where(from_kneel, a, b), low, taken)
                skill = taken
                # where the skill took over: its base path (the kneel's) is laid from there
                taking_over = entering | (info.step == 0)
                skill = skill.replace(
                    origin=jnp.where(taking_over, env.base_pose(data), skill.origin)
                )
                info = info.replace(skill=skill)
                action = policy(env._observation(data, info))
                applied = env.compose_action(action, info.skill)
                skill = env.advance(info.skill, key, sample=False)
                return env._ctrl(applied), applied, skill

            return run

        branches = [branch(i) for i in range(len(self.modes))]
        ctrl, applied, skill = jax.lax.switch(self._branch[active], branches, info)
        info = info.replace(
            rng=key_next,
            step=info.step + 1,
            last_action=applied,
            skill=skill.replace(prev_action=info.last_action),
        )
        return ctrl, ControllerState(info=info, active=active)

    def step(
        self, state: ControllerState, data: mjx.Data, command: Command, direct=None
    ) -> tuple[mjx.Data, ControllerState]:
        """``act``, then one control period of MJX physics."""
        ctrl, state = self.act(state, data, command, direct)
        return self.physics._physics(data, ctrl), state


__all__ = ["ControllerState", "Policy", "WholeBodyController"]
