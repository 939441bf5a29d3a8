"""The task definition (``Task``) and the environment that runs one (``TaskEnv``).

A ``Task`` is built for one robot and one variant. It owns its scene (``build``: props added to
the robot's spec), its randomised initial conditions and scripted humans (``init``, ``script``:
pure JAX over ``mjx.Data``), its success and stage predicates, and its scripted expert program.
Predicates are pure functions of a task-specific *features* struct (positions, angles) and the
task carry (the episode's draws and latches), so that tests can hand-build both.

``TaskEnv`` is a ``HumanoidEnv`` over the composite scene. One control step:

1. the task script moves mannequins and carts and writes scripted joint angles;
2. the legs and base follow the ``LegCommand`` (``locomotion``: kinematic anchor or wheels);
3. held objects are attached to their hands (``grasp``);
4. PD control and MJX physics (the base env: latency, NaN guard, fall termination);
5. grasps start or end, the task carry updates, stage and success are read, and, when the config
   has a camera, the head camera renders in the graph.

Actions of ``TaskEnv.step`` span each actuator's whole control range ([-1, 1] -> [lo, hi]), so a
policy can reach any arm pose (the base env scales around the stand pose, for balance skills).
``step_targets`` takes absolute targets plus a ``LegCommand``: the interface of the experts, and
of a high-level policy whose legs are commanded through the whole-body controller.
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from flax import struct
from jaxtyping import Array, Bool, Float, Int, UInt8
from mujoco import mjx

from hexjax.errors import ConfigError
from hexjax.sim import camera
from hexjax.sim.env import EnvConfig, EnvInfo, HumanoidEnv, with_env_precision
from hexjax.sim.tasks import actions, grasp, locomotion
from hexjax.sim.tasks.locomotion import BasePose, LegCommand
from hexjax.sim.tasks.scene import Scene


@dataclass(frozen=True)
class TaskConfig:
    """How a task env runs. ``camera=None`` renders nothing (RL); data and eval turn it on."""

    variant: str = "default"
    camera: camera.CameraConfig | None = None
    kinematic_base: bool = True  # legged robots: anchor-driven base until the WBC is trained
    episode_s: float | None = None  # None: the task's own length
    env: EnvConfig = EnvConfig(reset_noise=0.0, fall_height_fraction=0.3)
    grasp: grasp.GraspConfig = grasp.GraspConfig()


@struct.dataclass
class TaskInfo:
    """Per-env carry of ``TaskEnv`` (``state.info["task"]``)."""

    carry: Any  # the task's own struct
    grasp: grasp.GraspState
    base: BasePose
    stage: Int[Array, ""]
    success: Bool[Array, ""]  # latched: once the task succeeded it stays succeeded
    image: UInt8[Array, "H W 3"]  # head camera (1x1 when the config renders nothing)
    ctrl: Float[Array, " nu"]  # absolute actuator targets applied this step
    command: LegCommand  # the lower-body command of this step
    lower: Any  # the whole-body controller's state (None with the kinematic base)


@dataclass(frozen=True, eq=False)
class RobotFacts:
    """Measurements of the robot at its stand pose, so props scale with the robot (host numpy)."""

    torso_height: float
    base_height: float
    shoulder: np.ndarray  # (2, 3) left, right shoulder joint anchors
    hand: np.ndarray  # (2, 3) hand sites
    arm_length: np.ndarray  # (2,) shoulder -> elbow -> hand
    grippers: bool
    legged: bool
    wheeled: bool

    @classmethod
    def measure(cls, emb) -> RobotFacts:
        m = emb.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = emb.default_qpos
        mujoco.mj_forward(m, d)
        shoulder, hand, length = [], [], []
        for side in ("left", "right"):
            joints = emb.parts[f"{side}_arm"]
            elbow = next(j for j in joints if "elbow" in j)
            s = d.xanchor[m.joint(joints[0]).id]
            e = d.xanchor[m.joint(elbow).id]
            h = d.site_xpos[emb.site_id(f"{side}_hand")]
            shoulder.append(s.copy())
            hand.append(h.copy())
            length.append(np.linalg.norm(e - s) + np.linalg.norm(h - e))
        return cls(
            torso_height=float(d.site_xpos[emb.site_id("torso"), 2]),
            base_height=float(d.qpos[2]) if emb.floating_base else 0.0,
            shoulder=np.array(shoulder),
            hand=np.array(hand),
            arm_length=np.array(length),
            grippers=bool(emb.parts["left_hand"]),
            legged=emb.legged,
            wheeled=bool(emb.base_joints),
        )


class Task(abc.ABC):
    """One task on one robot and variant. Subclasses set the class attributes and the methods."""

    name: ClassVar[str]
    instruction: ClassVar[str]
    stages: ClassVar[tuple[str, ...]]
    # The stages are steps of progress passed in order, so the highest an episode reached says
    # how far it got (eval_vla's ``reached_stage``); False where a stage is the scene's own
    # schedule instead (mirror_pose: the gesture on show, whatever the robot does).
    stages_are_progress: ClassVar[bool] = True
    episode_s: ClassVar[float]
    Params: ClassVar[type]  # frozen dataclass of the variant parameters
    variants: ClassVar[dict[str, Any]]  # variant name -> Params
    grasp_objects: tuple[str, ...] = ()  # loose objects the assisted grasp may take
    head_pitch: float = 0.3  # rad the experts tilt the head down (tabletop tasks look down)

    def __init__(self, robot: str, variant: str = "default"):
        from hexjax.sim.tasks import registry

        self.robot = robot
        self.variant = variant
        self.params = registry.variant_params(self, variant)
        self.facts = RobotFacts.measure(registry.base_embodiment(robot))
        self.scene: Scene = registry.build_scene(self)
        self.bind(self.scene.embodiment.mj_model)

    # --- scene ---------------------------------------------------------------------------------
    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's props, tables and people to the robot's spec."""

    @abc.abstractmethod
    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve the ids the task uses from the compiled scene (host side)."""

    @property
    def two_hand_objects(self) -> dict[str, float]:
        """Objects grasped with both hands -> half width (m) along their y axis."""
        return {}

    # --- episode -------------------------------------------------------------------------------
    @abc.abstractmethod
    def init(self, key: jax.Array, d: mjx.Data) -> tuple[mjx.Data, Any]:
        """Randomise the scene in ``d`` (before the first forward) and draw the episode's carry."""

    def script(self, carry: Any, d: mjx.Data, t: Float[Array, ""]) -> tuple[mjx.Data, Any]:
        """Scripted world motion before physics (people, carts, moved objects); ``t`` seconds."""
        return d, carry

    @abc.abstractmethod
    def features(self, d: mjx.Data, info: TaskInfo, t: Float[Array, ""]) -> Any:
        """What the predicates read from the state at time ``t`` (s)."""

    def update(self, carry: Any, feats: Any) -> Any:
        """Latches of the predicates (held-pose timers, objects delivered...)."""
        return carry

    @abc.abstractmethod
    def stage(self, feats: Any, carry: Any) -> Int[Array, ""]:
        """Index into ``stages`` of the current step."""

    @abc.abstractmethod
    def success(self, feats: Any, carry: Any) -> Bool[Array, ""]:
        """Has the task succeeded (given the latches in ``carry``)?"""

    def camera_overrides(self) -> dict[str, Any]:
        """``CameraConfig`` fields this variant changes (a lighting variant: ``light_dir``,
        ``ambient``, ``background``); applied by ``TaskEnv`` on top of the config's camera."""
        return {}

    def describe(self) -> dict:
        return dict(task=self.name, robot=self.robot, variant=self.variant,
                    instruction=self.instruction, stages=list(self.stages))  # fmt: skip


