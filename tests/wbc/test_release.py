"""``python -m hexjax.release``: the newest checkpoint of a run, its companions and a manifest."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import pytest
from test_train_cli import _fake_run

from hexjax import release
from hexjax.errors import CheckpointError, ConfigError
from hexjax.wbc import checkpoint


def _trained_run(tmp_path: Path) -> Path:
    run = _fake_run(tmp_path / "run")
    normalizer, params = checkpoint._templates(checkpoint.read_sidecar(run))
    checkpoint.save(run, 9, (normalizer, params["policy"], params["value"]))  # a newer step
    (run / "eval.json").write_text(json.dumps({"fall_rate": 0.02}))
    sidecar = checkpoint.read_sidecar(run) | {"device_kind": "NVIDIA H100 80GB HBM3"}
    checkpoint.write_sidecar(run, sidecar | {"wall_time_s": 12.5, "metrics": {"step": 9}})
    return run


def test_release_keeps_the_newest_step_and_writes_the_manifest(tmp_path):
    run = _trained_run(tmp_path)
    to = tmp_path / "ckpts" / "compact" / "walk"
    assert release.main([str(run), "--to", str(to)]) == 0
    assert sorted(p.name for p in (to / "checkpoints").iterdir()) == ["9"]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["7", "9"]  # run untouched
    entry = json.loads((to / release.MANIFEST).read_text())
    assert entry["kind"] == "wbc" and (entry["robot"], entry["skill"]) == ("compact", "walk")
    assert entry["step"] == 9 and entry["card"] == "NVIDIA H100 80GB HBM3"
    assert entry["metrics"]["eval"] == {"fall_rate": 0.02} and entry["wall_time_s"] == 12.5
    assert entry["config"]["ppo"]["num_envs"] == 4
    policy = checkpoint.load_policy(to, robot="compact", skill="walk")  # a release is a run
    assert policy.step == 9 and policy(jnp.ones(5)).shape == (2,)


def test_release_refuses_an_existing_release_and_runs_without_checkpoints(tmp_path, capsys):
    run = _trained_run(tmp_path)
    to = tmp_path / "rel"
    release.release(run, to)
    with pytest.raises(ConfigError, match="--overwrite"):
        release.release(run, to)
    assert release.release(run, to, overwrite=True)["step"] == 9
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    (empty / "run.json").write_text("{}")
    with pytest.raises(CheckpointError, match="no checkpoint yet"):
        release.release(empty, tmp_path / "x")
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="is a file"):
        release.release(run, tmp_path / "file")
    assert release.main([str(tmp_path / "nothing"), "--to", str(tmp_path / "y")]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_an_evaluation_of_an_older_step_is_refused_and_the_old_release_kept(tmp_path):
    run = _trained_run(tmp_path)
    to = tmp_path / "rel"
    release.release(run, to)
    (run / "eval_mujoco.json").write_text(json.dumps({"step": 7, "fall_rate": 0.5}))
    with pytest.raises(
        CheckpointError, match=r"evaluates step 7, but .* is step 9.*--backend mujoco"
    ):
        release.release(run, to, overwrite=True)
    assert sorted(p.name for p in (to / "checkpoints").iterdir()) == ["9"]  # still there
    assert "eval_mujoco" not in json.loads((to / release.MANIFEST).read_text())["metrics"]
    (run / "eval_mujoco.json").write_text(json.dumps({"step": 9, "fall_rate": 0.0}))
    entry = release.release(run, to, overwrite=True)
    assert entry["metrics"]["eval_mujoco"] == {"step": 9, "fall_rate": 0.0}


def test_a_chosen_step_loads_and_an_unsaved_one_is_refused_with_the_saved_list(tmp_path):
    run = _trained_run(tmp_path)
    assert checkpoint.saved_steps(run) == [7, 9]
    assert checkpoint.load_policy(run, step=7).step == 7
    with pytest.raises(CheckpointError, match=r"no step 8; its saved steps are \[7, 9\]"):
        checkpoint.load_policy(run, step=8)
