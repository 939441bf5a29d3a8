"""VLA run folders: orbax checkpoints, a JSON sidecar, and ``load_policy(path)``.

A run folder written by ``python -m hexjax.train_vla`` holds::

    run.json              the sidecar: model and optimiser configs, data paths, the embodiment
                          table (id order), the statistics' source, git commit, device kind, wall
                          time, latest step and metrics: everything needed to rebuild the policy
    norm_stats.json       the q01/q99 statistics the run normalised with (its embodiment table)
    checkpoints/<step>/   orbax, one folder per saved step, items ``params`` and ``opt_state``
                          (the AdamW state plus the step counter), each a flat mapping
                          ``"path/of/leaf" -> array``
    metrics.json          the loss history (train and held-out eval), curves.png its plot

Leaves are stored by their path name, so a checkpoint reads back into any sharding (restored
straight onto the mesh, or onto one device by ``load_policy``). Nothing is pickled. Every
failure to read a run raises ``hexjax.errors.CheckpointError`` naming the file and the fix.

    policy = load_policy("runs/x")
    out = policy(obs, policy.init_cache(batch_size=1), jax.random.key(0))   # PolicyOutput
    commands = policy.stats.unnormalize_actions(out.actions, mask, obs.embodiment_id)
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import jax

from hexjax import runs
from hexjax.data import NormStats
from hexjax.errors import CheckpointError, HexjaxError
from hexjax.vla.batch import HistoryCache, Observation, PolicyOutput
from hexjax.vla.config import HexConfig
from hexjax.vla.optim import OptimConfig, TrainState
from hexjax.vla.policy import HexPolicy

# 2: fused attention projections, no key biases (the parameter tree of /1 does not load)
FORMAT = "hexjax.vla_run/2"
SIDECAR = "run.json"
CHECKPOINTS = runs.CHECKPOINTS
ITEMS = ("params", "opt_state")
STATS = "norm_stats.json"
METRICS = "metrics.json"
CURVES = "curves.png"


# --- run folders (the policy lives in hexjax.runs) ---------------------------------------------
def check_run_folder(out: str | Path, overwrite: bool, resume: bool) -> None:
    """Raise unless ``out`` may be used as asked; touches nothing."""
    runs.check_run_folder(out, overwrite, resume, SIDECAR)


def prepare_run(out: str | Path, overwrite: bool, resume: bool) -> Path:
    """Create (or, resuming, reuse) a run folder; refuse to replace one unless ``overwrite``."""
    return runs.prepare_run(out, overwrite, resume, SIDECAR)


git_commit = runs.git_commit  # HEAD of hexjax's checkout, or "unknown"


def device_kind() -> str:
    """``"<count> x <kind>"`` of the devices the run trains on."""
    return runs.device_kind(count=True)


# --- configs <-> JSON ---------------------------------------------------------------------------
def config_from_dict(cls: type, data: Mapping[str, Any]) -> Any:
    """Rebuild a nested frozen dataclass from ``dataclasses.asdict`` output (unknown keys are
    an error: the run was written by another hexjax version)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise CheckpointError(f"{cls.__name__} has no fields {unknown}: a newer hexjax wrote it")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        kwargs[name] = config_from_dict(hint, value) if dataclasses.is_dataclass(hint) else value
    return cls(**kwargs)


def config_diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """``field: a -> b`` for every leaf field where two configs differ."""
    da = a if isinstance(a, dict) else dataclasses.asdict(a)
    db = b if isinstance(b, dict) else dataclasses.asdict(b)
    out = []
    for key in sorted(set(da) | set(db)):
        va, vb = da.get(key), db.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}: {va!r} -> {vb!r}")
    return out


# --- sidecar ------------------------------------------------------------------------------------
def _check_format(sidecar: dict) -> None:
    if sidecar.get("format") != FORMAT:
        raise ValueError(
            f"format {sidecar.get('format')!r}: this hexjax reads {FORMAT!r} runs, whose "
            "parameters another layout does not fit"
        )


def read_sidecar(run: str | Path) -> dict:
    return runs.read_sidecar(
        run,
        what="VLA",
        script="hexjax.train_vla",
        required=("model", "optim", "embodiments"),
        check=_check_format,
        name=SIDECAR,
    )


def write_sidecar(run: str | Path, sidecar: Mapping[str, Any]) -> None:
    runs.write_sidecar(run, dict(sidecar, format=FORMAT), SIDECAR)


def model_config(sidecar: Mapping[str, Any]) -> HexConfig:
    return config_from_dict(HexConfig, sidecar["model"])


def optim_config(sidecar: Mapping[str, Any]) -> OptimConfig:
    return config_from_dict(OptimConfig, sidecar["optim"])


