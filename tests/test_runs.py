"""hexjax.runs: the run-folder policy, provenance and atomic JSON sidecars, tested directly."""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

from hexjax import runs
from hexjax.errors import CheckpointError, ConfigError


def _existing_run(folder: Path) -> Path:
    folder.mkdir()
    (folder / "keep.txt").write_text("mine")
    return folder


# --- run folders --------------------------------------------------------------------------------
def test_a_new_folder_is_created_and_an_empty_one_reused(tmp_path):
    out = runs.prepare_run(tmp_path / "a" / "b", overwrite=False, resume=False)
    assert out == (tmp_path / "a" / "b").absolute() and out.is_dir()
    (tmp_path / "empty").mkdir()
    assert runs.prepare_run(tmp_path / "empty", overwrite=False, resume=False).is_dir()


def test_an_existing_run_is_refused_naming_both_flags(tmp_path):
    run = _existing_run(tmp_path / "run")
    for check in (runs.check_run_folder, runs.prepare_run):
        with pytest.raises(ConfigError, match="already exists") as err:
            check(run, overwrite=False, resume=False)
        assert "--overwrite" in str(err.value) and "--resume" in str(err.value)
    assert (run / "keep.txt").read_text() == "mine"  # refused before anything was touched


def test_overwrite_replaces_and_check_touches_nothing(tmp_path):
    run = _existing_run(tmp_path / "run")
    runs.check_run_folder(run, overwrite=True, resume=False)
    assert (run / "keep.txt").is_file()
    assert runs.prepare_run(run, overwrite=True, resume=False) == run.absolute()
    assert run.is_dir() and not any(run.iterdir())


def test_overwrite_and_resume_exclude_each_other(tmp_path):
    with pytest.raises(ConfigError, match="exclude each other"):
        runs.prepare_run(tmp_path / "run", overwrite=True, resume=True)
    assert not (tmp_path / "run").exists()


def test_resume_of_a_missing_run_errors(tmp_path):
    for folder in (tmp_path / "none", _existing_run(tmp_path / "no_sidecar")):
        with pytest.raises(CheckpointError, match="without --resume first"):
            runs.prepare_run(folder, overwrite=False, resume=True)
    assert not (tmp_path / "none").exists()
    with pytest.raises(CheckpointError, match="state.json does not exist"):
        runs.check_run_folder(tmp_path / "none", False, True, sidecar="state.json")


def test_resume_reuses_the_folder_as_it_is(tmp_path):
    run = _existing_run(tmp_path / "run")
    runs.write_sidecar(run, {"step": 3})
    assert runs.prepare_run(run, overwrite=False, resume=True) == run.absolute()
    assert (run / "keep.txt").read_text() == "mine"


def test_a_file_is_no_run_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        runs.prepare_run(tmp_path / "f", overwrite=True, resume=False)
    assert (tmp_path / "f").read_text() == "x"


# --- provenance ---------------------------------------------------------------------------------
def test_git_commit_inside_this_repo_is_a_hash():
    assert re.fullmatch(r"[0-9a-f]{40}", runs.git_commit())


def test_git_commit_outside_git_is_unknown(tmp_path, monkeypatch):
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert runs.git_commit(tmp_path) == "unknown"  # not a checkout
    assert runs.git_commit(tmp_path / "missing") == "unknown"  # no such folder
    monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
    assert runs.git_commit() == "unknown"


def test_device_kind():
    import jax

    kind = jax.devices()[0].device_kind
    assert runs.device_kind() == kind
    assert runs.device_kind(count=True) == f"{jax.device_count()} x {kind}"


# --- sidecars -----------------------------------------------------------------------------------
_ARGS = {"what": "TEST", "script": "hexjax.train_test"}


