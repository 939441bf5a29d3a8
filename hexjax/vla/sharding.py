"""Data-parallel (and optionally fully sharded) VLA training through ``jax.jit`` and a ``Mesh``.

One 2-D device mesh over every device of the job, axes ``("data", "fsdp")``:

* the batch is split along its first dimension over both axes: each device holds
  ``batch / num_devices`` rows, so the gradient is the mean over the whole global batch;
* with ``fsdp = 1`` (the default) every parameter and optimiser moment is replicated: plain data
  parallelism; XLA inserts one all-reduce of the gradients;
* with ``fsdp = n > 1`` every leaf of the train state with at least ``min_size`` elements is
  split over the ``fsdp`` axis along its largest dimension divisible by ``n`` (ZeRO-3 / FSDP:
  parameters gathered before use, gradients reduce-scattered). That is what lets the ``paper``
  config's 2.4B parameters plus AdamW moments (~29 GB in float32) train beside its activations.

No ``pmap``: ``jax.jit`` with ``in_shardings`` / ``out_shardings`` partitions one program
(GSPMD), so the same step runs unchanged on one device (a 1 x 1 mesh) and on many.

Multi-host: call ``initialize_distributed()`` (``--distributed`` on the CLI) first on every host;
``jax.devices()`` then lists the devices of all hosts and each process feeds its own rows
(``shard_batch`` takes the process-local part of the global batch).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hexjax.errors import ConfigError
from hexjax.vla.batch import Batch
from hexjax.vla.optim import OptimConfig, TrainState, init_train_state, make_train_step
from hexjax.vla.policy import HexPolicy, Stage

DATA, FSDP = "data", "fsdp"
BATCH_AXES = (DATA, FSDP)  # the batch dimension is split over every device
DEFAULT_MIN_SIZE = 1 << 18  # leaves smaller than this stay replicated (not worth a gather)


def initialize_distributed() -> None:
    """Join a multi-host job (coordinator, process count and id from the cluster environment:
    SLURM, Open MPI, Kubernetes/TPU; see ``jax.distributed.initialize``). Call before any other
    JAX call; never called implicitly, so single-host runs start no service."""
    jax.distributed.initialize()


def make_mesh(fsdp: int = 1, devices: list | None = None) -> Mesh:
    """A ``(data, fsdp)`` mesh over ``devices`` (default: ``jax.devices()``, every host's)."""
    devices = list(jax.devices() if devices is None else devices)
    if fsdp < 1 or len(devices) % fsdp:
        raise ConfigError(
            f"--fsdp {fsdp} must be >= 1 and divide the {len(devices)} devices; pick one of "
            f"{[d for d in range(1, len(devices) + 1) if len(devices) % d == 0]}"
        )
    grid = np.asarray(devices, dtype=object).reshape(len(devices) // fsdp, fsdp)
    return Mesh(grid, (DATA, FSDP))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Rows split over every device (a prefix spec: the other dimensions stay whole)."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXES))


def leaf_spec(shape: tuple[int, ...], fsdp: int, min_size: int = DEFAULT_MIN_SIZE):
    """The ``fsdp`` split of one array: its largest dimension divisible by ``fsdp``, or none."""
    if fsdp == 1 or int(np.prod(shape, dtype=np.int64)) < min_size:
        return PartitionSpec()
    for dim in sorted(range(len(shape)), key=lambda d: -shape[d]):
        if shape[dim] % fsdp == 0:
            return PartitionSpec(*([None] * dim), FSDP)
    return PartitionSpec()


def tree_shardings(tree: Any, mesh: Mesh, min_size: int = DEFAULT_MIN_SIZE) -> Any:
    """A ``NamedSharding`` per leaf of ``tree`` (arrays or ``ShapeDtypeStruct``s).

    The rule looks at shapes only, so AdamW's moments get the sharding of their parameter.
    """
    fsdp = mesh.shape[FSDP]
    return jax.tree.map(lambda x: NamedSharding(mesh, leaf_spec(x.shape, fsdp, min_size)), tree)


def global_batch_size(per_device: int, mesh: Mesh) -> int:
    return per_device * mesh.devices.size


def local_batch_size(per_device: int, mesh: Mesh) -> int:
    """Rows this process loads: ``per_device`` for each of its devices in the mesh."""
    local = {d.id for d in jax.local_devices()}
    return per_device * sum(d.id in local for d in mesh.devices.flat)


def shard_batch(batch: Batch, mesh: Mesh) -> Batch:
    """Host arrays (this process's rows) -> global ``jax.Array``s split over the mesh."""
    sharding = batch_sharding(mesh)
    n = mesh.devices.size // jax.process_count()

    def put(x):
        x = np.asarray(x)
        if x.shape[0] % n:
            raise ConfigError(
                f"a batch of {x.shape[0]} rows per process cannot be split over {n} local "
                "devices; make --batch-size-per-device a whole number of rows"
            )
        return jax.make_array_from_process_local_data(sharding, x)

    return jax.tree.map(put, batch)


def state_shardings(
    policy: HexPolicy, cfg: OptimConfig, mesh: Mesh, min_size: int = DEFAULT_MIN_SIZE
) -> TrainState:
    """The sharding of every leaf of a ``TrainState`` (built abstractly: nothing allocated)."""
    abstract = jax.eval_shape(lambda p: init_train_state(p, cfg), policy.abstract_params())
    return tree_shardings(abstract, mesh, min_size)


def place_state(params: Any, cfg: OptimConfig, shardings: TrainState) -> TrainState:
    """A fresh train state (step 0, new AdamW moments) on the mesh, from ``params``."""
    params = jax.device_put(params, shardings.params)
    return jax.jit(lambda p: init_train_state(p, cfg), out_shardings=shardings)(params)


def make_sharded_train_step(
    policy: HexPolicy,
    cfg: OptimConfig,
    mesh: Mesh,
    shardings: TrainState,
    *,
    stage: Stage = "joint",
    compiler_options: dict | None = None,
):
    """``step(state, batch, rng) -> (state, metrics)`` partitioned over ``mesh``.

    The state stays in ``shardings`` (donated), the batch is split by rows, the key and the
    metrics are replicated. Wraps ``hexjax.vla.optim.make_train_step``: jit of a jitted
    function traces its body, so the outer shardings govern the one compiled program.
    """
    inner = make_train_step(policy, cfg, stage=stage)
    rep = replicated(mesh)
    return jax.jit(
        inner,
        in_shardings=(shardings, batch_sharding(mesh), rep),
        out_shardings=(shardings, rep),
        donate_argnums=0,
        compiler_options=compiler_options,
    )


def make_sharded_eval(
    policy: HexPolicy, mesh: Mesh, params_sharding: Any, compiler_options: dict | None = None
):
    """``eval_loss(params, batch, rng) -> metrics``: the joint loss without dropout."""

    def eval_loss(params, batch, rng):
        _, metrics = policy.loss(params, batch, rng, deterministic=True)
        return metrics

    rep = replicated(mesh)
    return jax.jit(
        eval_loss,
        in_shardings=(params_sharding, batch_sharding(mesh), rep),
        out_shardings=rep,
        compiler_options=compiler_options,
    )
