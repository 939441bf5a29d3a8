"""The skill registry: skill name -> env class, trainer, motions and default configs.

``TrainConfig`` is everything needed to rebuild a skill's env and policy (it is stored whole in
each checkpoint's JSON sidecar); :func:`default_config` gives the defaults of one skill, which the
recipes in ``train/`` adjust with ``dataclasses.replace``.

Skills:

========  ==========  =========  ===============================================
name      env         trainer    reference motions
========  ==========  =========  ===============================================
stand     TrackingEnv PPO        the stand library (postures, selected by height)
walk      TrackingEnv PPO        the walk library (selected by velocity command)
kneel     KneelEnv    AMP + PPO  the kneel clip(s): expert pairs and start states
========  ==========  =========  ===============================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError, UnknownNameError
from hexjax.sim.randomize import RandomizeConfig
from hexjax.wbc.amp_train import AMPConfig
from hexjax.wbc.ppo import PPOConfig
from hexjax.wbc.skills.command import KNEEL, STAND, WALK, SkillEnv
from hexjax.wbc.skills.kneel import KneelConfig, KneelEnv
from hexjax.wbc.skills.tracking import TrackingConfig, TrackingEnv


@dataclass(frozen=True)
class SkillSpec:
    name: str
    mode: int  # the command mode the skill serves
    trainer: str  # "ppo" or "amp"
    motion_kind: str  # which motions it needs: "stand", "walk" or "kneel"


SKILLS: dict[str, SkillSpec] = {
    "stand": SkillSpec("stand", STAND, "ppo", "stand"),
    "walk": SkillSpec("walk", WALK, "ppo", "walk"),
    "kneel": SkillSpec("kneel", KNEEL, "amp", "kneel"),
}


def names() -> list[str]:
    return list(SKILLS)


def get(name: str) -> SkillSpec:
    """The spec of a skill; an unknown name raises with the valid names listed."""
    if name not in SKILLS:
        raise UnknownNameError("skill", name, SKILLS)
    return SKILLS[name]


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation episodes: how many, how long, and under which pushes and commands."""

    # Parallel episodes (MJX) or sequential ones (MuJoCo: capped by max_cpu_episodes).
    episodes: int = 64
    seconds: float = 20.0  # length of each episode in s (only a fall ends one sooner)
    seed: int = 1  # PRNG seed of the episodes' starts, commands and pushes
    max_cpu_episodes: int = 8  # plain-MuJoCo episodes run one after another on the CPU
    # False: no pushes, so the fall rate and the kneel's drift are the controller's own (every
    # episode of 20 s is pushed otherwise, the kneel's within its hold: a kneeling robot cannot
    # step back to its place).
    pushes: bool = True
    # Share of episodes whose hand (finger) targets the env draws in their ranges, as a task's
    # high level drives them (``CommandConfig.hand_fraction``). None: as the run trained. Set it
    # to compare two runs trained with different shares under the same commands.
    hand_fraction: float | None = None
    # Share of episodes whose head targets the env draws in their ranges, as a task's high level
    # drives them (``CommandConfig.head_fraction``). None: as the run trained.
    head_fraction: float | None = None
    # Stand only: every episode starts from a kneel clip's rise, where WholeBodyController hands
    # a kneel over to the stand (TrackingConfig.rise_start_prob); the run's own kneel clips if it
    # trained with them, else the robot's generated ones.
    rise_starts: bool = False

    def __post_init__(self):
        if self.episodes <= 0 or self.seconds <= 0:
            raise ConfigError("EvalConfig.episodes and seconds must be > 0")
        for name in ("hand_fraction", "head_fraction"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ConfigError(
                    f"EvalConfig.{name} must be in [0, 1] (or None: as the run trained), got "
                    f"{value}"
                )


@dataclass(frozen=True)
class TrainConfig:
    """One skill's training run. ``amp.ppo`` is ignored: ``ppo`` is the one PPO config."""

    robot: str = "compact"  # the robot's registry name (python -m hexjax.robots lists them)
    skill: str = "walk"  # stand, walk or kneel; train_wbc takes every other default from it
    # The run folder (refused if it exists, unless --overwrite or --resume).
    out: Path = Path("runs/wbc")
    overwrite: bool = False  # delete an existing run folder first
    resume: bool = False  # continue `out` from its latest checkpoint (PPO: Adam restarts)
    # A new run starts from the policy, value and normaliser of this trained run (or release) of
    # the same robot, at step 0 (a kneel: from a stand, or from a kneel, whose discriminator it
    # takes over too); "{robot}" stands for --robot. None: from scratch.
    init_from: str | None = None
    ppo: PPOConfig = PPOConfig()  # PPO settings of every skill (the kneel's AMP trainer's too)
    amp: AMPConfig = AMPConfig()  # the kneel's discriminator and reward mix (AMP trainer only)
    tracking: TrackingConfig = TrackingConfig()  # the stand and walk skills' env, commands, reward
    kneel: KneelConfig = KneelConfig()  # the kneel skill's env, commands and reward
    domain_randomization: bool = True  # friction, masses and PD gains (every skill)
    randomize: RandomizeConfig = RandomizeConfig()  # ranges of the domain randomisation
    motions: Path | None = None  # a motion .npz (library or clip); None: generate them
    motion_seed: int = 0  # seed of the generated reference motions (when motions is None)
    eval: EvalConfig = EvalConfig()  # the final evaluation (final_eval)
    final_eval: bool = True  # evaluate the last checkpoint in MJX after training (eval.json)
    keep_checkpoints: int = 3  # the newest checkpoints a run keeps (bench_time_to_walk reads all)
    progress: bool = True  # show a progress bar

    def __post_init__(self):
        get(self.skill)  # refuses an unknown skill, naming the known ones
        if self.keep_checkpoints < 1:
            raise ConfigError(f"keep_checkpoints must be >= 1, got {self.keep_checkpoints}")


def default_config(skill: str) -> TrainConfig:
    """The defaults of one skill (the PPO sizes suit one GPU; tests shrink them)."""
    spec = get(skill)
    ppo = PPOConfig(num_timesteps=100_000_000, num_evals=10, episode_length=1000)
    if spec.trainer == "amp":
        ppo = dataclasses.replace(ppo, num_timesteps=50_000_000)
    if skill == "stand":
        tracking = TrackingConfig(
            reward=dataclasses.replace(TrackingConfig().reward, command_velocity=0.3)
        )
    else:
        tracking = TrackingConfig()
    return TrainConfig(skill=skill, ppo=ppo, tracking=tracking)


@dataclass(frozen=True)
class StandMotions:
    """A stand's motions when it trains rise starts: its library and the kneel clips whose rise
    frames start those episodes (``TrackingConfig.rise_start_prob``)."""

    library: object  # MotionLibrary
    rise_clips: tuple  # MotionClip, ...


def make_env(emb: Embodiment, cfg: TrainConfig, motions) -> SkillEnv:
    """The skill's env on ``emb``. ``motions``: a ``MotionLibrary`` (stand/walk; a stand with
    rise starts: :class:`StandMotions`), or for kneel a library or a sequence of clips."""
    spec = get(cfg.skill)
    if spec.trainer == "amp":
        if hasattr(motions, "clip"):  # a library of kneel clips
            clips = [motions.clip(k) for k in range(len(motions))]
        elif hasattr(motions, "qpos"):  # one clip
            clips = [motions]
        else:
            clips = list(motions)
        return KneelEnv(emb, clips, cfg.kneel)
    rise_clips = ()
    if isinstance(motions, StandMotions):
        motions, rise_clips = motions.library, motions.rise_clips
    if not hasattr(motions, "commands"):
        raise ConfigError(f"the {cfg.skill} skill needs a MotionLibrary, got {type(motions)}")
    return TrackingEnv(emb, motions, cfg.tracking, spec.mode, rise_clips=rise_clips)


def load_motions(emb: Embodiment, cfg: TrainConfig):
    """The skill's reference motions: read from ``cfg.motions`` or generated for ``emb``."""
    from hexjax.wbc import motions as motion_lib
    from hexjax.wbc.motions import clip as motion_clip

    kind = get(cfg.skill).motion_kind
    if cfg.motions is not None:
        loaded = motion_clip.load(cfg.motions, robot=emb.name)
        if getattr(loaded, "kind", kind) != kind:
            raise ConfigError(
                f"{cfg.motions} holds {loaded.kind} motions; the {cfg.skill} skill needs {kind}"
            )
        if cfg.tracking.rise_start_prob > 0 and kind == "stand":
            raise ConfigError(
                f"--tracking.rise-start-prob needs the robot's kneel clips besides {cfg.motions}: "
                "drop --motions (the generated motions hold them) or set it to 0"
            )
        return loaded
    generated = motion_lib.load_or_generate(emb, seed=cfg.motion_seed)
    if kind == "stand" and cfg.tracking.rise_start_prob > 0:
        return StandMotions(generated["stand"], tuple(pick_motions(generated, "kneel")))
    return pick_motions(generated, kind)


def pick_motions(generated, kind: str):
    """One kind from ``hexjax.wbc.motions.generate``'s dict: a library (stand, walk) or, for
    kneel, every kneel clip (``kneel_left``, ``kneel_right``)."""
    if kind == "kneel":
        clips = [generated[k] for k in sorted(generated) if k.startswith("kneel")]
        if not clips:
            raise ConfigError(f"the motions hold no kneel clip; they have {sorted(generated)}")
        return clips
    if kind not in generated:
        raise ConfigError(f"the motions hold no {kind!r} entry; they have {sorted(generated)}")
    return generated[kind]


# --- motions saved with a run ---
MOTIONS_DIR = "motions"


def save_motions(run: Path, motions) -> None:
    """Keep the exact motions a run was trained on (the env is rebuilt from them): a stand's
    rise-start clips follow its library (``motion_1.npz`` on)."""
    from hexjax.wbc.motions import clip as motion_clip

    folder = Path(run) / MOTIONS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    if isinstance(motions, StandMotions):
        items = [motions.library, *motions.rise_clips]
    else:
        items = [motions] if hasattr(motions, "qpos") else list(motions)
    for i, item in enumerate(items):
        motion_clip.save(item, folder / f"motion_{i}.npz")


def load_run_motions(run: Path, emb: Embodiment, skill: str):
    """The motions saved by :func:`save_motions` (a library, a stand's :class:`StandMotions`,
    or kneel clips)."""
    from hexjax.errors import CheckpointError
    from hexjax.wbc.motions import clip as motion_clip

    files = sorted((Path(run) / MOTIONS_DIR).glob("motion_*.npz"))
    if not files:
        raise CheckpointError(
            f"{Path(run) / MOTIONS_DIR} holds no motion_*.npz; the run is incomplete: retrain "
            "with --overwrite"
        )
    items = [motion_clip.load(f, robot=emb.name) for f in files]
    if get(skill).trainer == "amp":
        return items
    if len(items) > 1:
        return StandMotions(items[0], tuple(items[1:]))
    return items[0]


__all__ = [
    "SKILLS",
    "EvalConfig",
    "SkillSpec",
    "StandMotions",
    "TrainConfig",
    "default_config",
    "get",
    "load_motions",
    "load_run_motions",
    "save_motions",
    "make_env",
    "names",
    "pick_motions",
]