@dataclass(frozen=True)
class TaskAction:
    """What an expert or a high-level policy sends: absolute targets and a leg command."""

    targets: jax.Array  # (nu,) absolute actuator targets (legs are overwritten by locomotion)
    command: LegCommand = field(default=None)  # type: ignore[assignment]


jax.tree_util.register_dataclass(TaskAction, data_fields=["targets", "command"], meta_fields=[])


class TaskEnv(HumanoidEnv):
    """A task running on its composite scene (brax ``Env``)."""

    def __init__(self, task: Task, config: TaskConfig = TaskConfig(), lower=None):
        """``lower``: a trained ``hexjax.wbc.controller.WholeBodyController`` for the legs and
        balance (needs ``config.kinematic_base=False``); None keeps the kinematic base."""
        self.task = task
        self.task_config = config
        emb = task.scene.embodiment
        super().__init__(emb, config.env)
        m = emb.mj_model
        self.lower = None
        if lower is not None:
            from hexjax.sim.tasks.lower import ControllerLegs

            if config.kinematic_base:
                raise ConfigError(
                    "a whole-body controller drives the legs itself: build the task env with "
                    "TaskConfig(kinematic_base=False)"
                )
            self.lower = ControllerLegs(lower, emb)
        self.locomotion = locomotion.Locomotion(emb, config.kinematic_base, emb.ctrl_dt)
        self.grasp_spec = _grasp_spec(task, emb, config.grasp)
        self._camera = None if config.camera is None else camera.camera_id(m, emb.camera)
        self.camera_config = (
            None
            if config.camera is None
            else dataclasses.replace(config.camera, **task.camera_overrides())
        )
        length = task.episode_s if config.episode_s is None else config.episode_s
        self.episode_steps = int(round(length / emb.ctrl_dt))
        self.stand_command = locomotion.stand_command(self._stand_height)

    # --- actions -------------------------------------------------------------------------------
    def _ctrl(self, action: Float[Array, " nu"]) -> Float[Array, " nu"]:
        """[-1, 1] -> the actuator's whole control range."""
        return self._ctrl_lo + 0.5 * (action + 1.0) * (self._ctrl_hi - self._ctrl_lo)

    def targets_to_action(self, targets: Float[Array, " nu"]) -> Float[Array, " nu"]:
        return 2.0 * (targets - self._ctrl_lo) / (self._ctrl_hi - self._ctrl_lo) - 1.0

    # --- brax interface --------------------------------------------------------------------------
    @with_env_precision
    def reset(self, rng: jax.Array) -> State:
        key_task, key_latency, key_noise, key_next, key_lower = jax.random.split(rng, 5)
        del rng
        qpos = self._default_qpos.at[self._noise_adr].add(
            jax.random.uniform(key_noise, self._noise_adr.shape, minval=-1.0, maxval=1.0)
            * self.config.reset_noise
        )
        d = mjx.make_data(self.sys).replace(qpos=qpos, ctrl=self._default_ctrl)
        d, carry = self.task.init(key_task, d)
        base = self.locomotion.initial_pose(d)
        d = mjx.forward(self.sys, self.locomotion.activate(d, base))
        env_info = EnvInfo(**self._initial_env_fields(key_latency, None, key_next))
        info = TaskInfo(
            carry=carry,
            grasp=grasp.initial(self.grasp_spec),
            base=base,
            stage=jnp.zeros((), jnp.int32),
            success=jnp.zeros((), bool),
            image=self._render(d),
            ctrl=self._default_ctrl,
            command=self.stand_command,
            lower=None
            if self.lower is None
            else self.lower.init(key_lower, self.stand_command, self._default_ctrl),
        )
        feats = self.task.features(d, info, jnp.zeros(()))
        info = info.replace(stage=self.task.stage(feats, carry))
        return State(
            pipeline_state=d,
            obs=self._observation(d, env_info),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics=self._initial_metrics(d, env_info),
            info={"env": env_info, "task": info},
        )

    def step(self, state: State, action: jax.Array) -> State:
        targets = self._ctrl(jnp.clip(action, -1.0, 1.0))
        return self.step_targets(state, TaskAction(targets, self.stand_command))

    @with_env_precision
    def step_targets(self, state: State, act: TaskAction) -> State:
        info: TaskInfo = state.info["task"]
        t = state.info["env"].step.astype(jnp.float32) * self.dt
        d, carry = self.task.script(info.carry, state.pipeline_state, t)
        d, base, targets = self.locomotion.apply(d, info.base, act.command, act.targets)
        lower = info.lower
        if self.lower is not None:
            targets, lower = self.lower.apply(lower, d, act.command, targets)
        targets = jnp.clip(targets, self._ctrl_lo, self._ctrl_hi)
        d = grasp.attach(self.grasp_spec, info.grasp, d)
        state = super().step(state.replace(pipeline_state=d), self.targets_to_action(targets))
        d = state.pipeline_state
        info = info.replace(
            carry=carry,
            base=base,
            grasp=grasp.update(self.grasp_spec, info.grasp, d, targets),
            ctrl=targets,
            command=act.command,
            lower=lower,
        )
        feats = self.task.features(d, info, t + self.dt)
        carry = self.task.update(info.carry, feats)
        success = info.success | self.task.success(feats, carry)
        info = info.replace(
            carry=carry,
            stage=self.task.stage(feats, carry),
            success=success,
            image=self._render(d),
        )
        return state.replace(info={**state.info, "task": info})

    def _render(self, d: mjx.Data) -> jax.Array:
        if self._camera is None:
            return jnp.zeros((1, 1, 3), jnp.uint8)
        frame = camera.render(self.sys, d, self._camera, self.camera_config)
        return camera.to_uint8(frame.rgb)

    # --- recording -------------------------------------------------------------------------------
    def record(self, state: State) -> dict[str, jax.Array]:
        """The per-step record of ``hexjax.data`` (canonical state, action, image, labels)."""
        info: TaskInfo = state.info["task"]
        ps = self.part_state(state.pipeline_state)
        return dict(
            state=ps.values,
            state_mask=ps.mask,
            part_present=ps.present,
            action=actions.encode(self.layout, info.ctrl, info.command),
            image=info.image,
            stage=info.stage,
            success=info.success,
            qpos=state.pipeline_state.qpos,
        )


