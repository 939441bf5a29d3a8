"""``eval_wbc.summarize``: episode metrics from hand-built per-step traces."""

from __future__ import annotations

import numpy as np
import pytest

from hexjax.eval_wbc import summarize


def _tracking_trace(steps: int = 10) -> dict:
    done = np.zeros((2, steps), bool)
    done[0, 3] = True  # episode 0 falls at its 4th step (3 steps up); episode 1 never does
    return {
        "done": done,
        "command": np.zeros((2, steps, 3)),
        "velocity": np.zeros((2, steps, 3)),
        "pose_error": np.ones((2, steps)),
        "ee_error": np.full((2, steps), 0.1),
    }


def test_fall_rate_and_time_up_count_steps_before_the_fall():
    out = summarize(_tracking_trace(), kneel=False, dt=0.1)
    assert out["fall_rate"] == 0.5
    assert out["mean_time_up_s"] == pytest.approx((0.3 + 1.0) / 2)
    assert out["foot_position_error"] == pytest.approx(0.1)


def test_time_up_is_the_whole_episode_without_falls():
    trace = _tracking_trace()
    trace["done"][:] = False
    out = summarize(trace, kneel=False, dt=0.1)
    assert out["fall_rate"] == 0.0 and out["mean_time_up_s"] == pytest.approx(1.0)
