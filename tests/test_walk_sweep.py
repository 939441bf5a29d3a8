"""``train/sweep_summary.py``, the walk sweep's summary: per variant its points and what ended the
training episodes."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "train" / "sweep_summary.py"


def _summarize(tmp_path: Path, *variants: str) -> tuple[dict, list[str], int]:
    out = tmp_path / "sweep.json"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "runs"), str(out), *variants],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    result = json.loads(out.read_text()) if out.is_file() else {}
    return result, done.stdout.splitlines(), done.returncode


def test_each_variant_keeps_its_points_and_their_episode_end_causes(tmp_path):
    history = [
        {"step": 2.5e6, "wall_time_s": 140.0, "episode/length": 32.3, "episode/sum_reward": 11.2,
         "training/sps": 3e4, "training/kl_mean": 0.01, "episode/end/ee": 0.97,
         "episode/end/fall": 0.03, "episode/end/pose": 0.0},
        {"step": 5.0e6, "wall_time_s": 168.0, "episode/length": 47.9, "episode/sum_reward": 20.5,
         "training/sps": 9.6e4},
    ]  # fmt: skip
    (tmp_path / "runs" / "ee05").mkdir(parents=True)
    (tmp_path / "runs" / "ee05" / "metrics.json").write_text(json.dumps(history))
    result, lines, rc = _summarize(
        tmp_path, "ee05:--tracking.max-ee-error 0.5", "late:--ppo.seed 1"
    )
    assert rc == 0
    ee05 = result["ee05"]
    assert ee05["flags"] == "--tracking.max-ee-error 0.5"
    first, second = ee05["points"]
    assert first["episode/end/ee"] == 0.97 and first["episode/end/fall"] == 0.03
    assert "training/kl_mean" not in first  # only the sweep's keys and the end causes
    assert second["episode/length"] == 47.9 and "episode/end/ee" not in second
    assert result["late"] == {"flags": "--ppo.seed 1", "points": []}  # stopped before a point
    assert len(lines) == 2 and lines[0].endswith("ee 0.97 fall 0.03")  # zero shares left out
    assert "length   47.9" in lines[1] and "ee" not in lines[1].split("reward")[1]


def test_without_runs_and_variants_it_says_how_to_call_it(tmp_path):
    out = tmp_path / "sweep.json"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(out)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 2 and "usage" in done.stderr and not out.exists()
