"""The VLM behind an interface, and the built-in backbone HEX trains from scratch.

HEX runs one VLM pass per control step over ``[L, V_t, Q_t]`` (language tokens, current image
tokens, learned query tokens) and keeps the last-layer features: ``L'`` and ``V'`` go to the
memory of the UPP and the action expert, ``Q'_t`` goes into the history cache.

Anything that satisfies ``VLMBackbone`` (a pretrained Qwen3-VL port, say) can replace
``TransformerVLM``: pass a factory to ``HexPolicy(config, vlm_factory=...)``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import nnx, struct
from jaxtyping import Array, Bool, Float, Int, UInt8

from hexjax.errors import ConfigError
from hexjax.vla.batch import image_to_float
from hexjax.vla.config import VLMConfig
from hexjax.vla.layers import (
    Attention,
    GeluMLP,
    LayerNorm,
    RMSNorm,
    SwiGLU,
    linear,
    normal_init,
    param,
    scan_blocks,
    stack_blocks,
)


@struct.dataclass
class VLMOutput:
    """Last-layer VLM features of one frame."""

    features: Float[Array, "B N D"]  # [L'; V'] (N = L + Nv)
    mask: Bool[Array, "B N"]  # False on padded text tokens
    queries: Float[Array, "B Nq D"]  # Q'_t


@runtime_checkable
class VLMBackbone(Protocol):
    """A vision-language model as HEX uses it: one frame and an instruction in, features out."""

    width: int  # D of every output feature
    num_query_tokens: int  # Nq

    def __call__(
        self,
        image: UInt8[Array, "B Hi Wi 3"],
        tokens: Int[Array, "B L"],
        token_mask: Bool[Array, "B L"],
        *,
        key: jax.Array | None = None,
    ) -> VLMOutput: ...


class VisionBlock(nnx.Module):
    def __init__(self, cfg: VLMConfig, *, dtype, rngs: nnx.Rngs):
        self.norm1 = LayerNorm(cfg.vision_width, eps=1e-6)
        self.attn = Attention(
            cfg.vision_width,
            num_heads=cfg.vision_heads,
            head_dim=cfg.vision_width // cfg.vision_heads,
            qkv_bias=True,
            implementation=cfg.attention,
            dtype=dtype,
            rngs=rngs,
        )
        self.norm2 = LayerNorm(cfg.vision_width, eps=1e-6)
        self.mlp = GeluMLP(cfg.vision_width, cfg.vision_mlp_dim, dtype=dtype, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class LMBlock(nnx.Module):
    """Qwen3-style decoder layer: RMSNorm, GQA with QK-norm and RoPE, SwiGLU."""

    def __init__(self, cfg: VLMConfig, *, dtype, rngs: nnx.Rngs):
        self.norm1 = RMSNorm(cfg.width)
        self.attn = Attention(
            cfg.width,
            num_heads=cfg.num_heads,
            head_dim=cfg.head_dim,
            num_kv_heads=cfg.num_kv_heads,
            qk_norm=True,
            implementation=cfg.attention,
            dtype=dtype,
            rngs=rngs,
        )
        self.norm2 = RMSNorm(cfg.width)
        self.mlp = SwiGLU(cfg.width, cfg.mlp_dim, dtype=dtype, rngs=rngs)

    def __call__(self, x, mask, positions, theta):
        x = x + self.attn(
            self.norm1(x), key_mask=mask, causal=True, positions=positions, rope_theta=theta
        )
        return x + self.mlp(self.norm2(x))


class TransformerVLM(nnx.Module):
    """ViT (patches -> k x k merger) feeding a causal decoder LM over [text, image, queries]."""

    def __init__(self, cfg: VLMConfig, *, dtype=jnp.float32, remat: bool = False, rngs: nnx.Rngs):
        self.cfg, self.dtype, self.remat = cfg, dtype, remat
        self.width, self.num_query_tokens = cfg.width, cfg.num_query_tokens
        p, k, dv = cfg.patch_size, cfg.spatial_merge, cfg.vision_width
        grid = cfg.image_size // p
        self.patch_embed = linear(p * p * 3, dv, dtype=dtype, rngs=rngs)
        self.vision_pos = param(rngs, (grid * grid, dv))
        self.vision_blocks = stack_blocks(
            lambda r: VisionBlock(cfg, dtype=dtype, rngs=r), cfg.vision_depth, rngs
        )
        self.merge_norm = LayerNorm(dv, eps=1e-6)
        self.merger = GeluMLP(k * k * dv, k * k * dv, dout=cfg.width, dtype=dtype, rngs=rngs)
        self.embed = nnx.Embed(
            cfg.vocab_size, cfg.width, dtype=dtype, embedding_init=normal_init(0.02), rngs=rngs
        )
        self.query_tokens = param(rngs, (cfg.num_query_tokens, cfg.width))
        self.lm_blocks = stack_blocks(lambda r: LMBlock(cfg, dtype=dtype, rngs=r), cfg.depth, rngs)
        self.final_norm = RMSNorm(cfg.width)

    def encode_image(self, image: UInt8[Array, "B Hi Wi 3"]) -> Float[Array, "B Nv D"]:
        cfg = self.cfg
        if image.shape[1:] != (cfg.image_size, cfg.image_size, 3):
            raise ConfigError(
                f"image of shape {image.shape[1:]} but config.vlm.image_size is "
                f"{cfg.image_size} (expected ({cfg.image_size}, {cfg.image_size}, 3))"
            )
        b = image.shape[0]
        p, k, g = cfg.patch_size, cfg.spatial_merge, cfg.image_size // cfg.patch_size
        x = image_to_float(image, self.dtype)
        x = x.reshape(b, g, p, g, p, 3).transpose(0, 1, 3, 2, 4, 5).reshape(b, g * g, p * p * 3)
        x = self.patch_embed(x) + self.vision_pos[...].astype(self.dtype)  # (B, Np, Dv)
        x = scan_blocks(
            self.vision_blocks,
            lambda blk, h, _: blk(h),
            x,
            cfg.vision_depth,
            None,
            remat=self.remat,
            unroll=cfg.unroll_layers,
        )
        x = self.merge_norm(x)
        # k x k neighbouring patches -> one token: (B, g/k, k, g/k, k, Dv) -> (B, Nv, k*k*Dv)
        x = x.reshape(b, g // k, k, g // k, k, -1).transpose(0, 1, 3, 2, 4, 5)
        return self.merger(x.reshape(b, (g // k) ** 2, -1))  # (B, Nv, D)

    def __call__(self, image, tokens, token_mask, *, key=None) -> VLMOutput:
        del key  # no dropout in the backbone
        cfg = self.cfg
        b, n_text = tokens.shape
        vision = self.encode_image(image)  # (B, Nv, D)
        queries = jnp.broadcast_to(
            self.query_tokens[...].astype(self.dtype), (b, cfg.num_query_tokens, cfg.width)
        )
        x = jnp.concatenate([self.embed(tokens), vision, queries], axis=1)  # (B, N + Nq, D)
        mask = jnp.concatenate(
            [token_mask, jnp.ones((b, vision.shape[1] + cfg.num_query_tokens), bool)], axis=1
        )
        positions = jnp.maximum(jnp.cumsum(mask, axis=1) - 1, 0)  # padding takes no position

        def body(blk, h, _):
            return blk(h, mask, positions, cfg.rope_theta)

        x = scan_blocks(
            self.lm_blocks, body, x, cfg.depth, None, remat=self.remat, unroll=cfg.unroll_layers
        )
        x = self.final_norm(x)
        n = n_text + vision.shape[1]
        return VLMOutput(features=x[:, :n], mask=mask[:, :n], queries=x[:, n:])
