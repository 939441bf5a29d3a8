"""The functional HEX policy: ``init``, ``loss``, ``sample_actions``, ``init_cache``.

    policy = HexPolicy(get_config("tiny"))
    params = policy.init(jax.random.key(0))                   # nnx.State of parameters
    loss, metrics = policy.loss(params, batch, key)           # pure; jax.grad over params
    cache = policy.init_cache(batch_size=1)
    out = policy.sample_actions(params, obs, cache, key)      # PolicyOutput
    cache = out.cache                                          # carry to the next step

Every method is a pure function of arrays (the module structure is a static graphdef kept by the
policy), so it can be wrapped in ``jax.jit`` / ``jax.vmap`` / ``jax.grad`` freely. A policy built
from ``dataclasses.replace(config, compute_dtype="bfloat16")`` uses the same parameters and runs
in bfloat16.

Training loss (Sec. 3.5): ``L = L_a + alpha L_s + w_moe (balance_in + balance_out)``.
``stage="upp_warmup"`` drops ``L_a`` (the staged schedule's warm-up of the UPP on ``L_s``).
The ablations (``config.use_history / use_upp / use_moe``) keep every shape of the contract: the
cache still has K + 1 slots, and without the UPP the forecast and the routing are zeros.
"""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from hexjax.errors import ConfigError
from hexjax.vla.batch import Batch, HistoryCache, Observation, PolicyOutput
from hexjax.vla.config import HexConfig
from hexjax.vla.flow import (
    euler_sample,
    interpolate,
    sample_time,
    step_times,
    target_velocity,
)
from hexjax.vla.layers import sub_key
from hexjax.vla.model import HexModel, VLMFactory
from hexjax.vla.upp import UPPOutput, no_upp_output
from hexjax.vla.vlm import VLMOutput

Stage = Literal["joint", "upp_warmup"]


