"""Synthetic episodes for the data tests: two embodiments with different presence masks."""

import numpy as np
import pytest

from hexjax.data import Episode
from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS, PART_INDEX

# embodiment -> {part: (state dims, action dims)}; parts not listed are absent.
LAYOUTS = {
    "alpha": {p: (14, 7) for p in PART_INDEX if p != "others"} | {"others": (9, 0)},
    "beta": {"left_arm": (10, 5), "right_arm": (10, 5), "head": (4, 2), "others": (6, 0)},
}
NQ = 36  # raw qpos width of the synthetic robot: free joint (7) + 29 joints, like the G1
PAD_GARBAGE = 7.25  # written into masked-out entries, so "masked entries are 0" can fail


def synthetic_episode(
    rng: np.random.Generator,
    length: int,
    embodiment: str = "alpha",
    task: str = "pour",
    image_hw: tuple[int, int] = (16, 16),
    depth: bool = False,
    qpos: bool = False,
) -> Episode:
    t, p = length, NUM_PARTS
    state_mask = np.zeros((t, p, MAX_PART_STATE_DIM), bool)
    action_mask = np.zeros((t, p, MAX_PART_ACTION_DIM), bool)
    for part, (ds, da) in LAYOUTS[embodiment].items():
        state_mask[:, PART_INDEX[part], :ds] = True
        action_mask[:, PART_INDEX[part], :da] = True
    state = rng.normal(size=state_mask.shape).astype(np.float32) * 3 + 1
    action = rng.normal(size=action_mask.shape).astype(np.float32)
    state[~state_mask] = PAD_GARBAGE
    action[~action_mask] = PAD_GARBAGE
    return Episode(
        state=state,
        state_mask=state_mask,
        part_present=state_mask.any(-1),
        action=action,
        action_mask=action_mask,
        image=rng.integers(0, 256, (t, *image_hw, 3), dtype=np.uint8),
        stage=np.minimum(np.arange(t) // 10, 3),
        success=np.arange(t) == t - 1,
        instruction=f"{task} with {embodiment}",
        embodiment=embodiment,
        task=task,
        depth=rng.uniform(0.1, 5.0, (t, *image_hw)).astype(np.float32) if depth else None,
        qpos=rng.normal(size=(t, NQ)).astype(np.float32) if qpos else None,
        meta={"seed": 3, "expert": "scripted-v1"},
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def make_episode(rng):
    """``make_episode(length, embodiment=..., task=..., image_hw=..., depth=..., qpos=...)``."""

    def make(length: int, **kwargs) -> Episode:
        return synthetic_episode(rng, length, **kwargs)

    return make
