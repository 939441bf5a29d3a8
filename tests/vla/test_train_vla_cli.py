"""``python -m hexjax.train_vla`` end to end on a tiny synthetic dataset (tiny config).

Training runs go through the real entry point in a subprocess sharing one persistent compilation
cache (the resumed and fine-tuned runs compile the same programs as the first); bad-input checks
call ``main`` in-process (they fail before anything compiles).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import optax
import pytest
from test_from_data import write_dataset

from hexjax import train_vla
from hexjax.errors import CheckpointError
from hexjax.vla.checkpoint import latest_step, load_policy, read_sidecar
from hexjax.vla.program import baked_bytes

# Identical optimiser flags in every run keep the compiled programs identical (cache hits).
FLAGS = (
    "--config tiny --batch-size-per-device 2 --optim.total-steps 8 --optim.warmup-steps 2 "
    "--optim.upp-warmup-steps 2 --optim.upp-stage-steps 0 --optim.vlm-lr 1e-3 "
    "--optim.upp-lr 1e-3 --optim.action-lr 1e-3 --eval-fraction 0.3 --eval-every 2 "
    "--eval-batches 1 --log-every 1 --save-every 2 --fast-compile --no-progress"
).split()
MIX = ("--weights", "alpha", "3", "beta", "1")  # mixture weights per embodiment


def cli(*args, cache: Path, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env |= {
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": str(cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }
    cmd = [sys.executable, "-m", "hexjax.train_vla", *map(str, args)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 2-step run, a copy of it resumed to 4 steps, and the data they read."""
    root = tmp_path_factory.mktemp("train_vla")
    data = write_dataset(root / "data", per_robot=3)
    cache = root / "jax_cache"
    first = root / "first"
    cli("--data", data / "alpha", data / "beta", "--out", first, "--steps", 2, *MIX, *FLAGS,
        cache=cache)  # fmt: skip
    resumed = root / "resumed"
    shutil.copytree(first, resumed)
    cli(
        "--data", data / "alpha", data / "beta", "--out", resumed, "--steps", 4, "--resume",
        *MIX, *FLAGS, cache=cache,
    )  # fmt: skip
    return {"root": root, "data": data, "cache": cache, "first": first, "resumed": resumed}


