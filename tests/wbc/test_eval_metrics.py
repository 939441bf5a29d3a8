"""``eval_wbc.summarize``: episode metrics from hand-built per-step traces."""

from __future__ import annotations

import numpy as np
import pytest

from hexjax.eval_wbc import summarize


def _tracking_trace(steps: int = 10, episodes: int = 2) -> dict:
    done = np.zeros((episodes, steps), bool)
    done[0, 3] = True  # episode 0 falls at its 4th step (3 steps up); episode 1 never does
    return {
        "done": done,
        "command": np.zeros((episodes, steps, 3)),
        "velocity": np.zeros((episodes, steps, 3)),
        "pose_error": np.ones((episodes, steps)),
        "ee_error": np.full((episodes, steps), 0.1),
    }


def test_fall_rate_and_time_up_count_steps_before_the_fall():
    out = summarize(_tracking_trace(), kneel=False, dt=0.1)
    assert out["fall_rate"] == 0.5
    assert out["mean_time_up_s"] == pytest.approx((0.3 + 1.0) / 2)
    assert out["fall_times_s"] == [pytest.approx(0.3)]  # only the episode that fell
    assert out["foot_position_error"] == pytest.approx(0.1)


def test_time_up_is_the_whole_episode_without_falls():
    trace = _tracking_trace()
    trace["done"][:] = False
    out = summarize(trace, kneel=False, dt=0.1)
    assert out["fall_rate"] == 0.0 and out["mean_time_up_s"] == pytest.approx(1.0)
    assert out["fall_times_s"] == []


def test_fall_rate_after_push_counts_falls_within_the_window_after_a_push():
    steps, dt = 50, 0.1  # the window (3 s) is 30 steps
    trace = _tracking_trace(steps, episodes=4)
    trace["done"][:] = False
    next_push = np.full((4, steps), 10**6)
    next_push[0, 5:] = 99  # pushed at step 5 ...
    trace["done"][0, 20:] = True  # ... fell 1.5 s later: counts
    next_push[1, 2:] = 99  # pushed at step 2, fell 4.3 s later: does not
    trace["done"][1, 45] = True
    trace["done"][2, 30] = True  # fell, never pushed
    next_push[3, 10:] = 99  # pushed, never fell
    trace["next_push"] = next_push
    out = summarize(trace, kneel=False, dt=dt)
    assert out["fall_rate"] == 0.75
    assert out["fall_rate_after_push"] == 0.25
    assert out["fall_times_s"] == pytest.approx([2.0, 3.0, 4.5])  # sorted
    trace["next_push"][1, 20:] = 300  # a second push 2.5 s before episode 1's fall
    assert summarize(trace, kneel=False, dt=dt)["fall_rate_after_push"] == 0.5


def test_kneel_metrics_reach_return_and_drift_at_the_end_of_the_hold():
    steps, episodes = 10, 3  # kneel commanded for the first 5 steps
    mode = np.zeros((episodes, steps), int)
    mode[:, :5] = 2
    height = np.full((episodes, steps), 0.2)
    height[:, 3:5] = 0.01  # all reach the kneel height ...
    height[:2, -1] = 0.01  # ... episodes 0 and 1 stand back up
    position = np.zeros((episodes, steps))
    position[0, 4], position[1, 4], position[2, 4] = 0.1, 0.3, 5.0  # at the hold's last step
    done = np.zeros((episodes, steps), bool)
    done[2, 3:] = True  # episode 2 fell before then: no drift of its own
    heading = np.zeros((episodes, steps))
    heading[0, 4], heading[1, 4], heading[2, 4] = 0.5, 1.5, 3.0
    trace = {
        "done": done,
        "height_error": height,
        "position_error": position,
        "heading_error": heading,
        "mode": mode,
    }
    out = summarize(trace, kneel=True, dt=0.1)
    assert out["kneel_reached"] == pytest.approx(2 / 3)  # episode 2 fell as it got there
    assert out["kneel_returned"] == pytest.approx(2 / 3)
    assert out["kneel_success"] == pytest.approx(2 / 3)
    assert out["kneel_drift_m"] == pytest.approx(0.2)
    assert out["kneel_turn_rad"] == pytest.approx(1.0)
    assert not any(k.startswith("kneel_turn_signed") for k in out)  # no signed trace given


