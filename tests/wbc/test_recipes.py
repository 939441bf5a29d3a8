"""The GPU recipes under train/: each builds its skill's config, and a run it starts from
another (``init_from``) names a release that is committed for the built-in robot."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RECIPES = {"walk": "wbc_walk", "stand": "wbc_stand", "kneel": "wbc_kneel"}


def _recipe(name: str):
    sys.path.insert(0, str(ROOT / "train"))  # the recipes import each other by module name
    try:
        spec = importlib.util.spec_from_file_location(name, ROOT / "train" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "train"))
    return module.recipe()


@pytest.mark.parametrize("skill", sorted(RECIPES))
def test_recipes_build_their_skill_and_start_from_committed_releases(skill):
    cfg = _recipe(RECIPES[skill])
    assert cfg.skill == skill and cfg.ppo.num_timesteps > 0
    if cfg.init_from is not None:
        source = ROOT / cfg.init_from.format(robot="compact")
        assert (source / "manifest.json").is_file(), f"{skill} starts from {source}"
