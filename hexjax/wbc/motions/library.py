"""A robot's full reference-motion library: generate it, check it, cache it as npz files.

``generate`` returns ``{"stand": MotionLibrary, "walk": MotionLibrary, "squat": MotionClip,
"kneel_left": MotionClip, "kneel_right": MotionClip}``. The generator is deterministic; the seed
only draws the extra random standing postures (``StandConfig.n_random``), so one config and one
seed give identical arrays. Files live in ``library_path(robot)``: ``$HEXJAX_MOTIONS/<robot>``
(default ``~/.cache/hexjax/motions/<robot>``), one ``<key>.npz`` per entry.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import DataError
from hexjax.wbc.motions.checks import CheckConfig, CheckReport, check
from hexjax.wbc.motions.clip import FORMAT_VERSION, MotionClip, MotionLibrary, load, save
from hexjax.wbc.motions.gait import GaitConfig, walk_clip
from hexjax.wbc.motions.geometry import measure
from hexjax.wbc.motions.ik import IKConfig, IKSolver
from hexjax.wbc.motions.kneel import kneel_clip
from hexjax.wbc.motions.postures import (
    KneelConfig,
    SquatConfig,
    StandConfig,
    squat_clip,
    stand_clip,
)

MOTIONS_ENV = "HEXJAX_MOTIONS"
# Bump when the generator's output changes for an unchanged config (cached libraries made by an
# older generator are then made again). 2: soles of legs without an ankle roll keep roll free.
# 3: the half-kneel lowers the knee onto its floor collider.
GENERATOR_VERSION = 3
Motions = dict[str, MotionLibrary | MotionClip]


@dataclass(frozen=True)
class MotionConfig:
    """Everything that decides a robot's motion library (stored with every file as JSON)."""

    ik: IKConfig = field(default_factory=IKConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    stand: StandConfig = field(default_factory=StandConfig)
    squat: SquatConfig = field(default_factory=SquatConfig)  # the stand-squat-stand clip
    kneel: KneelConfig = field(default_factory=KneelConfig)  # the half-kneel clips, one a side
    check: CheckConfig = field(default_factory=CheckConfig)

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def stand_postures(emb: Embodiment, cfg: StandConfig, seed: int) -> np.ndarray:
    """(K, 3) (height in m, pitch, waist_yaw): the grid, then ``n_random`` seeded draws."""
    length = measure(emb).leg_length
    grid = [(h * length, p, y) for h, p, y in itertools.product(
        cfg.heights, cfg.pitches, cfg.waist_yaws)]  # fmt: skip
    rng = np.random.default_rng(seed)
    low, high = np.min(grid, axis=0), np.max(grid, axis=0)
    extra = rng.uniform(low, high, size=(cfg.n_random, 3))
    return np.concatenate([np.array(grid, float), extra]) if cfg.n_random else np.array(grid)


def generate(emb: Embodiment, cfg: MotionConfig = MotionConfig(), seed: int = 0) -> Motions:
    """Every reference motion of a legged robot (see the module docstring for the keys).

    Raises:
        RobotModelError: the robot is not legged (wheeled robots have no reference motions).
    """
    solver = IKSolver(emb, cfg.ik)
    meta = {
        "config": cfg.to_json(),
        "seed": int(seed),
        "version": FORMAT_VERSION,
        "generator": GENERATOR_VERSION,
    }
    motions: Motions = {}
    postures = stand_postures(emb, cfg.stand, seed)
    motions["stand"] = MotionLibrary.stack(
        [stand_clip(solver, cfg.stand, tuple(p), meta) for p in postures]
    )
    commands = cfg.gait.commands()
    motions["walk"] = MotionLibrary.stack([walk_clip(solver, cfg.gait, c, meta) for c in commands])
    motions["squat"] = squat_clip(solver, cfg.squat, meta)
    for side in cfg.kneel.sides:
        motions[f"kneel_{side}"] = kneel_clip(solver, cfg.kneel, side, meta)
    return motions


def check_all(motions: Motions, emb: Embodiment, cfg: CheckConfig | None = None):
    """One ``CheckReport`` per clip of every entry."""
    cfg = cfg or CheckConfig()
    reports: list[CheckReport] = []
    for entry in motions.values():
        clips = [entry.clip(k) for k in range(len(entry))] if isinstance(
            entry, MotionLibrary) else [entry]  # fmt: skip
        reports += [check(c, emb, cfg) for c in clips]
    return reports


def library_path(robot: str, root: str | os.PathLike | None = None) -> Path:
    """The folder of a robot's cached motions."""
    if root is None:
        root = os.environ.get(MOTIONS_ENV) or Path.home() / ".cache" / "hexjax" / "motions"
    return Path(root) / robot


def save_motions(motions: Motions, folder: str | os.PathLike) -> list[Path]:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, entry in motions.items():
        paths.append(folder / f"{key}.npz")
        save(entry, paths[-1])
    return paths


def load_motions(folder: str | os.PathLike, robot: str) -> Motions:
    """Every ``*.npz`` in ``folder``, checked to be ``robot``'s and of this format version."""
    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        raise DataError(
            f"no motion files in {folder}: generate them with "
            f"python -m hexjax.wbc.motions --robot {robot} --out {folder}"
        )
    return {f.stem: load(f, robot=robot) for f in files}


def load_or_generate(
    emb: Embodiment,
    cfg: MotionConfig = MotionConfig(),
    seed: int = 0,
    root: str | os.PathLike | None = None,
) -> Motions:
    """The cached library if it was made with this config, seed and version; else a new one."""
    folder = library_path(emb.name, root)
    wanted = {
        "config": cfg.to_json(),
        "seed": int(seed),
        "version": FORMAT_VERSION,
        "generator": GENERATOR_VERSION,
    }
    try:
        motions = load_motions(folder, emb.name)
        if all({k: e.meta.get(k) for k in wanted} == wanted for e in motions.values()):
            return motions
    except DataError:
        pass
    motions = generate(emb, cfg, seed)
    save_motions(motions, folder)
    return motions