def _still_kneel_trace(episodes: int, steps: int = 10, **extra) -> dict:
    """A kneel trace of ``episodes`` that never fall and never err, plus ``extra`` arrays."""
    zeros = np.zeros((episodes, steps))
    trace = {"done": zeros.astype(bool), "mode": zeros.astype(int)}
    trace |= {k: zeros.copy() for k in ("height_error", "position_error", "heading_error")}
    return trace | extra


def test_kneel_turn_sign_is_averaged_per_clip_over_episodes_still_up():
    steps, episodes = 10, 4
    trace = _still_kneel_trace(
        episodes,
        heading_offset=np.zeros((episodes, steps)),
        clip=np.array([[0], [0], [1], [1]]).repeat(steps, axis=1),
    )
    trace["heading_offset"][:, 4] = [0.4, 0.8, -1.0, 2.0]  # the hold's last step
    trace["done"][3, 2:] = True  # episode 3 (clip 1) fell before it
    out = summarize(trace, kneel=True, dt=0.1, clip_names=("kneel_left", "kneel_right"))
    assert out["kneel_turn_signed_rad/kneel_left"] == pytest.approx(0.6)
    assert out["kneel_turn_signed_rad/kneel_right"] == pytest.approx(-1.0)
    unnamed = summarize(trace, kneel=True, dt=0.1)
    assert unnamed["kneel_turn_signed_rad/1"] == pytest.approx(-1.0)


def test_velocity_errors_of_too_short_episodes_are_nan_and_the_table_says_why(capsys):
    from hexjax.eval_wbc import print_metrics

    short = summarize(_tracking_trace(steps=10), kneel=False, dt=0.1)  # 1 s: nothing settles
    assert np.isnan(short["forward_velocity_error"])
    print_metrics(short, "short")
    assert "--eval.seconds" in capsys.readouterr().out
    long = summarize(_tracking_trace(steps=30), kneel=False, dt=0.1)  # 3 s, one command
    assert long["forward_velocity_error"] == 0.0
    print_metrics(long, "long")
    assert "--eval.seconds" not in capsys.readouterr().out


def test_kneel_rise_turn_is_the_heading_swing_from_the_hold_to_the_end_wrapped():
    trace = _still_kneel_trace(3, yaw=np.zeros((3, 10)))
    trace["yaw"][0, 4:] = [0.2] + [-0.4] * 5  # swings 0.6 rad to the right getting up
    trace["yaw"][1, 4:] = [3.0] + [-3.0] * 5  # across +-pi: 0.28 rad, not 6.0
    trace["yaw"][2, 5:] = 2.0  # ...
    trace["done"][2, 7:] = True  # ... but fell: not counted
    out = summarize(trace, kneel=True, dt=0.1)
    assert out["kneel_rise_turn_rad"] == pytest.approx((0.6 + 2 * np.pi - 6.0) / 2)


def test_start_turn_is_the_largest_heading_change_of_the_first_two_seconds_wrapped():
    trace = _tracking_trace(steps=30, episodes=3)
    trace["done"][:] = False
    trace["yaw"] = np.zeros((3, 30))
    trace["yaw"][0, :20] = np.linspace(0.0, 0.5, 20)  # turns 0.5 rad within the 2 s
    trace["yaw"][0, 20:] = 1.5  # later turns do not count
    trace["yaw"][1, :] = 3.0
    trace["yaw"][1, 5:20] = -3.0  # across +-pi: 0.28 rad, not 6.0
    out = summarize(trace, kneel=False, dt=0.1)
    assert out["start_turn_rad"] == pytest.approx((0.5 + 2 * np.pi - 6.0 + 0.0) / 3)
    trace["done"][2, 10] = True  # fell within the 2 s: not counted
    out = summarize(trace, kneel=False, dt=0.1)
    assert out["start_turn_rad"] == pytest.approx((0.5 + 2 * np.pi - 6.0) / 2)