def masked_mse(pred: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean squared error over the True entries of ``mask`` (0 when there are none)."""
    mask = mask.astype(jnp.float32)
    return jnp.sum(jnp.square(pred - target) * mask) / jnp.maximum(jnp.sum(mask), 1.0)


class HexPolicy:
    def __init__(self, config: HexConfig, *, vlm_factory: VLMFactory | None = None):
        self.config = config
        self._vlm_factory = vlm_factory

    def _build(self, key: jax.Array) -> HexModel:
        return HexModel(self.config, rngs=nnx.Rngs(key), vlm_factory=self._vlm_factory)

    @functools.cached_property
    def _abstract(self) -> tuple[nnx.GraphDef, nnx.State]:
        return nnx.split(nnx.eval_shape(lambda: self._build(jax.random.key(0))))

    @property
    def graphdef(self) -> nnx.GraphDef:
        return self._abstract[0]

    def abstract_params(self) -> nnx.State:
        """Parameter shapes and dtypes (``jax.ShapeDtypeStruct``), no memory allocated."""
        return self._abstract[1]

    def init(self, key: jax.Array, *, jit: bool = False) -> nnx.State:
        """Freshly initialised float32 parameters: drawn on the host (NumPy, seeded from ``key``),
        or with ``jit=True`` by ``jax.random`` in one compiled program on the default device
        (faster for big models on an accelerator; other values). See ``hexjax.vla.layers``."""
        if jit:
            return jax.jit(lambda k: nnx.split(self._build(k))[1])(key)
        return nnx.split(self._build(key))[1]

    def model(self, params: nnx.State) -> HexModel:
        return nnx.merge(self.graphdef, params)

    def init_cache(self, batch_size: int) -> HistoryCache:
        """An empty history cache: every slot invalid, as at the start of an episode."""
        v = self.config.vlm
        return HistoryCache.empty(batch_size, self.config.cache_slots, v.num_query_tokens, v.width)

    # ----- training -------------------------------------------------------------------------

    def _encode_with_history(self, model: HexModel, batch: Batch) -> tuple[VLMOutput, HistoryCache]:
        """One VLM pass over the current and the K history frames (as the release trains); only
        the history frames' query features are kept from them. The no-history ablation encodes
        the current frame alone and leaves the past slots empty."""
        obs, slots = batch.obs, self.config.cache_slots
        b = obs.batch_size
        k = self.config.history if self.config.use_history else 0
        history = batch.history_image[:, self.config.history - k :]  # (B, k, Hi, Wi, 3)
        frames = jnp.concatenate([history, obs.image[:, None]], axis=1)  # (B, k+1, Hi, Wi, 3)
        frames = frames.reshape((b * (k + 1),) + obs.image.shape[1:])
        tokens = jnp.repeat(obs.tokens, k + 1, axis=0)
        token_mask = jnp.repeat(obs.token_mask, k + 1, axis=0)
        out = model.vlm(frames, tokens, token_mask)
        current = jax.tree.map(lambda x: x.reshape((b, k + 1) + x.shape[1:])[:, -1], out)
        queries = out.queries.reshape((b, k + 1) + out.queries.shape[1:])  # (B, k+1, Nq, D)
        queries = jnp.pad(queries, [(0, 0), (slots - k - 1, 0), (0, 0), (0, 0)])
        valid = jnp.concatenate(
            [batch.history_valid[:, self.config.history - k :], jnp.ones((b, 1), bool)], axis=1
        )
        valid = jnp.pad(valid, [(0, 0), (slots - k - 1, 0)])  # empty slots are invalid
        return current, HistoryCache(queries=queries.astype(jnp.float32), valid=valid)

    def _upp(self, model: HexModel, obs: Observation, memory, memory_mask, key) -> UPPOutput:
        if model.upp is None:  # the no-UPP ablation
            return no_upp_output(self.config, obs.batch_size)
        return model.upp(
            obs.state,
            obs.state_mask,
            obs.part_present,
            obs.embodiment_id,
            memory,
            memory_mask,
            key=key,
        )

    def _action_loss(
        self, model, batch, memory, memory_mask, state_tokens, key_noise, key_time, key_drop
    ) -> jax.Array:
        """Flow-matching L_a, averaged over ``noise_repeats`` fresh (noise, lambda) draws."""
        cfg, obs = self.config, batch.obs
        b, t = batch.actions.shape[:2]
        r, flat = cfg.action.noise_repeats, cfg.num_parts * cfg.action_dim
        dim_mask = obs.action_dim_mask.reshape(b, 1, flat)
        valid = batch.action_mask.reshape(b, t, flat)
        # entries outside the mask (undriven dims, steps past the episode end) never reach the
        # model: they are zero in the data, pure noise in x_t, and out of the loss
        data = jnp.where(valid, batch.actions.reshape(b, t, flat), 0.0)  # (B, T, A)
        noise = jax.random.normal(key_noise, (r, b, t, flat)) * dim_mask
        lam = sample_time(key_time, (r, b), cfg.action.time_sampling)  # (R, B)
        x_t = interpolate(noise, data[None], lam)  # (R, B, T, A)
        keys = None if key_drop is None else jax.random.split(key_drop, r)

        def velocity(x, la, k):
            return model.action(x, la, obs.embodiment_id, memory, memory_mask, state_tokens, k)

        # The VL and UPP memories are shared by the repeats: vmap keeps them unbatched.
        v = jax.vmap(velocity, in_axes=(0, 0, None if keys is None else 0))(x_t, lam, keys)
        mask = jnp.broadcast_to(valid[None], v.shape)
        return masked_mse(v, target_velocity(noise, data[None]), mask)

    def loss(
        self,
        params: nnx.State,
        batch: Batch,
        rng: jax.Array,
        *,
        stage: Stage = "joint",
        deterministic: bool = False,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Scalar training loss and its terms. ``deterministic`` turns dropout off."""
        cfg, obs = self.config, batch.obs
        model = self.model(params)
        key_drop, key_noise, key_time = jax.random.split(rng, 3)
        key_drop = None if deterministic else key_drop
        vl, cache = self._encode_with_history(model, batch)
        memory, memory_mask = model.memory(vl, cache)
        upp = self._upp(model, obs, memory, memory_mask, sub_key(key_drop, 0))
        total, metrics = jnp.zeros(()), {}
        if cfg.use_upp:
            n = cfg.upp.predicted_steps  # the release's convention supervises one step fewer
            state_loss = masked_mse(
                upp.future_states, batch.future_state[:, :n], batch.future_mask[:, :n]
            )
            total = cfg.state_loss_weight * state_loss + cfg.upp.moe.aux_weight * upp.aux_loss
            metrics = {"loss/state": state_loss, "loss/moe_balance": upp.aux_loss}
        elif stage == "upp_warmup":
            raise ConfigError("stage 'upp_warmup' needs the UPP (config.use_upp is False)")
        if stage == "joint":
            action_loss = self._action_loss(
                model,
                batch,
                memory,
                memory_mask,
                upp.tokens,
                key_noise,
                key_time,
                sub_key(key_drop, 1),
            )
            total = total + action_loss
            metrics["loss/action"] = action_loss
        elif stage != "upp_warmup":
            raise ValueError(f"unknown stage {stage!r}; valid: 'joint', 'upp_warmup'")
        metrics["loss/total"] = total
        return total, metrics

    # ----- inference ------------------------------------------------------------------------

    def sample_actions(
        self,
        params: nnx.State,
        obs: Observation,
        cache: HistoryCache,
        rng: jax.Array,
        *,
        num_steps: int | None = None,
    ) -> PolicyOutput:
        """One control step: encode the frame once, update the cache, denoise an action chunk
        with ``num_steps`` Euler steps (``config.action.flow_steps`` by default). The action
        expert's cross-attention keys and values of the VL memory and the UPP tokens are
        projected once, before the Euler loop, and reused by every flow step, and what each step
        takes from its flow time alone is computed for all of them before the loop too."""
        cfg = self.config
        model = self.model(params)
        b, t, flat = obs.batch_size, cfg.action.chunk_len, cfg.num_parts * cfg.action_dim
        vl = model.vlm(obs.image, obs.tokens, obs.token_mask)
        cache = cache.push(vl.queries)
        memory, memory_mask = model.memory(vl, cache)
        upp = self._upp(model, obs, memory, memory_mask, None)
        dim_mask = obs.action_dim_mask.reshape(b, 1, flat)
        # per block, fixed over the flow steps
        kv = model.action.memory_kv(memory, upp.tokens, memory_mask)
        steps = num_steps or cfg.action.flow_steps
        # what each flow step takes from its lambda alone, for all the steps in one batch
        times = jax.vmap(model.action.time_conditioning)(step_times(steps, b))

        def velocity(x, lam, time):
            v = model.action(x, lam, obs.embodiment_id, None, memory_mask, None, kv=kv, time=time)
            return v * dim_mask  # padded dims stay exactly zero

        x0 = jax.random.normal(rng, (b, t, flat)) * dim_mask
        actions = euler_sample(velocity, x0, steps, unroll=cfg.action.unroll_flow, per_step=times)
        return PolicyOutput(
            actions=actions.reshape(b, t, cfg.num_parts, cfg.action_dim),
            future_states=upp.future_states,
            routing=upp.routing,
            cache=cache,
        )
