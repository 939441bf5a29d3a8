"""Reference motions for the whole-body controllers, generated with mink IK (no mocap needed).

For every legged embodiment: standing postures (height, pitch, waist yaw), walking gait cycles
over a grid of commands (vx, vy, yaw_rate), a squat, and half-kneel transitions for AMP. Clips
are numpy arrays (qpos, qvel, sites, CoM, phase, contacts) saved as versioned npz files with the
generator's config and seed, and validated by ``check`` (joint limits, feet above the floor, IK
error < 1 cm, no overlap of the two legs).

    from hexjax import embodiment
    from hexjax.wbc import motions
    emb = embodiment.load("compact")
    lib = motions.load_or_generate(emb)          # cached under motions.library_path("compact")
    walk = lib["walk"]; k = walk.nearest((0.5, 0.0, 0.0))
"""

from hexjax.wbc.motions.checks import CheckConfig, CheckReport, check
from hexjax.wbc.motions.clip import (
    COMMAND_NAMES,
    FORMAT_VERSION,
    KINDS,
    POSTURE_NAMES,
    SITE_ROLES,
    LibraryArrays,
    MotionClip,
    MotionLibrary,
    load,
    nearest_index,
    save,
)
from hexjax.wbc.motions.gait import GaitConfig, plan_walk, walk_clip
from hexjax.wbc.motions.ik import IKConfig, IKSolver
from hexjax.wbc.motions.kneel import kneel_clip
from hexjax.wbc.motions.library import (
    MotionConfig,
    check_all,
    generate,
    library_path,
    load_motions,
    load_or_generate,
    save_motions,
    stand_postures,
)
from hexjax.wbc.motions.postures import (
    KneelConfig,
    SquatConfig,
    StandConfig,
    squat_clip,
    stand_clip,
)

__all__ = [
    "COMMAND_NAMES",
    "FORMAT_VERSION",
    "KINDS",
    "POSTURE_NAMES",
    "SITE_ROLES",
    "CheckConfig",
    "CheckReport",
    "GaitConfig",
    "IKConfig",
    "IKSolver",
    "KneelConfig",
    "LibraryArrays",
    "MotionClip",
    "MotionConfig",
    "MotionLibrary",
    "SquatConfig",
    "StandConfig",
    "check",
    "check_all",
    "generate",
    "kneel_clip",
    "library_path",
    "load",
    "load_motions",
    "load_or_generate",
    "nearest_index",
    "plan_walk",
    "save",
    "save_motions",
    "squat_clip",
    "stand_clip",
    "stand_postures",
    "walk_clip",
]
