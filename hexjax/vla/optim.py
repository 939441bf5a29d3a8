"""The HEX optimiser and a jitted training step, shared by the training CLI and the benchmark.

AdamW (betas 0.9, 0.95), global-norm clipping at 1.0, and one learning rate per parameter group,
each a linear warm-up then a cosine decay to ``min_lr``:

    group    modules              pretrain LR   finetune LR   warm-up
    vlm      vlm, query_proj      1e-5          1e-5          ``warmup_steps`` (5k, "main model")
    upp      upp                  2e-5          4e-5          ``upp_warmup_steps`` (2k / 1k)
    action   action               2e-5          4e-5          ``warmup_steps``

(paper Sec. 4.1 and the release's config). The staged schedule trains the UPP alone on L_s for
the first ``upp_stage_steps`` steps (``stage_at``), then everything on the joint loss.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from hexjax.errors import ConfigError
from hexjax.vla.batch import Batch
from hexjax.vla.policy import HexPolicy, Stage

GROUPS = {"vlm": "vlm", "query_proj": "vlm", "upp": "upp", "action": "action"}


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    vlm_lr: float = 1e-5  # peak learning rate of the VLM and the query projection
    upp_lr: float = 2e-5  # peak learning rate of the UPP
    action_lr: float = 2e-5  # peak learning rate of the action expert
    min_lr: float = 1e-6  # learning rate every group's cosine decay ends at (total_steps)
    warmup_steps: int = 5_000  # steps of the VLM's and the action expert's linear warm-up from 0
    upp_warmup_steps: int = 2_000  # steps of the UPP's linear warm-up from 0
    total_steps: int = 200_000  # schedule length, warm-ups included (train_vla's default stop)
    upp_stage_steps: int = 2_000  # UPP-only warm-up on L_s before the joint loss (release)
    b1: float = 0.9  # AdamW decay rate of the first moment
    b2: float = 0.95  # AdamW decay rate of the second moment
    eps: float = 1e-8  # AdamW epsilon added to the denominator
    weight_decay: float = 1e-8  # the release's AdamW value (in effect none)
    grad_clip: float = 1.0  # gradients clipped to this global norm

    def __post_init__(self):
        if self.total_steps <= max(self.warmup_steps, self.upp_warmup_steps):
            raise ConfigError(
                f"total_steps ({self.total_steps}) must exceed the warm-ups "
                f"({self.warmup_steps}, {self.upp_warmup_steps})"
            )

    @classmethod
    def pretrain(cls) -> OptimConfig:
        return cls()

    @classmethod
    def finetune(cls) -> OptimConfig:
        return cls(
            upp_lr=4e-5,
            action_lr=4e-5,
            upp_warmup_steps=1_000,
            total_steps=20_000,
            upp_stage_steps=1_000,
        )


def param_labels(params: nnx.State):
    """The group name ("vlm", "upp", "action") of every parameter leaf."""

    def label(path, _):
        top = str(getattr(path[0], "key", path[0]))
        if top not in GROUPS:
            raise ConfigError(
                f"parameter {top!r} belongs to no optimiser group; groups map {sorted(GROUPS)}"
            )
        return GROUPS[top]

    return jax.tree_util.tree_map_with_path(label, params)


def schedules(cfg: OptimConfig) -> dict[str, optax.Schedule]:
    def cosine(peak, warmup):
        return optax.warmup_cosine_decay_schedule(0.0, peak, warmup, cfg.total_steps, cfg.min_lr)

    return {
        "vlm": cosine(cfg.vlm_lr, cfg.warmup_steps),
        "upp": cosine(cfg.upp_lr, cfg.upp_warmup_steps),
        "action": cosine(cfg.action_lr, cfg.warmup_steps),
    }


def make_optimizer(cfg: OptimConfig) -> optax.GradientTransformation:
    groups = {
        name: optax.adamw(sched, b1=cfg.b1, b2=cfg.b2, eps=cfg.eps, weight_decay=cfg.weight_decay)
        for name, sched in schedules(cfg).items()
    }
    return optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip), optax.multi_transform(groups, param_labels)
    )


def stage_at(step: int, cfg: OptimConfig) -> Stage:
    """The loss stage of training step ``step`` under the staged schedule."""
    return "upp_warmup" if step < cfg.upp_stage_steps else "joint"


@struct.dataclass
class TrainState:
    step: jax.Array
    params: nnx.State
    opt_state: optax.OptState


def init_train_state(params: nnx.State, cfg: OptimConfig) -> TrainState:
    return TrainState(
        step=jnp.zeros((), jnp.int32), params=params, opt_state=make_optimizer(cfg).init(params)
    )


def make_train_step(
    policy: HexPolicy,
    cfg: OptimConfig,
    *,
    stage: Stage = "joint",
    compiler_options: dict | None = None,
):
    """``step(state, batch, rng) -> (state, metrics)``, jitted, the state buffers donated.

    The step's key is ``fold_in(rng, state.step)``, so one ``rng`` serves a whole run.
    ``compiler_options`` go to ``jax.jit`` (e.g. ``{"xla_backend_optimization_level": 0}``
    compiles a tiny model several times faster on a CPU).
    """
    optimizer = make_optimizer(cfg)
    lrs = schedules(cfg)

    def step(state: TrainState, batch: Batch, rng: jax.Array):
        key = jax.random.fold_in(rng, state.step)
        grad_fn = jax.value_and_grad(policy.loss, has_aux=True)
        (_, metrics), grads = grad_fn(state.params, batch, key, stage=stage)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = dict(
            metrics,
            **{"optim/grad_norm": optax.tree.norm(grads)},
            **{f"optim/lr_{name}": lr(state.step) for name, lr in lrs.items()},
        )
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), metrics

    return jax.jit(step, donate_argnums=0, compiler_options=compiler_options)
