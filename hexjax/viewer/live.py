"""Live mode: a batch of MJX envs stepped in real time, one shown, driven from the browser.

Two drivers share one loop (``LiveSim``):

* the base env (``HumanoidEnv``) with a policy that holds the stand pose (zero action = PD targets
  at the stand keyframe). The arm gizmos still work: their targets are solved to arm joint angles
  (``arm_ik``) and sent as the arm actions, so a person can pose the arms with no checkpoint.
* a trained skill (``--ckpt RUN``, loaded by ``hexjax.wbc.checkpoint.load_policy``): the skill env
  is rebuilt from the run's sidecar and the GUI command (mode, base velocity, arm targets) is
  written into its carry every step (``with_command``), in place of the training schedule.
* a simulated task (``--task NAME [--variant V]``, from ``hexjax.sim.tasks.registry``): the task's
  ``TaskEnv`` (props, tables, mannequins in the scene) stepped through ``step_targets``: the arms
  hold the stand pose or the gizmo targets, and the GUI mode and velocity become the
  ``LegCommand`` of the task's legs: the kinematic base, or with ``--controllers ckpts/<robot>``
  the released whole-body controllers. The panel shows the task's instruction, current stage and
  success.
* a trained HEX policy (``--vla RUN --task NAME``): ``hexjax.viewer.live_vla`` steps the task env
  through the hierarchy of ``hexjax.rollout`` (a chunk every ``replan_every`` steps) and draws the
  policy's output: the UPP's forecast as a ghost, the chunk's hand paths, the MoE routing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import viser
from jaxtyping import Array, Float

from hexjax import embodiment as hemb
from hexjax.errors import ConfigError
from hexjax.sim.env import HumanoidEnv
from hexjax.viewer import app, overlays

Policy = Callable[[Float[Array, "B O"]], Float[Array, "B A"]]
ARM_SIDES = (("left_hand", "left_arm"), ("right_hand", "right_arm"))
_NEVER = np.iinfo(np.int32).max  # a resample step that never comes
KNEEL_DROP = 0.35  # task envs: kneel mode lowers the torso by this fraction of standing height


def task_text(instruction: str, stage: str, success: bool) -> str:
    """The panel's markdown for a task: its instruction, current stage and success."""
    done = "**yes**" if success else "not yet"
    return f"**task:** {instruction}\n\n**stage:** {stage}\n\n**success:** {done}"


def stage_name(stages: tuple[str, ...] | list[str], index: int) -> str:
    """``stages[index]``, or the bare index when the task reports one it does not name."""
    return stages[index] if 0 <= index < len(stages) else f"stage {index}"