def test_first_run_writes_checkpoint_sidecar_metrics_and_curves(runs):
    run = runs["first"]
    assert latest_step(run) == 2
    assert sorted(p.name for p in (run / "checkpoints" / "2").iterdir() if p.is_dir()) == [
        "opt_state",
        "params",
    ]
    side = read_sidecar(run)
    assert side["step"] == 2 and side["config"] == "tiny" and side["model"]["name"] == "tiny"
    assert side["embodiments"] == ["alpha", "beta"]  # sorted robot names fix the ids
    assert side["train"]["weights"] == {"alpha": 3.0, "beta": 1.0}
    assert side["optim"]["total_steps"] == 8 and side["mesh"] == {"data": 1, "fsdp": 1}
    assert side["wall_time_s"] > 0 and side["device_kind"].startswith("1 x ")
    assert len(side["eval_files"]) == 2 and side["train_files"] == 4  # 1 of 3 per robot held out
    assert {"loss/total", "eval/loss/total", "samples_per_s"} <= set(side["metrics"])
    assert (run / "norm_stats.json").is_file() and side["git_commit"]
    assert (runs["data"] / "norm_stats.json").is_file()  # statistics saved next to the data
    assert (run / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    history = json.loads((run / "metrics.json").read_text())
    assert [h["step"] for h in history] == [1, 2]
    assert "eval/loss/total" in history[1] and "eval/loss/total" not in history[0]


def test_resume_continues_from_the_saved_step(runs):
    first = json.loads((runs["first"] / "metrics.json").read_text())
    history = json.loads((runs["resumed"] / "metrics.json").read_text())
    assert latest_step(runs["resumed"]) == 4 and read_sidecar(runs["resumed"])["step"] == 4
    assert [h["step"] for h in history] == [1, 2, 3, 4]
    assert history[:2] == first  # the history before the resume is kept as it was
    # the learning rate follows the schedule of the restored step counter (a restart at step 0
    # would log lr(0) = 0 again at step 3)
    lr = optax.warmup_cosine_decay_schedule(0.0, 1e-3, 2, 8, 1e-6)
    for h in history:
        np.testing.assert_allclose(h["optim/lr_action"], float(lr(h["step"] - 1)), rtol=1e-6)
    assert np.isfinite([h["loss/total"] for h in history]).all()
    # the eval loss is taken on the same held-out batches and keys: both runs agree at step 2
    assert history[1]["eval/loss/total"] == first[1]["eval/loss/total"]
    assert history[3]["eval/loss/total"] != first[1]["eval/loss/total"]


def test_a_resumed_run_equals_an_uninterrupted_one(runs):
    """Batch i is drawn from (seed, i) and the step key is fold_in(key, i): stopping at step 2
    and resuming gives the losses of a run that never stopped."""
    data, straight = runs["data"], runs["root"] / "straight"
    cli("--data", data / "alpha", data / "beta", "--out", straight, "--steps", 4, *MIX, *FLAGS,
        cache=runs["cache"])  # fmt: skip
    resumed = json.loads((runs["resumed"] / "metrics.json").read_text())
    history = json.loads((straight / "metrics.json").read_text())
    for key in ("loss/total", "loss/action", "loss/state", "optim/grad_norm"):
        np.testing.assert_allclose(
            [h[key] for h in history], [h[key] for h in resumed], rtol=1e-6, err_msg=key
        )
    assert history[1]["loss/total"] != history[2]["loss/total"]  # the batches do differ


def test_an_existing_run_is_refused_without_overwrite(runs, capsys):
    run, data = runs["first"], runs["data"]
    code = train_vla.main(["--data", str(data / "alpha"), "--out", str(run), *FLAGS])
    assert code == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--overwrite" in err and "--resume" in err
    assert latest_step(run) == 2  # untouched


def test_load_policy_samples_actions_of_the_documented_shape(runs):
    from hexjax.data import Dataset
    from hexjax.vla.from_data import dataset_config, to_batch, tokenizer_for

    policy = load_policy(runs["resumed"])
    cfg = policy.config
    assert policy.step == 4 and policy.embodiments == ("alpha", "beta")
    assert policy.stats.embodiments == ("alpha", "beta")
    ds = Dataset(runs["data"], dataset_config(cfg, 3), tokenizer=tokenizer_for(cfg))
    obs = jax.tree.map(jax.numpy.asarray, to_batch(ds.sample(0), cfg).obs)
    out = policy(obs, policy.init_cache(3), jax.random.key(0))
    assert out.actions.shape == (3, cfg.action.chunk_len, cfg.num_parts, cfg.action_dim)
    assert out.actions.dtype == np.float32 and np.isfinite(out.actions).all()
    dims = np.broadcast_to(np.asarray(obs.action_dim_mask)[:, None], out.actions.shape)
    assert not np.asarray(out.actions)[~dims].any() and np.asarray(out.actions)[dims].any()
    assert out.cache.valid[:, -1].all()  # the cache now holds this frame
    commands = policy.stats.unnormalize_actions(
        np.asarray(out.actions), dims, np.asarray(obs.embodiment_id)
    )
    assert commands.shape == out.actions.shape
    # the parameters are the compiled sampler's argument, not constants compiled into it
    sampler = policy.sample_actions
    traced = sampler.func.trace(*sampler.args, obs, policy.init_cache(3), jax.random.key(0))
    assert baked_bytes(traced) < 0.01 * sum(x.nbytes for x in jax.tree.leaves(policy.params))
    # written out (a batch-1 control loop's choice): another program, the same actions
    unrolled = load_policy(runs["resumed"], written_out=True)
    assert unrolled.config.action.unroll_flow and not cfg.action.unroll_flow
    again = unrolled(obs, unrolled.init_cache(3), jax.random.key(0))
    np.testing.assert_allclose(again.actions, out.actions, rtol=1e-5, atol=1e-5)
    # the fused DiT kernels (their numbers: tests/vla/test_fused_dit.py) on request only
    fused = load_policy(runs["resumed"], written_out=True, dit_kernel="pallas")
    assert fused.config.action.kernel == "pallas" and unrolled.config.action.kernel == "xla"
    assert fused.config.action.unroll_flow


def test_act_donates_the_cache_and_key_and_samples_as_the_sampler_does(runs):
    from hexjax.data import Dataset
    from hexjax.vla.from_data import dataset_config, to_batch, tokenizer_for

    policy = load_policy(runs["resumed"])
    ds = Dataset(
        runs["data"], dataset_config(policy.config, 2), tokenizer=tokenizer_for(policy.config)
    )
    obs = jax.tree.map(jax.numpy.asarray, to_batch(ds.sample(0), policy.config).obs)
    cache, key = policy.init_cache(2), jax.random.key(7)
    next_key, noise = jax.random.split(key)
    expected = policy(obs, policy.init_cache(2), noise)
    out, key_out = policy.act(obs, cache, key)
    np.testing.assert_array_equal(out.actions, expected.actions)
    np.testing.assert_array_equal(jax.random.key_data(key_out), jax.random.key_data(next_key))
    # spent: their buffers now hold the returned cache and key
    assert key.is_deleted() and all(x.is_deleted() for x in jax.tree.leaves(cache))
    again, _ = policy.act(obs, out.cache, key_out)
    assert again.cache.valid[:, -2:].all() and not np.allclose(again.actions, out.actions)


def test_a_corrupt_checkpoint_is_a_checkpoint_error_naming_the_fix(runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["first"], run)
    for f in (run / "checkpoints" / "2" / "params").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="corrupt.*delete that step folder"):
        load_policy(run)
    with pytest.raises(CheckpointError, match=r"has no step 99; its saved steps are \[2\]"):
        load_policy(run, step=99)
    (run / "run.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="run.json is corrupt.*--overwrite"):
        load_policy(run)


def test_a_run_of_an_older_parameter_layout_is_refused_by_name(runs, tmp_path):
    """Runs written before the fused attention projections (format /1) hold another parameter
    tree: refused from the sidecar, before orbax meets the mismatch."""
    run = tmp_path / "run"
    shutil.copytree(runs["first"], run)
    sidecar = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps(dict(sidecar, format="hexjax.vla_run/1")))
    with pytest.raises(CheckpointError, match=r"vla_run/1'.*reads 'hexjax.vla_run/2'.*--overwrite"):
        load_policy(run)


