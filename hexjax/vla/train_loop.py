"""The VLA training loop: datasets -> sharded train steps -> checkpoints, eval loss, curves.

``train(TrainConfig)`` is what ``python -m hexjax.train_vla`` runs. Three ways to start:

* pretraining: fresh parameters (``seed``), any mixture of datasets and embodiments;
* fine-tuning (``init``): parameters from another run, a fresh optimiser; the embodiment table
  of that run is kept (ids index its encoder banks) and new robots are appended;
* resuming (``resume``): the latest checkpoint's parameters, AdamW state and step. Batch ``i`` of
  the stream is a pure function of ``(seed, i)`` (``Dataset.sample``) and the step key is
  ``fold_in(key, step)``, so a resumed run sees the data and noise it would have seen.

Normalisation: q01/q99 over every episode of ``data`` (``norm_stats.json`` beside the data,
computed once), copied into the run folder, which ``load_policy`` reads for the rollout.

Held-out evaluation: the last ``eval_fraction`` of each data path's episode files (sorted by
name) never enter training; every ``eval_every`` steps the loss without dropout is averaged over
the same ``eval_batches`` batches of them, so the curve is comparable across steps and resumes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from pathlib import Path
from typing import Literal

import jax
import numpy as np

from hexjax.data import Dataset, DatasetConfig, NormStats
from hexjax.errors import ConfigError, DataError
from hexjax.vla import checkpoint as ckpt
from hexjax.vla import sharding
from hexjax.vla.config import HexConfig, get_config
from hexjax.vla.from_data import (
    check_dataset,
    check_embodiments,
    dataset_config,
    extend_stats,
    to_batch,
    tokenizer_for,
)
from hexjax.vla.optim import OptimConfig, init_train_state, stage_at
from hexjax.vla.policy import HexPolicy


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One VLA training run (``python -m hexjax.train_vla --help`` lists every field)."""

    data: tuple[Path, ...] = ()
    """Episode folders (searched for *.mcap) or files; several form a mixture."""
    out: Path = Path("runs/vla")
    """Run folder: checkpoints, run.json, norm_stats.json, metrics.json, curves.png."""
    config: str = "small"
    """Model preset (tiny, small, paper) that the --model.* fields start from."""
    model: HexConfig = dataclasses.field(default_factory=lambda: get_config("small"))
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig.pretrain)
    """AdamW and schedules (pretrain preset; finetune preset when --init is given)."""
    init: Path | None = None
    """Fine-tune: start from this run folder's latest parameters (optimiser restarts)."""
    resume: bool = False
    """Continue --out from its latest checkpoint (same data stream and step keys)."""
    overwrite: bool = False
    """Replace an existing --out folder."""
    steps: int | None = None
    """Stop at this step (default optim.total_steps, the end of the LR schedule)."""
    batch_size_per_device: int = 16  # HEX: 16 per device
    weights: dict[str, float] | None = None
    """Mixture weight per embodiment (or task, see mix_by); None: every step equally likely."""
    mix_by: Literal["embodiment", "task"] = "embodiment"
    """What the mixture's groups (and the --weights keys) are: embodiments or tasks."""
    history_stride: int = 20  # steps between history frames (the 0.4 s replanning period at 50 Hz)
    eval_fraction: float = 0.05
    """Share of each data path's episode files held out for the eval loss (0: none)."""
    eval_every: int = 1000
    """Steps between held-out eval losses (the last step gets one too)."""
    eval_batches: int = 4
    """Held-out batches each eval loss averages over (the same ones every time)."""
    log_every: int = 50
    """Steps between logged training metrics (means over the steps since the last log)."""
    save_every: int = 5000
    """Steps between checkpoints, metrics.json and curves.png (the last step is saved too)."""
    keep: int = 3
    """Checkpoints kept (the oldest are deleted)."""
    seed: int = 0
    """Parameter init, data order and step keys."""
    fsdp: int = 1
    """Devices each parameter is split over (the rest replicate); 1 = pure data parallelism."""
    fsdp_min_size: int = sharding.DEFAULT_MIN_SIZE
    """Leaves with fewer elements than this stay replicated when --fsdp > 1."""
    distributed: bool = False
    """Multi-host: call jax.distributed.initialize() first (every host runs the same command)."""
    verify: bool = True
    """Decode every episode once at start (catches corrupt files before training)."""
    skip_bad_files: bool = False
    """Leave out episode files that fail to load (with a warning) instead of stopping."""
    jit_init: bool = False
    """Initialise parameters with jax.random on the device (fast for paper on a GPU)."""
    progress: bool = True
    """Show a tqdm progress bar (on the lead process)."""
    fast_compile: bool = False
    """XLA backend optimisation level 0: compiles a small model several times faster on a CPU."""

    def __post_init__(self):
        for name in ("batch_size_per_device", "eval_every", "log_every", "save_every", "keep"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1")
        if not 0.0 <= self.eval_fraction < 1.0:
            raise ConfigError(f"--eval-fraction must be in [0, 1), got {self.eval_fraction}")


def _episode_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(f for f in path.rglob("*.mcap") if not f.name.startswith("."))
    if path.is_file():
        return [path]
    raise DataError(
        f"{path}: no such episode folder or file; record episodes with python -m "
        f"hexjax.make_data --out {path} (or fix --data)"
    )


def split_files(paths: tuple[Path, ...], eval_fraction: float) -> tuple[list[Path], list[Path]]:
    """(train, eval) episode files: the last ``eval_fraction`` of each path's sorted files."""
    if not paths:
        raise ConfigError("no --data given; pass one or more episode folders")
    train, held = [], []
    for path in map(Path, paths):
        files = _episode_files(path)
        if not files:
            raise DataError(f"{path}: no *.mcap episodes; record some with hexjax.make_data")
        n_eval = math.ceil(eval_fraction * len(files)) if len(files) > 1 else 0
        train += files[: len(files) - n_eval]
        held += files[len(files) - n_eval :]
    return train, held


def _resolve_stats(cfg: TrainConfig, run: Path, previous: dict | None) -> tuple[NormStats, str]:
    """The statistics of this run and where they came from (saved into the run folder)."""
    if previous is not None:
        return ckpt.load_stats(run), previous["norm_stats"]["source"]
    # Statistics of all the episodes, saved beside the data (computed there once if missing).
    source = Dataset(
        cfg.data,
        DatasetConfig(verify=False, cache_bytes=0, prefetch=0),
        skip_bad_files=cfg.skip_bad_files,
    )
    origin = str(source.root / "norm_stats.json")
    stats = source.stats
    if cfg.init is not None:
        stats = extend_stats(ckpt.load_stats(cfg.init), stats)
        origin = f"{origin} (over the embodiment table of {cfg.init})"
    return stats, origin


def _plot(history: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, prefix in zip(axes, ("loss/", "eval/loss/"), strict=True):
        keys = sorted({k for h in history for k in h if k.startswith(prefix)})
        for key in keys:
            pts = [(h["step"], h[key]) for h in history if key in h and h[key] > 0]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="." if len(pts) < 50 else None, label=key)
        ax.set_title("train" if prefix == "loss/" else "held-out eval (no dropout)")
        ax.set_xlabel("step")
        if ax.lines:
            ax.set_yscale("log")
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _mean(metrics: list[dict]) -> dict[str, float]:
    """Per-key means; a key missing from some steps (``loss/action`` during the UPP warm-up)
    is averaged over the steps that have it."""
    host = jax.device_get(metrics)
    keys = sorted({k for m in host for k in m})
    return {k: float(np.mean([m[k] for m in host if k in m])) for k in keys}


def _datasets(cfg: TrainConfig, stats: NormStats, files, mesh) -> tuple[Dataset, Dataset | None]:
    """Train and held-out datasets cut for the model; each process loads its own rows."""
    train_files, eval_files = files
    seed = int(np.random.SeedSequence([cfg.seed, jax.process_index()]).generate_state(1)[0])
    dcfg = dataset_config(
        cfg.model,
        sharding.local_batch_size(cfg.batch_size_per_device, mesh),
        history_stride=cfg.history_stride,
        mix_by=cfg.mix_by,
        weights=cfg.weights,
        verify=cfg.verify,
        seed=seed,
    )
    common = dict(
        tokenizer=tokenizer_for(cfg.model), stats=stats, skip_bad_files=cfg.skip_bad_files
    )
    train_ds = Dataset(train_files, dcfg, **common)
    check_dataset(cfg.model, train_ds)
    if not eval_files:
        return train_ds, None
    ecfg = dataclasses.replace(dcfg, weights=None, seed=seed + 1, prefetch=0)
    return train_ds, Dataset(eval_files, ecfg, **common)


def _check_against(cfg: TrainConfig, previous: dict | None) -> None:
    if cfg.init is not None and cfg.resume:
        raise ConfigError("--init starts a new run, --resume continues --out: pick one")
    if cfg.init is not None and Path(cfg.init).absolute() == Path(cfg.out).absolute():
        raise ConfigError("--init and --out are the same folder; fine-tune into a new --out")
    if cfg.init is not None:
        ckpt.check_model(ckpt.read_sidecar(cfg.init), cfg.model, Path(cfg.init), "--init")
    if previous is not None:
        ckpt.check_model(previous, cfg.model, Path(cfg.out), "--resume")
        saved = ckpt.optim_config(previous)
        if saved != cfg.optim:
            diff = "; ".join(ckpt.config_diff(saved, cfg.optim))
            warnings.warn(
                f"--resume with other optimiser settings than the run's: {diff}", stacklevel=3
            )


def _initial_state(cfg: TrainConfig, policy: HexPolicy, shardings, run: Path, key_init):
    """``(state, history)``: restored (resume), from another run's params (init), or fresh."""
    if cfg.resume:
        abstract = jax.eval_shape(
            lambda p: init_train_state(p, cfg.optim), policy.abstract_params()
        )
        state = ckpt.restore_state(run, abstract, shardings)
        start = int(jax.device_get(state.step))
        history = []
        if (run / ckpt.METRICS).is_file():
            history = json.loads((run / ckpt.METRICS).read_text())
        return state, [h for h in history if h["step"] <= start]
    if cfg.init is not None:
        _, params = ckpt.restore_params(Path(cfg.init), policy.abstract_params(), shardings.params)
    else:
        params = policy.init(key_init, jit=cfg.jit_init)
    return sharding.place_state(params, cfg.optim, shardings), []


def _sidecar(cfg: TrainConfig, previous, files, stats, origin, run, mesh) -> dict:
    train_fields = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("model", "optim")}
    return dict(previous or {"wall_time_s": 0.0, "step": 0}) | {
        "config": cfg.config,
        "model": dataclasses.asdict(cfg.model),
        "optim": dataclasses.asdict(cfg.optim),
        "train": json.loads(json.dumps(train_fields, default=str)),
        "data": [str(Path(p).absolute()) for p in cfg.data],
        "train_files": len(files[0]),
        "eval_files": [str(f) for f in files[1]],
        "embodiments": list(stats.embodiments),
        "norm_stats": {"file": str(run / ckpt.STATS), "source": origin},
        "init": None if cfg.init is None else str(Path(cfg.init).absolute()),
        "git_commit": ckpt.git_commit(),
        "device_kind": ckpt.device_kind(),
        "mesh": dict(mesh.shape),
        "global_batch_size": sharding.global_batch_size(cfg.batch_size_per_device, mesh),
    }