def test_sidecar_round_trip(tmp_path):
    sidecar = {"robot": "g1", "step": 7, "wall_time_s": 1.5, "nested": {"a": [1, 2]}}
    runs.write_sidecar(tmp_path, sidecar)
    assert runs.read_sidecar(tmp_path, required=("robot",), **_ARGS) == sidecar
    runs.write_sidecar(tmp_path, {"robot": "h1"}, name="other.json")
    assert runs.read_sidecar(tmp_path, name="other.json", **_ARGS) == {"robot": "h1"}
    assert json.loads((tmp_path / runs.SIDECAR).read_text()) == sidecar  # plain JSON


def test_atomic_write_leaves_no_temp_file(tmp_path):
    path = tmp_path / "x.json"
    for step in range(3):
        assert runs.write_json(path, {"step": step}) == path
    assert json.loads(path.read_text()) == {"step": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_a_failed_write_keeps_the_old_file_and_no_temp_file(tmp_path):
    path = runs.write_json(tmp_path / "x.json", {"step": 1})
    with pytest.raises(TypeError):
        runs.write_json(path, {"step": object()})  # not serialisable
    assert json.loads(path.read_text()) == {"step": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_a_missing_sidecar_names_the_script(tmp_path):
    with pytest.raises(CheckpointError, match="not a hexjax TEST run folder;.*hexjax.train_test"):
        runs.read_sidecar(tmp_path, **_ARGS)
    for skill in ("walk", "stand"):  # a folder of runs, such as ckpts/compact
        (tmp_path / skill).mkdir()
        runs.write_sidecar(tmp_path / skill, {"robot": "g1"})
    with pytest.raises(CheckpointError, match="holds the runs stand, walk: pass one of them"):
        runs.read_sidecar(tmp_path, **_ARGS)


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", '{"robot": 1}', "\xff"])
def test_a_corrupt_sidecar_names_the_fix(tmp_path, text):
    (tmp_path / runs.SIDECAR).write_bytes(text.encode("latin-1"))
    with pytest.raises(CheckpointError, match="run.json is corrupt.*train_test --overwrite"):
        runs.read_sidecar(tmp_path, required=("robot", "skill"), **_ARGS)


def test_check_may_refuse_a_sidecar(tmp_path):
    runs.write_sidecar(tmp_path, {"format": "old"})

    def check(sidecar):
        if sidecar["format"] != "new":
            raise ValueError("format 'old'")

    with pytest.raises(CheckpointError, match=r"corrupt \(format 'old'\)"):
        runs.read_sidecar(tmp_path, check=check, **_ARGS)


@pytest.mark.parametrize(
    ("written", "expected", "script"),
    [
        ({"skill": "walk", "robot": "g1"}, "WBC", "train_vla"),
        ({"embodiments": []}, "VLA", "train_wbc"),
    ],
)
def test_a_run_of_the_other_trainer_is_named_as_such(tmp_path, written, expected, script):
    runs.write_sidecar(tmp_path, written)
    reader = {"WBC": "VLA", "VLA": "WBC"}[expected]
    with pytest.raises(CheckpointError, match=f"is a hexjax {expected} run.*not a {reader} run"):
        runs.read_sidecar(tmp_path, what=reader, script=f"hexjax.{script}")
    assert runs.read_sidecar(tmp_path, what=expected, script="x") == written  # its own reader


def test_a_run_without_checkpoints_has_no_step_to_restore(tmp_path):
    for step in (None, 3):
        with pytest.raises(CheckpointError, match="never saved one: retrain with --overwrite"):
            runs.step_to_restore(tmp_path, ("params",), step)


# --- layering -----------------------------------------------------------------------------------
def test_runs_imports_no_subpackage():
    names = set()
    for node in ast.walk(ast.parse(Path(runs.__file__).read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    assert not [n for n in names if n.startswith(("hexjax.wbc", "hexjax.vla"))], names


def test_git_commit_from_the_environment_wins(monkeypatch):
    """The GPU machine's copy of the tree has another history: the call names the commit."""
    monkeypatch.setenv(runs.GIT_COMMIT_ENV, "a409d6c")
    assert runs.git_commit() == "a409d6c"
    monkeypatch.setenv(runs.GIT_COMMIT_ENV, "")
    assert re.fullmatch(r"[0-9a-f]{40}", runs.git_commit())
