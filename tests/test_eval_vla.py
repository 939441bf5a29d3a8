"""``python -m hexjax.eval_vla``: expert demonstrations -> a tiny trained policy -> batched eval.

The end-to-end run is slow-marked (three MJX/XLA programs compile: the expert rollout, the
training step and the hierarchical rollout); the bad-input checks fail before anything compiles.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hexjax import eval_vla, make_data, train_vla


def test_save_episodes_without_out_is_refused(tmp_path, capsys):
    code = eval_vla.main(["--ckpt", str(tmp_path), "--save-episodes", "2"])
    assert code == 2 and "--out" in capsys.readouterr().err


def test_a_folder_that_is_no_run_is_refused(tmp_path, capsys):
    code = eval_vla.main(["--ckpt", str(tmp_path / "nothing")])
    assert code == 2 and "train_vla" in capsys.readouterr().err


def test_reached_stage_is_the_share_of_episodes_at_least_that_far():
    from hexjax.sim.tasks import registry

    pour = registry.make("pour", "compact")  # reach, carry, pour, done
    shares = eval_vla._reached_stage(pour, np.array([0, 2, 3, 1]))
    assert shares == {"reach": 1.0, "carry": 0.75, "pour": 0.5, "done": 0.25}
    assert eval_vla._reached_stage(registry.make("mirror_pose", "compact"), np.array([3])) is None


def test_a_whole_body_controller_run_is_named_as_such(capsys):
    walk = Path(__file__).resolve().parents[1] / "ckpts" / "compact" / "walk"
    code = eval_vla.main(["--ckpt", str(walk)])
    err = capsys.readouterr().err
    assert code == 2 and "is a hexjax WBC run" in err and "python -m hexjax.train_vla" in err


@pytest.mark.slow
def test_demonstrations_train_then_evaluate(tmp_path):
    data = tmp_path / "data"
    make_data.run(
        make_data.MakeDataConfig(
            task="mirror_pose", robot="compact", episodes=2, batch=2, out=data,
            image_size=(32, 32), episode_s=1.0,
        )
    )  # fmt: skip
    run = tmp_path / "vla"
    flags = (
        f"--data {data} --out {run} --config tiny --model.vlm.image-size 32 "
        "--model.action.chunk-len 10 --batch-size-per-device 2 --steps 2 "
        "--optim.total-steps 2 --optim.warmup-steps 1 --optim.upp-warmup-steps 1 "
        "--optim.upp-stage-steps 0 --eval-fraction 0 --save-every 2 --history-stride 5 "
        "--fast-compile --no-progress"
    ).split()
    assert train_vla.main(flags) == 0
    out = tmp_path / "eval"
    code = eval_vla.main(
        ["--ckpt", str(run), "--task", "mirror_pose", "--robot", "compact", "--episodes", "2",
         "--batch", "2", "--episode-s", "0.3", "--out", str(out), "--save-episodes", "1"]
    )  # fmt: skip
    assert code == 0
    metrics = json.loads((out / "eval.json").read_text())
    assert metrics["episodes"] == 2 and metrics["rollout"]["replan_every"] == 5
    assert 0.0 <= metrics["success_rate"] <= 1.0
    assert metrics["reached_stage"] is None  # mirror_pose's stages are the gestures shown
    from hexjax import data as hdata

    ep = hdata.read_episode(metrics["saved_episodes"][0])
    assert ep.image.shape == (15, 32, 32, 3) and ep.task == "mirror_pose"
