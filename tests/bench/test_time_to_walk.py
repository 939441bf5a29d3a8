"""``bench/bench_time_to_walk.py``: wall time per checkpoint, the criteria, where it stops."""

from __future__ import annotations

import json
import math

import pytest

HISTORY = [
    {"step": 0.0, "wall_time_s": 40.0},
    {"step": 100.0, "wall_time_s": 95.5, "training/walltime": 30.0},
    {"step": 200.0, "training/walltime": 60.0, "eval/walltime": 12.0},  # an older run's record
]


def test_wall_time_prefers_the_runs_clock_and_falls_back_to_braxs(t2w):
    assert t2w.wall_at(HISTORY, 100) == (95.5, "run")
    assert t2w.wall_at(HISTORY, 200) == (72.0, "brax")
    assert t2w.wall_at(HISTORY, 300) == (None, "unknown")


def test_criteria_need_both_numbers(t2w):
    assert t2w.meets({"fall_rate": 0.05, "forward_velocity_error": 0.1}, 0.05, 0.1)
    assert not t2w.meets({"fall_rate": 0.06, "forward_velocity_error": 0.05}, 0.05, 0.1)
    assert not t2w.meets({"fall_rate": 0.0, "forward_velocity_error": 0.11}, 0.05, 0.1)
    assert not t2w.meets({"fall_rate": 0.0, "forward_velocity_error": math.nan}, 0.05, 0.1)
    assert not t2w.meets({"fall_rate": 0.0}, 0.05, 0.1)


def _fake_run(tmp_path, monkeypatch, t2w, results):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(HISTORY))
    from hexjax.wbc import checkpoint

    monkeypatch.setattr(checkpoint, "saved_steps", lambda path: [100, 200, 300])
    evaluated = []

    def fake_evaluate(args, step, out):
        evaluated.append(step)
        return results[step]

    monkeypatch.setattr(t2w, "evaluate_step", fake_evaluate)
    return run, evaluated


RESULTS = {
    100: {"fall_rate": 0.5, "forward_velocity_error": 0.3},
    200: {"fall_rate": 0.0, "forward_velocity_error": 0.08},
    300: {"fall_rate": 0.0, "forward_velocity_error": 0.05},
}


def test_stops_at_the_first_checkpoint_that_meets_the_criteria(t2w, tmp_path, monkeypatch):
    run, evaluated = _fake_run(tmp_path, monkeypatch, t2w, RESULTS)
    out = tmp_path / "t2w.json"
    result = t2w.main(t2w.Args(run=run, json=out))
    assert evaluated == [100, 200]
    assert result["first_meeting"]["step"] == 200
    assert result["first_meeting"]["wall_time_s"] == 72.0
    assert json.loads(out.read_text())["first_meeting"]["clock"] == "brax"
    everything = t2w.main(t2w.Args(run=run, all=True))
    assert [r["meets"] for r in everything["rows"]] == [False, True, True]


def test_never_meeting_and_unknown_steps(t2w, tmp_path, monkeypatch):
    failing = {s: {"fall_rate": 1.0, "forward_velocity_error": 1.0} for s in RESULTS}
    run, evaluated = _fake_run(tmp_path, monkeypatch, t2w, failing)
    assert t2w.main(t2w.Args(run=run))["first_meeting"] is None
    assert evaluated == [100, 200, 300]
    with pytest.raises(SystemExit, match="no checkpoint"):
        t2w.main(t2w.Args(run=run, steps=(150,)))
