"""``hexjax.make_data.episode_from_records``: rollout records -> an MCAP episode (no MJX run)."""

import numpy as np

from hexjax import data
from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS
from hexjax.make_data import episode_from_records
from hexjax.sim.tasks import actions, registry


def test_one_column_of_the_records_becomes_an_episode_that_round_trips(tmp_path):
    env = registry.make_env("pour", "compact")
    t, b, nq = 4, 3, env.embodiment.mj_model.nq
    rng = np.random.default_rng(0)
    records = {
        "state": rng.normal(size=(t, b, NUM_PARTS, MAX_PART_STATE_DIM)).astype(np.float32),
        "state_mask": rng.random((t, b, NUM_PARTS, MAX_PART_STATE_DIM)) > 0.5,
        "part_present": np.ones((t, b, NUM_PARTS), bool),
        "action": rng.normal(size=(t, b, NUM_PARTS, MAX_PART_ACTION_DIM)).astype(np.float32),
        "image": rng.integers(0, 255, (t, b, 6, 8, 3), dtype=np.uint8),
        "stage": np.tile(np.arange(t)[:, None], (1, b)).astype(np.int32),
        "success": np.zeros((t, b), bool),
        "qpos": rng.normal(size=(t, b, nq)).astype(np.float32),
        "done": np.zeros((t, b)),  # extra trace fields are ignored
    }
    ep = episode_from_records(records, env, 1, seed=7)
    assert ep.task == "pour" and ep.embodiment == "compact" and ep.fps == 1.0 / env.dt
    assert ep.meta["seed"] == 7 and ep.meta["stages"] == list(env.task.stages)
    np.testing.assert_array_equal(ep.action, records["action"][:, 1])
    assert np.array_equal(ep.action_mask[0], actions.mask(env.layout))
    data.write_episode(tmp_path / "ep.mcap", ep)
    back = data.read_episode(tmp_path / "ep.mcap")
    np.testing.assert_array_equal(back.image, records["image"][:, 1])
    np.testing.assert_array_equal(back.qpos, records["qpos"][:, 1])
    assert back.instruction == env.task.instruction and back.meta["variant"] == "default"


def test_cli_names_the_valid_tasks_and_robots_without_a_traceback(tmp_path, capsys):
    from hexjax.make_data import main

    out = tmp_path / "data"
    assert main(["--task", "nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown task 'nope'") and "kneel_pick" in err
    assert main(["--task", "kneel_pick", "--robot", "tall", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Robots that can: compact" in err and "Traceback" not in err
    assert not out.exists()  # refused before anything was written


def test_an_out_with_earlier_episodes_is_refused_before_any_rollout(tmp_path, capsys):
    from hexjax.make_data import earlier_episodes, main

    out = tmp_path / "data"
    out.mkdir()
    for name in ("pour_compact_00000.mcap", "pour_compact_00001.mcap", "pour_tall_00000.mcap",
                 "eval_pour_compact_00000.mcap", "pour_compact_notes.mcap"):  # fmt: skip
        (out / name).write_bytes(b"x")
    mine = earlier_episodes(out, "pour", "compact")
    assert [p.name for p in mine] == ["pour_compact_00000.mcap", "pour_compact_00001.mcap"]
    assert main(["--task", "pour", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds 2 pour episode(s) of compact" in err and "--overwrite" in err
    assert (out / "pour_compact_00000.mcap").read_bytes() == b"x"  # nothing touched
    assert earlier_episodes(tmp_path / "none", "pour", "compact") == []