def train(cfg: TrainConfig) -> dict:
    """Train (or resume, or fine-tune) into ``cfg.out``; returns the last logged metrics."""
    if cfg.distributed:
        sharding.initialize_distributed()
    files = split_files(cfg.data, cfg.eval_fraction)
    ckpt.check_run_folder(cfg.out, cfg.overwrite, cfg.resume)
    previous = ckpt.read_sidecar(cfg.out) if cfg.resume else None
    _check_against(cfg, previous)
    model, optim = cfg.model, cfg.optim
    policy = HexPolicy(model)
    stats, origin = _resolve_stats(cfg, Path(cfg.out).absolute(), previous)
    check_embodiments(model, stats.embodiments)
    mesh = sharding.make_mesh(cfg.fsdp)
    train_ds, eval_ds = _datasets(cfg, stats, files, mesh)
    # Every input is checked: only now is an existing folder replaced.
    run = ckpt.prepare_run(cfg.out, cfg.overwrite, cfg.resume)
    lead = jax.process_index() == 0
    if lead and previous is None:
        stats.save(run / ckpt.STATS, overwrite=True)
    shardings = sharding.state_shardings(policy, optim, mesh, cfg.fsdp_min_size)
    root = jax.random.key(cfg.seed)
    key_init, key_train, key_eval = (jax.random.fold_in(root, i) for i in range(3))
    state, history = _initial_state(cfg, policy, shardings, run, key_init)
    start = int(jax.device_get(state.step))
    stop = cfg.steps if cfg.steps is not None else optim.total_steps
    sidecar = _sidecar(cfg, previous, files, stats, origin, run, mesh) | {"step": start}
    if lead:
        ckpt.write_sidecar(run, sidecar)

    fast = {"xla_backend_optimization_level": 0} if cfg.fast_compile else None
    steps = {}  # stage -> compiled step, built on first use (the staged schedule has two)
    eval_fn = eval_data = None
    if eval_ds is not None:
        eval_fn = sharding.make_sharded_eval(policy, mesh, shardings.params, fast)
        eval_data = [
            sharding.shard_batch(to_batch(eval_ds.sample(j), model), mesh)
            for j in range(cfg.eval_batches)
        ]

    def evaluate(params) -> dict[str, float]:
        keys = [jax.random.fold_in(key_eval, j) for j in range(len(eval_data))]
        metrics = _mean([eval_fn(params, b, k) for b, k in zip(eval_data, keys, strict=True)])
        return {f"eval/{k}": v for k, v in metrics.items()}

    from tqdm import tqdm

    bar = tqdm(total=stop, initial=start, unit="step", disable=not (cfg.progress and lead))
    global_batch = sidecar["global_batch_size"]
    t0, wall0 = time.time(), float(sidecar["wall_time_s"])
    t_log, n_log, pending = t0, start, []
    batches = train_ds.batches(start, max(stop - start, 0))
    for i, tb in zip(range(start, stop), batches, strict=True):
        stage = stage_at(i, optim)
        if stage not in steps:
            steps[stage] = sharding.make_sharded_train_step(
                policy, optim, mesh, shardings, stage=stage, compiler_options=fast
            )
        batch = sharding.shard_batch(to_batch(tb, model), mesh)
        state, metrics = steps[stage](state, batch, key_train)
        pending.append(metrics)
        done, record = i + 1, {}
        if done % cfg.log_every == 0 or done == stop:
            now = time.time()
            record = _mean(pending) | {
                "samples_per_s": global_batch * (done - n_log) / max(now - t_log, 1e-9)
            }
            t_log, n_log, pending = now, done, []
            bar.set_postfix(
                loss=f"{record['loss/total']:.4g}", samples_s=f"{record['samples_per_s']:.1f}"
            )
        if eval_fn is not None and (done % cfg.eval_every == 0 or done == stop):
            record |= evaluate(state.params)
        if record:
            history.append({"step": done, **record})
        bar.update(1)
        if done % cfg.save_every == 0 or done == stop:
            ckpt.save(run, state, cfg.keep)
            if lead:
                (run / ckpt.METRICS).write_text(json.dumps(history, indent=1))
                _plot(history, run / ckpt.CURVES, f"{model.name} ({run.name})")
                last = {k: v for h in history for k, v in h.items() if k != "step"}
                wall = wall0 + time.time() - t0
                sidecar |= {"step": done, "wall_time_s": wall, "metrics": last}
                ckpt.write_sidecar(run, sidecar)
    bar.close()
    if lead:
        done = f"already at step {start}" if start >= stop else f"trained to step {stop}"
        print(f"{model.name}: {done} in {time.time() - t0:.0f} s -> {run}")
    return history[-1] if history else {}
