"""Robots and the canonical body-part representation.

Public API::

    from hexjax import embodiment
    embodiment.names()            # registered robot names
    emb = embodiment.load("g1")   # an Embodiment, MJX-ready
"""

from hexjax.embodiment.parts import (
    CANONICAL_PARTS,
    JOINT_PARTS,
    MAX_PART_ACTION_DIM,
    MAX_PART_STATE_DIM,
    NUM_PARTS,
    PART_INDEX,
)
from hexjax.embodiment.registry import load, names
from hexjax.embodiment.robot import Embodiment

__all__ = [
    "Embodiment",
    "load",
    "names",
    "CANONICAL_PARTS",
    "JOINT_PARTS",
    "MAX_PART_ACTION_DIM",
    "MAX_PART_STATE_DIM",
    "NUM_PARTS",
    "PART_INDEX",
]