def check_model(sidecar: Mapping[str, Any], config: HexConfig, run: Path, flag: str) -> None:
    """Refuse a checkpoint whose parameters do not fit ``config`` (``flag`` names the CLI use)."""
    saved = model_config(sidecar)
    shapes = HexPolicy(saved).abstract_params(), HexPolicy(config).abstract_params()
    same = jax.tree.structure(shapes[0]) == jax.tree.structure(shapes[1]) and all(
        a.shape == b.shape for a, b in zip(*map(jax.tree.leaves, shapes), strict=True)
    )
    if not same:
        diff = "; ".join(config_diff(saved, config)[:6])
        raise CheckpointError(
            f"{flag} {run}: that checkpoint was trained with config {saved.name!r} and its "
            f"parameters do not fit this model ({diff}); pass --config {saved.name} (and the "
            f"same --model.* flags) or a checkpoint of config {config.name!r}"
        )


# --- orbax --------------------------------------------------------------------------------------
def flatten(tree: Any) -> dict[str, Any]:
    """``{"a/b/c": leaf}`` by the leaves' tree paths."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(p, simple=True, separator="/"): x for p, x in leaves}


def unflatten(template: Any, flat: Mapping[str, Any]) -> Any:
    names = list(flatten(template))
    return jax.tree.unflatten(jax.tree.structure(template), [flat[n] for n in names])


def _manager(run: Path, keep: int | None = None, create: bool = True):
    return runs.checkpoint_manager(run, ITEMS, keep=keep, create=create)


def save(run: Path, state: TrainState, keep: int | None = 3) -> int:
    """Save ``state`` at its step (params and optimiser state as two items); returns the step."""
    import orbax.checkpoint as ocp

    step = int(jax.device_get(state.step))
    manager = _manager(run, keep)
    try:
        manager.save(
            step,
            args=ocp.args.Composite(
                params=ocp.args.StandardSave(flatten(state.params)),
                opt_state=ocp.args.StandardSave(
                    {"step": state.step, **flatten({"opt": state.opt_state})}
                ),
            ),
            force=True,
        )
        manager.wait_until_finished()
    finally:
        manager.close()
    return step


def latest_step(run: Path) -> int | None:
    return runs.latest_step(run, ITEMS)


def _restore(run: Path, step: int | None, items: dict[str, Any]) -> tuple[int, dict]:
    """Restore ``items`` (name -> abstract flat target with shardings) at ``step``."""
    import orbax.checkpoint as ocp

    folder = Path(run) / CHECKPOINTS
    step = runs.step_to_restore(run, ITEMS, step)
    manager = _manager(run, create=False)
    try:
        args = {k: ocp.args.StandardRestore(v) for k, v in items.items()}
        restored = manager.restore(step, args=ocp.args.Composite(**args))
        return step, {k: dict(restored[k]) for k in items}
    except Exception as err:  # orbax raises many kinds on a damaged folder
        raise CheckpointError(
            f"checkpoint {folder / str(step)} is corrupt or incomplete ({type(err).__name__}: "
            f"{str(err)[:300]}); delete that step folder to fall back to an earlier one, or "
            "retrain with --overwrite"
        ) from err
    finally:
        manager.close()


def _targets(abstract: Any, shardings: Any) -> dict[str, jax.ShapeDtypeStruct]:
    return flatten(
        jax.tree.map(
            lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), abstract, shardings
        )
    )


def restore_state(
    run: Path, abstract: TrainState, shardings: TrainState, step: int | None = None
) -> TrainState:
    """The whole train state of ``step`` (default: the latest), placed in ``shardings``."""
    opt = _targets({"opt": abstract.opt_state}, {"opt": shardings.opt_state})
    opt["step"] = jax.ShapeDtypeStruct((), abstract.step.dtype, sharding=shardings.step)
    items = {"params": _targets(abstract.params, shardings.params), "opt_state": opt}
    _, got = _restore(run, step, items)
    return TrainState(
        step=got["opt_state"]["step"],
        params=unflatten(abstract.params, got["params"]),
        opt_state=unflatten({"opt": abstract.opt_state}, got["opt_state"])["opt"],
    )


def restore_params(
    run: Path, abstract: Any, shardings: Any, step: int | None = None
) -> tuple[int, Any]:
    """``(step, params)`` of a checkpoint (default: the latest), placed in ``shardings``."""
    step, got = _restore(run, step, {"params": _targets(abstract, shardings)})
    return step, unflatten(abstract, got["params"])


def load_stats(run: Path) -> NormStats:
    path = Path(run) / STATS
    if not path.is_file():
        raise CheckpointError(f"{path} is missing; retrain with python -m hexjax.train_vla")
    try:
        return NormStats.load(path)
    except HexjaxError as err:
        raise CheckpointError(f"{err} (the run's copy: retrain with --overwrite)") from err


# --- policies -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A trained HEX policy, ready for the rollout.

    ``policy(obs, cache, rng) -> PolicyOutput`` is ``HexPolicy.sample_actions`` with the params
    bound, jitted: actions ``(B, T, P, Da)`` in the normalised space, zero outside
    ``obs.action_dim_mask``; ``stats.unnormalize_actions`` maps them to robot commands (and
    ``stats.normalize_state`` the proprioception in). ``obs.embodiment_id`` indexes
    ``embodiments``.

    ``act(obs, cache, key) -> (PolicyOutput, key)`` is the same sampler for a control loop: it
    splits its noise off ``key`` and *donates* the cache and the key, which come back in the
    buffers they went in with (``out.cache``, the new key); the ones passed in are spent. With no
    argument moving between calls, XLA launches its CUDA graph of the program as recorded instead
    of updating it first: donating them took `small`'s call (written out) from 6.8 to 5.3 ms on an
    H100 (BENCHMARKS.md, thirty-second session)::

        cache, key = policy.init_cache(1), jax.random.key(0)
        while running:
            out, key = policy.act(obs, cache, key)
            cache = out.cache
    """

    run: Path
    step: int
    config: HexConfig
    policy: HexPolicy
    params: Any
    stats: NormStats
    embodiments: tuple[str, ...]
    sidecar: dict
    sample_actions: Callable[[Observation, HistoryCache, jax.Array], PolicyOutput]
    act: Callable[[Observation, HistoryCache, jax.Array], tuple[PolicyOutput, jax.Array]]

    def __call__(self, obs: Observation, cache: HistoryCache, rng: jax.Array) -> PolicyOutput:
        return self.sample_actions(obs, cache, rng)

    def init_cache(self, batch_size: int) -> HistoryCache:
        return self.policy.init_cache(batch_size)