def test_bad_inputs_name_the_fix(runs, tmp_path, capsys):
    data = runs["data"]
    code = train_vla.main(["--data", str(tmp_path / "nope"), "--out", str(tmp_path / "a"), *FLAGS])
    assert code == 2 and "hexjax.make_data" in capsys.readouterr().err
    # --init from a tiny run into a small model: refused before anything is built or written
    args = ["--data", str(data / "alpha"), "--out", str(tmp_path / "b"), "--init"]
    code = train_vla.main([*args, str(runs["first"]), "--config", "small", "--steps", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "config 'tiny'" in err and "--config tiny" in err
    assert not (tmp_path / "b").exists()
    code = train_vla.main(["--data", str(data), "--out", str(tmp_path / "c"), "--resume"])
    assert code == 2 and "train without --resume first" in capsys.readouterr().err
    args = ["--data", str(data / "alpha"), "--out", str(tmp_path / "d"), "--weights", "zeta", "1"]
    code = train_vla.main([*args, *FLAGS])
    err = capsys.readouterr().err
    assert code == 2 and "'zeta'" in err and "alpha" in err  # the valid names are listed
    assert not (tmp_path / "d").exists()  # nothing written before every input is checked


def test_finetune_keeps_the_embodiment_ids_and_appends_new_robots(runs):
    """--init from the pretraining run on data of one old and one new robot."""
    root = runs["root"]
    data = write_dataset(root / "ft_data", robots=("beta", "gamma"), per_robot=2, seed=5)
    out = root / "finetuned"
    paths = (data / "beta", data / "gamma")
    cli("--data", *paths, "--out", out, "--init", runs["first"], "--steps", 2, *FLAGS,
        cache=runs["cache"])  # fmt: skip
    side = read_sidecar(out)
    assert side["embodiments"] == ["alpha", "beta", "gamma"]  # pretrain ids first
    assert side["init"] == str(runs["first"]) and latest_step(out) == 2
    assert json.loads((out / "metrics.json").read_text())[0]["optim/lr_action"] == 0.0


def test_help_lists_every_field(capsys):
    with pytest.raises(SystemExit) as exit_:
        train_vla.parse(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--data", "--weights", "--resume", "--overwrite", "--init", "--fsdp",
                 "--distributed", "--model.vlm.width", "--optim.upp-warmup-steps"):  # fmt: skip
        assert flag in text, flag
