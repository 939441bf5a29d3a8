"""Live mode with a trained HEX policy: the hierarchy of ``hexjax.rollout``, one step per tick.

``VLASim`` steps a batch of task envs the way ``hexjax.rollout.rollout`` does, but one control
step at a time so the browser can watch: every ``replan_every`` steps ``rollout.plan_chunk``
samples a chunk for the whole batch (head camera, normalised proprioception, instruction, the
history cache), and each tick ``rollout.execute_step`` blends and executes the next step of it.
Both are the rollout's own functions, so the viewer shows what the evaluation runs.

What the policy returns with each chunk is drawn for the selected env:

* the ghost: the UPP's forecast ``future_states`` (normalised canonical part states) mapped back to
  joint angles (``ghost_qpos``), standing at the robot's current root pose (the UPP predicts
  joints, not the floating base); a slider picks how many steps ahead;
* the hand paths of the chunk: the planned arm and waist targets of every chunk step put through
  C MuJoCo's forward kinematics on the host (``hand_paths``), i.e. where the hands would go if the
  servos tracked the targets exactly;
* the MoE routing of the UPP: top expert and its gate weight per body part and UPP time slot
  (current state, then each forecast step), as the heatmap of ``overlays.RoutingHeatmap``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import viser
from jaxtyping import Float, Int

from hexjax import rollout
from hexjax.data.normalize import NormStats
from hexjax.embodiment import state as part_state
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.sim.tasks.base import TaskEnv
from hexjax.viewer import convert, live, overlays

HAND_SITES = ("left_hand", "right_hand")
PATH_PARTS = ("waist", "left_arm", "right_arm")  # the joints that move the hand sites


def ghost_qpos(
    emb: Embodiment,
    stats: NormStats,
    robot: str,
    future: Float[np.ndarray, "H P Ds"],
    base_qpos: Float[np.ndarray, " nq"],
) -> Float[np.ndarray, "H nq"]:
    """Generalised positions of a UPP forecast: unnormalise with the run's statistics of
    ``robot``, then write each joint part's positions into ``base_qpos`` (which keeps the root
    pose and everything the state does not hold, e.g. the props of a task scene)."""
    future = np.asarray(future, np.float32)
    mask = part_state.layout(emb).state_index >= 0  # (P, Ds) the dims this robot has
    emb_id = np.array([stats.index(robot)])
    values = stats.unnormalize_state(
        future[None], np.broadcast_to(mask, future[None].shape), emb_id
    )
    return convert.state_qpos(emb, values[0], base_qpos)  # (H, nq)


def hand_paths(
    emb: Embodiment, qpos: Float[np.ndarray, " nq"], targets: Float[np.ndarray, "T nu"]
) -> Float[np.ndarray, "2 T 3"]:
    """World positions of the hand sites for each chunk step, the waist and arm joints set to
    their planned targets (the rest of ``qpos`` as given): forward kinematics in C MuJoCo."""
    m = emb.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    joints = [j for part in PATH_PARTS for j in emb.parts[part]]
    adr, act = emb.qpos_adr(joints), emb.actuator_ids(joints)
    sites = [emb.site_id(s) for s in HAND_SITES]
    out = np.empty((len(sites), len(targets), 3), np.float32)
    for t, row in enumerate(np.asarray(targets, np.float64)):
        data.qpos[adr] = row[act]
        mujoco.mj_kinematics(m, data)
        out[:, t] = data.site_xpos[sites]
    return out


def routing_weights(
    expert: Int[np.ndarray, "P S"], weight: Float[np.ndarray, "P S"], num_experts: int
) -> Float[np.ndarray, "S P E"]:
    """Top-1 routing as the (time, part, expert) weights the heatmap reads: the gate weight on
    the chosen expert, the rest shared evenly (so the top share is the gate's own weight)."""
    expert, weight = np.asarray(expert), np.asarray(weight, np.float32)
    rest = (1.0 - weight) / max(num_experts - 1, 1)  # (P, S)
    out = np.repeat(rest[..., None], num_experts, axis=-1)  # (P, S, E)
    np.put_along_axis(out, expert[..., None], weight[..., None], axis=-1)
    return out.transpose(1, 0, 2)


class VLASim:
    """A batch of task envs driven by a HEX policy; ``step`` advances every env one control
    step, planning a new chunk first when the last one's ``replan_every`` steps are spent."""

    skill = False  # the panel's driver flags (LiveSim's interface)

    def __init__(
        self, env: TaskEnv, vla: rollout.VLA, num_envs: int, seed: int = 0, name: str = "VLA"
    ):
        """``name`` labels the policy in the panel (the run folder)."""
        if num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
        vla.check(env)  # camera size, robot, replan period: before anything compiles
        self.env, self.vla, self.num_envs, self.seed, self.name = env, vla, num_envs, seed, name
        self.emb, self.task = env.embodiment, env.task
        cfg = vla.config
        self.replan_every, self.chunk_len = cfg.replan_every, vla.model_config.action.chunk_len
        tokens = rollout.instruction_tokens(vla, env.task.instruction)
        weights = rollout.blend_weights(env, cfg.replan_every, cfg.blend_steps)  # (R, nu)

        def plan(params, state, cache, prev, key):
            policy = dataclasses.replace(vla, params=params)
            return rollout.plan_chunk(env, policy, state, cache, prev, key, tokens, self.chunk_len)

        def execute(state, prev, targets, command, k):
            step = jax.tree.map(lambda x: x[:, k], (targets, command))  # (B, ...) of step k
            return rollout.execute_step(env, state, prev, *step, weights[k][None])

        self._reset = jax.jit(jax.vmap(env.reset))
        self._plan, self._execute = jax.jit(plan), jax.jit(execute)
        self.reset()

    def reset(self) -> None:
        key_reset, self._key_policy = jax.random.split(jax.random.key(self.seed))
        self.state = self._reset(jax.random.split(key_reset, self.num_envs))
        self.cache = self.vla.policy.init_cache(self.num_envs)
        self.prev = self.state.info["task"].ctrl  # (B, nu) last executed targets
        self.plan: rollout.Plan | None = None
        self.plan_qpos: np.ndarray | None = None  # (B, nq) when the plan was made
        self.chunks, self.k, self.t = 0, 0, 0

    def step(self, command=None) -> None:
        """One control step (``command`` is ignored: the policy commands the legs)."""
        if self.plan is None or self.k == self.replan_every:
            key = jax.random.fold_in(self._key_policy, self.chunks)
            self.plan = self._plan(self.vla.params, self.state, self.cache, self.prev, key)
            self.cache = self.plan.output.cache
            self.plan_qpos = np.asarray(self.state.pipeline_state.qpos, np.float64)
            self.chunks, self.k = self.chunks + 1, 0
        self.state, self.prev = self._execute(
            self.state, self.prev, self.plan.targets, self.plan.command, jnp.int32(self.k)
        )
        self.k, self.t = self.k + 1, self.t + 1

    def qpos(self, i: int) -> np.ndarray:
        return np.asarray(self.state.pipeline_state.qpos[i], np.float64)

    def body_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        data = self.state.pipeline_state
        return np.asarray(data.xpos[i]), np.asarray(data.xquat[i])


class VLAPanel(live.LivePanel):
    """The live panel without GUI commands, plus the policy's overlays and their controls."""

    def __init__(self, server: viser.ViserServer, sim: VLASim):
        super().__init__(server, sim, controls=False)
        cfg = sim.vla.model_config
        self.ghost = overlays.GhostRobot(server, sim.emb)
        self.paths = overlays.HandTrajectories(server)
        self.routing = overlays.RoutingHeatmap(server)
        with server.gui.add_folder("Policy"):
            self.show_ghost = server.gui.add_checkbox("ghost (UPP forecast)", cfg.use_upp)
            horizon = cfg.upp.predicted_steps
            self.ahead = server.gui.add_slider("ghost: steps ahead", 1, horizon, 1, horizon)
            self.show_paths = server.gui.add_checkbox("hand paths of the chunk", True)
            self.layer = server.gui.add_dropdown("routing layer", ("in", "out"), initial_value="in")
        self._drawn: tuple | None = None  # (chunk, env, layer, paths on) last drawn

    def tick(self) -> None:
        sim = self.sim
        if not self.paused:
            sim.step()
        i = int(self.env.value)
        self.robot.set_pose(*sim.body_pose(i))
        self.show_task(i)
        self.draw_policy(i)
        done = bool(np.asarray(sim.state.done[i]) > 0)
        self.status.content = (
            f"{self.emb.name}: {sim.name} on {sim.task.name} ({sim.task.variant}); step {sim.t} of "
            f"{sim.env.episode_steps}, chunk {sim.chunks} (replan every {sim.replan_every})"
            + (" - **fell**" if done else "")
        )

    def draw_policy(self, i: int) -> None:
        """Ghost every tick (it follows the root); paths and routing once per chunk and env."""
        sim, plan = self.sim, self.sim.plan
        if plan is None:
            return
        out = plan.output
        if self.show_ghost.value and sim.vla.model_config.use_upp:
            future = np.asarray(out.future_states[i, self.ahead.value - 1])  # (P, Ds)
            qpos = ghost_qpos(sim.emb, sim.vla.stats, sim.task.robot, future[None], sim.qpos(i))
            self.ghost.scene.set_qpos(qpos[0])
            self.ghost.scene.visible = True
        else:
            self.ghost.show_state(None)
        key = (sim.chunks, i, self.layer.value, self.show_paths.value)
        if key == self._drawn:
            return
        self._drawn = key
        paths = hand_paths(sim.emb, sim.plan_qpos[i], np.asarray(plan.targets[i]))
        self.paths.set(paths if self.show_paths.value else None)
        r = out.routing
        expert, weight = (
            (r.moe_in_expert, r.moe_in_weight)
            if self.layer.value == "in"
            else (r.moe_out_expert, r.moe_out_weight)
        )
        e = sim.vla.model_config.upp.moe.num_experts
        self.routing.set(routing_weights(np.asarray(expert[i]), np.asarray(weight[i]), e))


def check_args(ckpt, task: str | None) -> None:
    """Refuse what cannot go with ``--vla`` (before anything loads)."""
    if ckpt is not None:
        raise ConfigError(
            "--vla and --ckpt both name a policy: a VLA run drives the task env itself (its legs "
            "follow the policy's lower-body command); pass one of them"
        )
    if task is None:
        raise ConfigError(
            "--vla needs --task: a HEX policy runs on a simulated task (its instruction and head "
            "camera), e.g. --task mirror_pose"
        )


def load_vla(vla: str | Path | rollout.VLA) -> rollout.VLA:
    """A ``VLA`` as given, or loaded from a ``python -m hexjax.train_vla`` run folder."""
    if isinstance(vla, rollout.VLA):
        return vla
    return rollout.VLA.from_checkpoint(vla)


def make_sim(
    vla: str | Path | rollout.VLA,
    task: str,
    robot: str | None,
    variant: str,
    num_envs: int,
    controllers=None,
) -> VLASim:
    """Load the run, check the robot against its embodiments, build the task env with the
    model's camera and the ``VLASim`` (every refusal raises here, before a server starts)."""
    name = "VLA" if isinstance(vla, rollout.VLA) else f"VLA run {vla}"
    vla = load_vla(vla)
    robot = robot or vla.stats.embodiments[0]
    vla.check_robot(robot)
    env = live.load_task(task, robot, variant, camera=vla.camera(), controllers=controllers)
    return VLASim(env, vla, num_envs, name=name)