def load_policy(
    path: str | Path,
    step: int | None = None,
    *,
    num_steps: int | None = None,
    written_out: bool | None = None,
    dit_kernel: Literal["xla", "pallas"] | None = None,
) -> LoadedPolicy:
    """Load a run's latest (or ``step``'s) parameters onto the default device.

    ``num_steps`` overrides the config's Euler steps of the flow sampler; ``written_out``
    (``HexConfig.written_out``) its loops, e.g. True for a batch-1 control loop, where the
    written-out program is faster; ``dit_kernel`` the DiT blocks' (``ActionConfig.kernel``:
    "pallas" runs each as five fused kernels); None keeps the run's.
    """
    run = Path(path).absolute()
    sidecar = read_sidecar(run)
    config = model_config(sidecar)
    if written_out is not None:
        config = config.written_out(written_out)
    if dit_kernel is not None:
        action = dataclasses.replace(config.action, kernel=dit_kernel)
        config = dataclasses.replace(config, action=action)
    policy = HexPolicy(config)
    abstract = policy.abstract_params()
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    step, params = restore_params(run, abstract, jax.tree.map(lambda _: device, abstract), step)
    stats = load_stats(run)
    if tuple(stats.embodiments) != tuple(sidecar["embodiments"]):
        raise CheckpointError(
            f"{run / STATS} lists embodiments {stats.embodiments} but {run / SIDECAR} "
            f"{tuple(sidecar['embodiments'])}; the run folder was edited: retrain"
        )

    leaves, sample, act = bind_params(policy, params, num_steps)
    return LoadedPolicy(
        run=run,
        step=step,
        config=config,
        policy=policy,
        params=params,
        stats=stats,
        embodiments=tuple(sidecar["embodiments"]),
        sidecar=sidecar,
        sample_actions=functools.partial(sample, leaves),
        act=functools.partial(act, leaves),
    )


def bind_params(policy: HexPolicy, params, num_steps: int | None = None):
    """``(leaves, sample, act)``: ``params`` as a flat list and the two jitted samplers of
    ``LoadedPolicy`` that take it first, ``sample(leaves, obs, cache, rng)`` and ``act(leaves,
    obs, cache, key)`` (the cache and key donated)."""
    # The parameters are an argument of the compiled sampler, bound here: closed over, every
    # weight would be compiled into the program as a constant (hexjax.vla.program.baked_bytes).
    # They go in as a flat list: flattening the nnx.State on every call costs the host more than
    # the rest of the call's dispatch (120-145 us of 180-225 us for `small` on a 2-core CPU).
    leaves, treedef = jax.tree.flatten(params)

    @jax.jit
    def sample(leaves, obs: Observation, cache: HistoryCache, rng: jax.Array) -> PolicyOutput:
        bound = jax.tree.unflatten(treedef, leaves)
        return policy.sample_actions(bound, obs, cache, rng, num_steps=num_steps)

    @functools.partial(jax.jit, donate_argnames=("cache", "key"))
    def act(leaves, obs: Observation, cache: HistoryCache, key: jax.Array):
        key, noise = jax.random.split(key)
        return sample(leaves, obs, cache, noise), key

    return leaves, sample, act