def arm_ik(
    emb: hemb.Embodiment,
    qpos: Float[np.ndarray, " nq"],
    site_role: str,
    target: Float[np.ndarray, " 3"],
    joints: tuple[str, ...],
    iterations: int = 30,
    damping: float = 0.05,
) -> Float[np.ndarray, " J"]:
    """Joint angles of ``joints`` that bring a site to ``target`` (damped least squares).

    Damping keeps the step bounded when the target is out of reach (the arm then points at it);
    angles are clipped to the joint ranges after every step. Runs on the C model, off the jit
    path, once per gizmo move.
    """
    m = emb.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    site = emb.site_id(site_role)
    qadr, dadr = emb.qpos_adr(joints), emb.dof_adr(joints)
    jids = [emb.id(mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    lo, hi = m.jnt_range[jids].T
    limited = m.jnt_limited[jids].astype(bool)
    jac = np.zeros((3, m.nv))
    for _ in range(iterations):
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        err = np.asarray(target, float) - data.site_xpos[site]
        if np.linalg.norm(err) < 1e-4:
            break
        mujoco.mj_jacSite(m, data, jac, None, site)
        jj = jac[:, dadr]  # (3, J)
        step = jj.T @ np.linalg.solve(jj @ jj.T + damping**2 * np.eye(3), err)
        q = data.qpos[qadr] + step
        data.qpos[qadr] = np.where(limited, np.clip(q, lo, hi), q)
    return data.qpos[qadr].copy()


def arm_actions(
    emb: hemb.Embodiment, action_scale: float, side: str, angles: Float[np.ndarray, " J"]
) -> tuple[np.ndarray, np.ndarray]:
    """(actuator ids, actions) that put the base env's PD targets of an arm at ``angles``.

    The base env maps an action ``a`` to the target ``stand + action_scale * a`` (clipped to
    [-1, 1]), so this is its inverse; targets beyond that reach saturate.
    """
    ids = emb.actuator_ids(emb.parts[side])
    return ids, np.clip((np.asarray(angles) - emb.default_ctrl[ids]) / action_scale, -1.0, 1.0)


def site_position(emb: hemb.Embodiment, qpos: np.ndarray, role: str) -> np.ndarray:
    data = mujoco.MjData(emb.mj_model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(emb.mj_model, data)
    return data.site_xpos[emb.site_id(role)].copy()


def with_command(state, command):
    """``state`` with the skill carry told to follow ``command`` (batched) and never resample."""
    info = state.info["env"]
    carry = info.skill
    carry = carry.replace(
        command=command,
        command_next=jnp.full_like(carry.command_next, _NEVER),
        upper_from=command.upper,
        upper_to=command.upper,
        upper_start=carry.t,
        upper_arrive=carry.t,
        upper_next=jnp.full_like(carry.upper_next, _NEVER),
    )
    return state.replace(info={**state.info, "env": info.replace(skill=carry)})


class LiveSim:
    """A jitted batch of ``num_envs`` envs and a policy; ``step`` advances all of them once."""

    def __init__(self, env: HumanoidEnv, policy: Policy | None, num_envs: int, seed: int = 0):
        if num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
        self.env, self.num_envs, self.seed = env, num_envs, seed
        self.emb = env.embodiment
        self.skill = hasattr(env, "command_obs")  # a SkillEnv takes a Command
        self.task = getattr(env, "task", None)  # a TaskEnv runs a hexjax.sim.tasks Task
        if self.task is not None and policy is not None:
            raise ConfigError(
                "a task env takes no policy in live mode yet (a skill checkpoint is not "
                "applicable to --task)"
            )
        self.arm_actions = np.zeros(env.action_size, np.float32)  # base env: arm targets
        self.targets = np.asarray(self.emb.default_ctrl, np.float32).copy()  # task: absolute
        self.leg = (0, (0.0, 0.0, 0.0))  # task: (mode index, velocity) of the LegCommand
        if policy is None:
            policy = self._hold_stand
        self._reset = jax.jit(jax.vmap(env.reset))

        def step(state, extra):
            action = policy(state.obs) + extra  # (B, A)
            return jax.vmap(env.step)(state, action)

        def step_task(state, targets, leg):
            from hexjax.sim.tasks.base import TaskAction

            act = TaskAction(targets, leg)
            return jax.vmap(env.step_targets, in_axes=(0, None))(state, act)

        self._step = jax.jit(step_task if self.task is not None else step)
        self.reset()

    def _hold_stand(self, obs: Float[Array, "B O"]) -> Float[Array, "B A"]:
        return jnp.zeros((obs.shape[0], self.env.action_size))

    def reset(self) -> None:
        self.state = self._reset(jax.random.split(jax.random.PRNGKey(self.seed), self.num_envs))

    def leg_command(self):
        """The task env's ``LegCommand`` from ``self.leg`` (kneel lowers the torso)."""
        from hexjax.sim.tasks import locomotion

        mode, velocity = self.leg
        height = self.env._stand_height * (1.0 - KNEEL_DROP * (mode == 2))
        return locomotion.command(mode, jnp.asarray(velocity, jnp.float32), height)

    def step(self, command=None) -> None:
        state = self.state
        if self.task is not None:
            self.state = self._step(state, jnp.asarray(self.targets), self.leg_command())
            return
        if self.skill and command is not None:
            batched = jax.tree.map(
                lambda x: jnp.broadcast_to(x, (self.num_envs, *x.shape)), command
            )
            state = with_command(state, batched)
        extra = jnp.broadcast_to(
            jnp.asarray(self.arm_actions), (self.num_envs, self.env.action_size)
        )
        self.state = self._step(state, extra if not self.skill else jnp.zeros_like(extra))

    def qpos(self, i: int) -> np.ndarray:
        return np.asarray(self.state.pipeline_state.qpos[i], np.float64)

    def body_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        data = self.state.pipeline_state
        return np.asarray(data.xpos[i]), np.asarray(data.xquat[i])

    def set_arm_targets(self, side: str, angles: np.ndarray) -> None:
        """Arm joint targets (rad) of every env: base env actions, task env absolute targets."""
        if self.task is not None:
            ids = self.emb.actuator_ids(self.emb.parts[side])
            self.targets[ids] = angles
            return
        ids, actions = arm_actions(self.emb, self.env.config.action_scale, side, angles)
        self.arm_actions[ids] = actions


def load_skill(path: str | Path, robot: str | None = None):
    """(env, policy) of a trained skill run: its env rebuilt from the sidecar, its policy."""
    from hexjax.wbc import checkpoint
    from hexjax.wbc.skills import registry

    policy = checkpoint.load_policy(path, robot=robot)
    cfg = checkpoint.from_jsonable(registry.TrainConfig, policy.sidecar["config"])
    emb = hemb.load(policy.sidecar["robot"])
    motions = registry.load_run_motions(policy.run, emb, policy.sidecar["skill"])
    return registry.make_env(emb, cfg, motions), policy.apply


def load_task(
    task: str, robot: str = "compact", variant: str = "default", camera=None, controllers=None
):
    """The ``TaskEnv`` of a registered task (``camera``: a ``CameraConfig`` to render the head
    camera, as a VLA needs; ``controllers``: a folder of released whole-body controllers, such as
    ckpts/compact, for the legs instead of the kinematic base); unknown names raise the
    registry's errors."""
    from hexjax.sim.tasks import registry
    from hexjax.sim.tasks.base import TaskConfig

    registry.check(task, robot)  # unknown task / robot, or a robot that cannot do it
    config = TaskConfig(variant=variant, camera=camera)
    return registry.make_env(task, robot, config, controllers=controllers)


def check_args(ckpt, task: str | None, variant: str, vla=None, controllers=None) -> None:
    """Refuse option combinations live mode cannot run (before anything is built)."""
    if controllers is not None and task is None:
        raise ConfigError(
            "--controllers puts a task's legs on trained controllers and needs --task; to drive "
            "one skill alone pass its run as --ckpt"
        )
    if vla is not None:
        from hexjax.viewer import live_vla

        live_vla.check_args(ckpt, task)
    if task is not None and ckpt is not None:
        raise ConfigError(
            "--task with --ckpt: one skill run cannot drive a task env; pass the folder of "
            "released skills as --controllers (e.g. ckpts/compact) to put the task's legs on "
            "them, or drop --task to drive the skill"
        )
    if task is None and variant != "default":
        raise ConfigError(f"--variant {variant!r} needs --task (variants belong to a task)")


class LivePanel:
    """The browser controls of live mode and the loop that steps and draws the shown env."""

    def __init__(self, server: viser.ViserServer, sim: LiveSim, controls: bool = True):
        """``controls=False`` leaves out the command folder and the arm gizmos (a policy that
        drives the whole robot, as the VLA does, takes no command from the browser)."""
        self.server, self.sim, self.emb = server, sim, sim.emb
        self.robot = app.RobotScene(server, self.emb.mj_model)
        self.markers = overlays.TargetMarkers(server, [role for role, _ in ARM_SIDES])
        self.paused = False
        gui = server.gui
        with gui.add_folder("Live"):
            self.env = gui.add_dropdown(
                "env", [str(i) for i in range(sim.num_envs)], initial_value="0"
            )
            self.status = gui.add_markdown("")
            self.task_md = gui.add_markdown("") if sim.task is not None else None
            buttons = gui.add_button_group("sim", ["pause", "reset"])
        buttons.on_click(lambda e: self._on_button(e.target.value))
        qpos = sim.qpos(0)
        app.look_at(server, qpos[:3] if self.emb.floating_base else (0, 0, 0.8))
        self.gizmos = {}
        if controls:
            self._add_controls(qpos)

    def _add_controls(self, qpos: np.ndarray) -> None:
        server, gui = self.server, self.server.gui
        with gui.add_folder("Command"):
            self.mode = gui.add_dropdown("mode", ("stand", "walk", "kneel"), initial_value="stand")
            self.vx = gui.add_slider("vx (m/s)", -1.0, 1.0, 0.05, 0.0)
            self.vy = gui.add_slider("vy (m/s)", -0.5, 0.5, 0.05, 0.0)
            self.yaw = gui.add_slider("yaw rate (rad/s)", -1.0, 1.0, 0.05, 0.0)
            self.arms = gui.add_checkbox("arm targets (gizmos)", False)
        self.arms.on_update(lambda _: self._toggle_gizmos())
        self.upper = {side: qpos[self.emb.qpos_adr(self.emb.parts[side])] for _, side in ARM_SIDES}
        for role, side in ARM_SIDES:
            gizmo = server.scene.add_transform_controls(
                f"/gizmo/{role}",
                scale=0.2,
                disable_rotations=True,
                visible=False,
                position=site_position(self.emb, qpos, role),
            )
            gizmo.on_update(lambda _, r=role, s=side: self._on_gizmo(r, s))
            self.gizmos[role] = gizmo

    def _on_button(self, which: str) -> None:
        if which == "pause":
            self.paused = not self.paused
        else:
            self.sim.reset()

    def _toggle_gizmos(self) -> None:
        for role, gizmo in self.gizmos.items():
            gizmo.visible = self.arms.value
            self.markers.set(role, np.asarray(gizmo.position) if self.arms.value else None)

    def _on_gizmo(self, role: str, side: str) -> None:
        target = np.asarray(self.gizmos[role].position)
        qpos = self.sim.qpos(int(self.env.value))
        self.upper[side] = arm_ik(self.emb, qpos, role, target, self.emb.parts[side])
        self.markers.set(role, target)
        if not self.sim.skill:
            self.sim.set_arm_targets(side, self.upper[side])

    def command(self):
        """The GUI's command as a ``Command`` (skill envs); task envs: sets the leg command."""
        if self.sim.task is not None:
            from hexjax.sim.tasks.locomotion import MODES

            mode = MODES.index(self.mode.value)
            velocity = (self.vx.value, self.vy.value, self.yaw.value) if mode == 1 else (0,) * 3
            self.sim.leg = (mode, tuple(float(v) for v in velocity))
            return None
        if not self.sim.skill:
            return None
        from hexjax.wbc.skills.command import make_command

        upper = {side: self.upper[side] for _, side in ARM_SIDES} if self.arms.value else None
        return make_command(
            self.emb, self.mode.value, (self.vx.value, self.vy.value, self.yaw.value), upper=upper
        )

    def tick(self) -> None:
        """One control step of every env (unless paused), then draw the selected one."""
        if not self.paused:
            self.sim.step(self.command())
        i = int(self.env.value)
        self.robot.set_pose(*self.sim.body_pose(i))
        task = self.sim.task
        if task is not None:
            driver = f"task {task.name} ({task.variant}), arms on the GUI targets"
            note = "; mode and velocity drive the kinematic legs"
            self.show_task(i)
        elif self.sim.skill:
            driver, note = "skill checkpoint", ""
        else:
            driver = "base env, holding the stand pose"
            note = "; mode and velocity need a controller checkpoint (--ckpt)"
        done = bool(np.asarray(self.sim.state.done[i]) > 0)
        self.status.content = f"{self.emb.name}: {driver}{note}" + (" - **fell**" if done else "")

    def show_task(self, i: int) -> None:
        """The task panel (instruction, stage, success) of env ``i``."""
        task, info = self.sim.task, self.sim.state.info["task"]
        stage = stage_name(task.stages, int(np.asarray(info.stage[i])))
        success = bool(np.asarray(info.success[i]))
        self.task_md.content = task_text(task.instruction, stage, success)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            start = time.perf_counter()
            self.tick()
            time.sleep(max(0.0, self.emb.ctrl_dt - (time.perf_counter() - start)))


def serve(
    robot: str | None = "compact",
    ckpt: str | Path | None = None,
    num_envs: int = 4,
    host: str = app.DEFAULT_HOST,
    port: int = app.DEFAULT_PORT,
    stop: threading.Event | None = None,
    task: str | None = None,
    variant: str = "default",
    vla=None,
    controllers: str | Path | None = None,
) -> None:
    """Run live mode and block until ``stop`` is set (or Ctrl-C).

    With ``task`` the registry's task env runs (``robot`` default "compact"), its legs on the
    released whole-body controllers in ``controllers`` when given; with ``vla`` (a
    ``python -m hexjax.train_vla`` run folder, or a ``hexjax.rollout.VLA``) that policy drives it
    (``robot`` default: the run's first embodiment). Bad names, a robot the run was not trained
    on and refused combinations raise before the server starts.
    """
    check_args(ckpt, task, variant, vla, controllers)
    if vla is not None:
        from hexjax.viewer import live_vla

        sim = live_vla.make_sim(vla, task, robot, variant, num_envs, controllers)
        panel_type = live_vla.VLAPanel
    else:
        if task is not None:
            env = load_task(task, robot or "compact", variant, controllers=controllers)
            policy = None
        elif ckpt is not None:
            env, policy = load_skill(ckpt, robot=robot)
        else:
            env, policy = HumanoidEnv(hemb.load(robot or "compact")), None
        sim, panel_type = LiveSim(env, policy, num_envs), LivePanel
    app.run_panel(lambda server: panel_type(server, sim), f"live, {sim.emb.name}", host, port, stop)
