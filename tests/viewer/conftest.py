"""Shared fixtures of the viewer tests: synthetic episodes recorded from known joint angles."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hexjax import data as hdata
from hexjax import embodiment
from hexjax.embodiment import state as part_state
from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, NUM_PARTS


def _episode_from_qpos(emb, qpos: np.ndarray, qvel: np.ndarray | None = None, fps: float = 50.0):
    """An Episode whose part state is read (by the real packing code) from the given qpos rows."""
    m = emb.mj_model
    lay = part_state.layout(emb)
    data = mujoco.MjData(m)
    states = []
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        data.qvel[:] = 0.0 if qvel is None else qvel[t]
        mujoco.mj_forward(m, data)
        states.append(part_state.read_data(lay, data))
    steps = len(qpos)
    image = np.zeros((steps, 12, 16, 3), np.uint8)
    image[:, :, :8, 0] = 200  # left half red: the panel shows a recognisable frame
    return hdata.Episode(
        state=np.stack([np.asarray(s.values) for s in states]),
        state_mask=np.stack([np.asarray(s.mask) for s in states]),
        part_present=np.stack([np.asarray(s.present) for s in states]),
        action=np.zeros((steps, NUM_PARTS, MAX_PART_ACTION_DIM), np.float32),
        action_mask=np.broadcast_to(part_state.action_mask(lay), (steps, NUM_PARTS, 16)).copy(),
        image=image,
        stage=np.arange(steps, dtype=np.int32) // 2,
        success=np.arange(steps) == steps - 1,
        instruction="wave the left arm",
        embodiment=emb.name,
        task="wave",
        fps=fps,
    )


def _waving_qpos(emb, steps: int) -> np.ndarray:
    """Stand keyframe with every joint swept by a different, known offset per step."""
    qpos = np.tile(emb.default_qpos, (steps, 1))
    adr = emb.qpos_adr(emb.joint_names)
    lo, hi = emb.mj_model.jnt_range[
        [emb.id(mujoco.mjtObj.mjOBJ_JOINT, j) for j in emb.joint_names]
    ].T
    sweep = np.linspace(0.0, 1.0, steps)[:, None] * np.linspace(0.1, 0.3, len(adr))[None]
    qpos[:, adr] = np.clip(qpos[:, adr] + sweep, lo, hi)
    return qpos


@pytest.fixture(scope="session")
def compact():
    return embodiment.load("compact")


@pytest.fixture(scope="session")
def episode_from_qpos():
    """``episode_from_qpos(emb, qpos, qvel=None, fps=50.0) -> Episode``."""
    return _episode_from_qpos


@pytest.fixture(scope="session")
def waving_qpos():
    """``waving_qpos(emb, steps) -> (steps, nq)``: stand pose with every joint swept."""
    return _waving_qpos