def _grasp_spec(task: Task, emb, cfg: grasp.GraspConfig) -> grasp.GraspSpec:
    m = emb.mj_model
    names = task.grasp_objects
    from hexjax.sim.tasks.scene import body_id, free_qpos_adr

    adrs = np.array([free_qpos_adr(m, n) for n in names], np.int32).reshape(-1, 2)
    two = task.two_hand_objects
    fingers = [emb.actuator_ids(emb.parts[f"{s}_hand"]) for s in ("left", "right")]
    fingers = np.array(fingers, np.int32).reshape(2, -1)
    rng = m.actuator_ctrlrange[fingers] if fingers.size else np.zeros((2, 0, 2))
    hand_sites = np.array([emb.site_id(f"{s}_hand") for s in ("left", "right")])
    return grasp.GraspSpec(
        qpos_adr=adrs[:, 0],
        dof_adr=adrs[:, 1],
        body=np.array([body_id(m, n) for n in names], np.int32),
        two_hands=np.array([n in two for n in names], bool),
        half_width=np.array([two.get(n, 0.0) for n in names], np.float32),
        hand_site=hand_sites,
        hand_body=m.site_bodyid[hand_sites],
        finger_act=fingers,
        finger_lo=rng[..., 0].astype(np.float32),
        finger_hi=rng[..., 1].astype(np.float32),
        torso_site=emb.site_id("torso"),
        config=cfg,
    )
