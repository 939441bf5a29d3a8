"""``train/pack_run.sh``: a run folder comes back whole, or with its newest checkpoint only when
the whole would not fit the GPU machine's file limit."""

import os
import subprocess
import tarfile
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "train" / "pack_run.sh"


def _run_folder(root: Path) -> Path:
    run = root / "compact_kneel"
    for step in (100, 200, 1000):  # numeric order differs from text order
        (run / "checkpoints" / str(step) / "params").mkdir(parents=True)
        (run / "checkpoints" / str(step) / "params" / "data").write_bytes(os.urandom(100_000))
    (run / "run.json").write_text("{}")
    (run / "motions").mkdir()
    (run / "motions" / "walk.npz").write_bytes(b"npz")
    return run


def _members(tar: Path) -> set[str]:
    with tarfile.open(tar) as t:
        return {m.name for m in t.getmembers() if m.isfile()}


def test_small_runs_pack_whole_and_large_ones_keep_the_newest_checkpoint(tmp_path):
    run = _run_folder(tmp_path / "runs")
    out = tmp_path / "out"
    out.mkdir()
    whole = subprocess.run([SCRIPT, run, out], capture_output=True, text=True, check=True)
    assert "packing only" not in whole.stdout
    files = _members(out / "compact_kneel.tar.gz")
    assert {f"compact_kneel/checkpoints/{s}/params/data" for s in (100, 200, 1000)} <= files

    small = subprocess.run([SCRIPT, run, out, "200000"], capture_output=True, text=True, check=True)
    assert "packing only checkpoint 1000" in small.stdout
    assert _members(out / "compact_kneel.tar.gz") == {
        "compact_kneel/run.json",
        "compact_kneel/motions/walk.npz",
        "compact_kneel/checkpoints/1000/params/data",
    }
