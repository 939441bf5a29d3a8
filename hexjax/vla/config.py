"""Configuration of the HEX policy: frozen dataclasses, one per component, and named presets.

``HexConfig`` owns everything needed to build the model (``HexPolicy(config)``) and to make
inputs of the right shapes (``config.fake_obs()``, ``config.fake_batch()``). Presets are
registered by name: ``get_config("tiny" | "small" | "paper")``.

Where the paper and the authors' release (``Open-X-Humanoid/HEX``) disagree, the field is a switch
whose default follows the paper; the field's comment names both. Where the paper is silent the
release's value is used and the comment says so.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from hexjax.embodiment.parts import MAX_PART_ACTION_DIM, MAX_PART_STATE_DIM, NUM_PARTS
from hexjax.errors import ConfigError, UnknownNameError

Convention = Literal["paper", "official"]
DType = Literal["float32", "bfloat16"]
# jax.nn.dot_product_attention's implementation: "xla" anywhere; "cudnn" (one fused kernel per
# attention, fewer launches at batch 1) on an NVIDIA GPU with bfloat16 compute only.
AttentionImpl = Literal["xla", "cudnn"]


def _check(ok: bool, msg: str) -> None:
    if not ok:
        raise ConfigError(msg)


@dataclasses.dataclass(frozen=True)
class VLMConfig:
    """The built-in vision-language backbone (decoder LM over [text, image, query] tokens).

    ``paper`` mirrors the shapes of Qwen3-VL-2B-Instruct (LM 28 x 2048 with GQA 16/8 heads, SwiGLU
    6144, vocabulary 151,936; ViT 24 x 1024, patch 16, 2 x 2 patch merger) without DeepStack or
    multimodal RoPE, so that a pretrained VLM can later be plugged behind ``VLMBackbone``.
    """

    width: int = 2048  # D_vl: LM hidden size, also the width of every VL feature
    depth: int = 28  # LM decoder layers
    num_heads: int = 16  # LM query heads
    num_kv_heads: int = 8  # LM key/value heads (grouped-query attention)
    head_dim: int = 128  # LM width of each attention head
    mlp_dim: int = 6144  # SwiGLU intermediate size
    vocab_size: int = 151_936  # >= ByteTokenizer.vocab_size (259); Qwen's size for the paper
    max_text_len: int = 48  # L: instruction tokens, padded
    rope_theta: float = 1_000_000.0  # RoPE base of the LM's token positions
    image_size: int = 224  # head camera, square, Hi = Wi
    patch_size: int = 16  # ViT patch side in pixels
    spatial_merge: int = 2  # k x k neighbouring patches merged into one LM token
    vision_width: int = 1024  # ViT hidden size
    vision_depth: int = 24  # ViT layers
    vision_heads: int = 16  # ViT attention heads (each vision_width / vision_heads wide)
    vision_mlp_dim: int = 4096  # ViT GELU MLP inner size
    # Query tokens appended after the image (Q_t). The paper writes one query "token" Q_t
    # without a count; the release takes the last 8 hidden states per frame: 8.
    num_query_tokens: int = 8
    # Inference only, same numbers: write the layer stacks out instead of looping over them (see
    # hexjax.vla.layers.scan_blocks). Off: one compiled layer per stack, fast compiles.
    unroll_layers: bool = False
    # Attention kernel of the ViT and the LM: "xla" anywhere; "cudnn" (one fused kernel per
    # attention, fewer launches at batch 1) on an NVIDIA GPU with bfloat16 compute only.
    attention: AttentionImpl = "xla"

    @property
    def num_vision_tokens(self) -> int:
        side = self.image_size // (self.patch_size * self.spatial_merge)
        return side * side

    def __post_init__(self):
        _check(self.head_dim > 0 and self.width > 0, "vlm.width and vlm.head_dim must be > 0")
        _check(
            self.num_heads % self.num_kv_heads == 0,
            f"vlm.num_heads ({self.num_heads}) must be a multiple of num_kv_heads "
            f"({self.num_kv_heads})",
        )
        _check(
            self.image_size % (self.patch_size * self.spatial_merge) == 0,
            f"vlm.image_size ({self.image_size}) must be a multiple of patch_size * "
            f"spatial_merge ({self.patch_size * self.spatial_merge})",
        )
        _check(
            self.vision_width % self.vision_heads == 0,
            "vlm.vision_width must be a multiple of vlm.vision_heads",
        )
        _check(self.vocab_size >= 259, "vlm.vocab_size must be >= 259 (the byte tokenizer's)")
        _check(self.num_query_tokens >= 1, "vlm.num_query_tokens must be >= 1")


@dataclasses.dataclass(frozen=True)
class MoEConfig:
    """Morphology-aware MoE around the UPP backbone (one before, one after)."""

    num_experts: int = 16  # routed experts
    # Paper: 2 shared experts. Release: one shared SwiGLU of twice the width. Two SwiGLUs summed
    # are exactly one SwiGLU of doubled intermediate size (concatenate the weights), so both
    # are this one module; no switch is needed.
    num_shared_experts: int = 2
    expert_mlp_dim: int = 1536  # SwiGLU intermediate size of each expert (release)
    top_k: int = 1  # top-1 softmax routing (paper)
    aux_weight: float = 0.01  # load-balancing loss weight (paper)
    # "dense": every expert on every token, then the chosen one kept (E x the expert FLOPs; at
    # the paper's size ~5 TFLOP of a ~75 TFLOP training step, ~0.1 TFLOP per inference).
    # "sort": tokens sorted by expert through jax.lax.ragged_dot (top-1 FLOPs where the backend
    # has a grouped matmul) but not vmappable: ragged_dot's batching rule needs every operand
    # batched, and the expert weights are not.
    dispatch: Literal["dense", "sort"] = "dense"

    def __post_init__(self):
        _check(self.top_k == 1, "moe.top_k: only top-1 routing (the paper's) is implemented")
        _check(self.num_experts >= 1 and self.num_shared_experts >= 0, "moe expert counts >= 0")


@dataclasses.dataclass(frozen=True)
class UPPConfig:
    """Unified Proprioceptive Predictor: part tokens x time slots, MoE, interleaved transformer."""

    width: int = 768  # d: part-latent width
    depth: int = 4  # even layers cross-attend to VL features, odd layers self-attend (release)
    num_heads: int = 8  # attention heads
    head_dim: int = 96  # width of each attention head
    mlp_dim: int = 3072  # GEGLU inner size (4 x width, diffusers' default the release uses)
    dropout: float = 0.1  # dropout rate of the attention and GEGLU outputs (training only)
    horizon: int = 50  # tau_p: future state steps supervised by L_s (H of future_state)
    # Paper: the current part tokens plus tau_p = 50 future query slots (51 time slots).
    # Release: 50 time slots in all (current + 49 future); L_s then covers future steps 1..49.
    horizon_convention: Convention = "paper"
    moe: MoEConfig = MoEConfig()  # the morphology-aware MoE layers before and after the blocks
    attention: AttentionImpl = "xla"  # attention kernel of the UPP blocks, as VLMConfig.attention

    @property
    def time_slots(self) -> int:
        return self.horizon + 1 if self.horizon_convention == "paper" else self.horizon

    @property
    def predicted_steps(self) -> int:
        return self.time_slots - 1

    def __post_init__(self):
        _check(self.depth >= 1, "upp.depth must be >= 1")
        _check(self.horizon >= 2, "upp.horizon must be >= 2")
        _check(0.0 <= self.dropout < 1.0, "upp.dropout must be in [0, 1)")


@dataclasses.dataclass(frozen=True)
class ActionConfig:
    """Flow-matching action expert (DiT with dual cross-attention and gated fusion)."""

    width: int = 768  # DiT-B: 12 heads x 64 (release's DiT-B table)
    num_layers: int = 16  # "16-layer DiT-B" (paper; release config num_layers: 16)
    # The release builds num_layers // 2 = 8 blocks, each holding the cross- and self-attention
    # that GR00T's interleaved DiT counts as two layers. That reading is the one that gives the
    # paper's own total of 2.4B parameters (2.39B; 16 whole blocks would give 2.52B), so it is the
    # default. layers_per_block = 1 builds 16 whole blocks (the literal reading).
    layers_per_block: int = 2
    num_heads: int = 12  # attention heads (DiT-B: 12)
    head_dim: int = 64  # width of each attention head (DiT-B: 64)
    mlp_dim: int = 3072  # GELU feed-forward, 4 x width
    # The paper's "hidden size 1024" is the release's hidden_size / output_dim: the DiT's output
    # projection and the width of the per-embodiment action decoder MLP.
    output_dim: int = 1024
    dropout: float = 0.2  # release
    chunk_len: int = 100  # T: action chunk (paper)
    # Paper: g = sigmoid(W_g [h_vl; h_p; x]) per channel, F = h_vl + g * h_p.
    # Release: one sigmoid gate per token times a ramp linspace(0, 1, T) over the chunk.
    gate: Convention = "paper"
    # Paper: lambda ~ U(0, 1). Release (GR00T): lambda = (0.999 - Beta(1.5, 1)) / 0.999.
    time_sampling: Literal["uniform", "beta"] = "uniform"
    time_buckets: int = 1000  # lambda -> floor(lambda * 1000) for the time embedding (release)
    noise_repeats: int = 8  # fresh (noise, lambda) draws per sample in training (release)
    flow_steps: int = 4  # Euler steps at inference, from lambda = 0 (release; paper silent)
    # Inference only, same numbers: write the Euler steps out instead of looping over them (see
    # hexjax.vla.flow.euler_sample). Off: one copy of the DiT in the program, fast compiles.
    unroll_flow: bool = False
    unroll_layers: bool = False  # the DiT blocks written out, as VLMConfig.unroll_layers
    # Inference only, same numbers: each block's two cross-attentions as one masked attention
    # over both memories (hexjax.vla.action_expert.JointMemory): half the cross-attention kernels of
    # a flow step, for logits twice as wide; for batch-1 latency, where launches dominate.
    joint_cross_attention: bool = False
    attention: AttentionImpl = "xla"  # attention kernel of the DiT blocks, as VLMConfig.attention
    # Inference only, same numbers: "pallas" runs each DiT block of sample_actions as five fused
    # kernels (hexjax.vla.fused_dit; Triton on an NVIDIA GPU, Pallas' interpreter elsewhere), the
    # blocks written out; "xla" as XLA compiles them. Training always takes XLA's path. On an
    # H200 the first versions of "pallas" took small's call from 2.9-3.0 to 6.5-9.7 ms and then
    # 3.4 ms (BENCHMARKS.md); the present one is untimed.
    kernel: Literal["xla", "pallas"] = "xla"
    kernel_warps: int = 4  # "pallas" only: warps per program of the fused kernels
    # "pallas" only: programs per row block of action tokens in the block's FFN kernel, at most
    # (the largest count that divides the FFN's 64-wide chunks): each runs 1 / split of the
    # FFN, and the next block's kernels add up the split partial sums
    kernel_split: int = 4
    # "pallas" only: Triton's software pipelining of the kernels' loops (the softmax's key
    # steps, the FFN's hidden steps): 1 runs each step's loads before its products, 2 or more
    # loads the next steps' operands while the current ones multiply
    kernel_stages: int = 2

    @property
    def num_blocks(self) -> int:
        return self.num_layers // self.layers_per_block

    def __post_init__(self):
        _check(self.layers_per_block in (1, 2), "action.layers_per_block must be 1 or 2")
        _check(self.num_blocks >= 1, "action: the DiT needs at least one block")
        _check(self.chunk_len >= 2, "action.chunk_len must be >= 2")
        _check(
            self.noise_repeats >= 1 and self.flow_steps >= 1,
            "action.noise_repeats and action.flow_steps must be >= 1",
        )
        _check(0.0 <= self.dropout < 1.0, "action.dropout must be in [0, 1)")
        _check(self.kernel in ("xla", "pallas"), "action.kernel must be 'xla' or 'pallas'")
        _check(
            self.kernel_warps in (1, 2, 4, 8, 16)
            and self.kernel_split >= 1
            and self.kernel_stages >= 1,
            "action.kernel_warps must be a power of two up to 16, kernel_split and "
            "kernel_stages >= 1",
        )
        if self.kernel == "pallas":
            from hexjax.vla.fused_dit import check_sizes

            why = check_sizes(self.width, self.head_dim, self.mlp_dim)
            _check(why is None, f"action.kernel 'pallas': {why}; change it or use 'xla'")
            _check(
                not self.joint_cross_attention,
                "action.kernel 'pallas' fuses both cross-attentions itself; set "
                "action.joint_cross_attention to False",
            )


@dataclasses.dataclass(frozen=True)
class HexConfig:
    """The whole HEX policy. Compose variants with ``dataclasses.replace``.

    The ``use_*`` switches are the ablations of the paper's Table 4 (all on = full HEX).
    """

    name: str = "paper"  # the preset it came from (tiny, small, paper); checkpoints record it
    vlm: VLMConfig = VLMConfig()
    upp: UPPConfig = UPPConfig()
    action: ActionConfig = ActionConfig()
    num_embodiments: int = 8  # size of the encoder/decoder banks (the paper mixes 7)
    num_parts: int = NUM_PARTS  # P, canonical slots (hexjax.embodiment.parts)
    state_dim: int = MAX_PART_STATE_DIM  # Ds, padded per-part state width
    action_dim: int = MAX_PART_ACTION_DIM  # Da, padded per-part action width
    history: int = 2  # tau_v: past frames whose query features are cached (paper)
    state_loss_weight: float = 1.0  # alpha in L = L_a + alpha L_s (release; paper leaves open)
    compute_dtype: DType = "float32"  # "bfloat16" for mixed-precision training or inference
    remat: bool = False  # rematerialise each transformer block in the backward pass
    use_history: bool = True  # False: only the current frame's queries join the VL memory
    use_upp: bool = True  # False: no UPP and no L_s; the action expert sees the VL memory only
    # False: a dense SwiGLU, as wide as one routed plus the shared experts, in place of each MoE
    # layer of the UPP.
    use_moe: bool = True

    def __post_init__(self):
        _check(self.num_embodiments >= 1, "num_embodiments must be >= 1")
        _check(self.history >= 0, "history (tau_v) must be >= 0")

    @property
    def cache_slots(self) -> int:
        return self.history + 1

    def written_out(self, on: bool = True) -> HexConfig:
        """This config with the Euler loop and every layer stack written out (``on``) or looped:
        the same numbers from another program (``unroll_flow``, ``unroll_layers``). Written out,
        ``small``'s batch-1 sampler took 5.3 ms instead of 6.2 ms on an H100 (2026-12-15), for a
        compile about 2.4 times as long."""
        return dataclasses.replace(
            self,
            vlm=dataclasses.replace(self.vlm, unroll_layers=on),
            action=dataclasses.replace(self.action, unroll_flow=on, unroll_layers=on),
        )

    def fake_obs(self, batch_size: int = 1, seed: int = 0):
        """A deterministic ``Observation`` of this config's shapes (mixed embodiments)."""
        from hexjax.vla.fake import fake_obs

        return fake_obs(self, batch_size, seed)

    def fake_batch(self, batch_size: int = 2, seed: int = 0):
        """A deterministic training ``Batch`` of this config's shapes (mixed embodiments)."""
        from hexjax.vla.fake import fake_batch

        return fake_batch(self, batch_size, seed)


def tiny() -> HexConfig:
    """Seconds-scale CPU model for tests and the CPU benchmark (~0.65M parameters)."""
    return HexConfig(
        name="tiny",
        vlm=VLMConfig(
            width=32,
            depth=1,
            num_heads=2,
            num_kv_heads=1,
            head_dim=16,
            mlp_dim=64,
            vocab_size=259,
            max_text_len=16,
            image_size=96,
            patch_size=16,
            spatial_merge=2,
            vision_width=32,
            vision_depth=1,
            vision_heads=2,
            vision_mlp_dim=64,
            num_query_tokens=2,
        ),
        upp=UPPConfig(
            width=32,
            depth=2,
            num_heads=2,
            head_dim=16,
            mlp_dim=64,
            dropout=0.0,
            moe=MoEConfig(num_experts=4, num_shared_experts=1, expert_mlp_dim=32),
        ),
        # Wider than the driven action dims (43 in the fake layouts): every action token's
        # hidden state carries that step's whole noisy action through to the velocity.
        action=ActionConfig(
            width=64,
            num_layers=2,
            layers_per_block=1,
            num_heads=4,
            head_dim=16,
            mlp_dim=128,
            output_dim=128,
            dropout=0.0,
            noise_repeats=1,
        ),
        num_embodiments=4,
    )


def small() -> HexConfig:
    """A ~51M-parameter model trainable from scratch on one GPU (byte tokenizer vocabulary)."""
    return HexConfig(
        name="small",
        vlm=VLMConfig(
            width=384,
            depth=6,
            num_heads=6,
            num_kv_heads=2,
            head_dim=64,
            mlp_dim=1024,
            vocab_size=259,
            max_text_len=48,
            image_size=96,
            patch_size=16,
            spatial_merge=2,
            vision_width=256,
            vision_depth=4,
            vision_heads=4,
            vision_mlp_dim=1024,
            num_query_tokens=8,
        ),
        upp=UPPConfig(
            width=256,
            depth=4,
            num_heads=4,
            head_dim=64,
            mlp_dim=1024,
            moe=MoEConfig(num_experts=16, num_shared_experts=2, expert_mlp_dim=512),
        ),
        action=ActionConfig(
            width=256,
            num_layers=8,
            layers_per_block=1,
            num_heads=4,
            head_dim=64,
            mlp_dim=1024,
            output_dim=256,
            noise_repeats=4,
        ),
    )


def paper() -> HexConfig:
    """The paper's model (~2.4B parameters): build it abstractly with ``abstract_params``."""
    return HexConfig(name="paper", remat=True)


_PRESETS = {"tiny": tiny, "small": small, "paper": paper}


def names() -> tuple[str, ...]:
    """Registered preset names."""
    return tuple(_PRESETS)


def get_config(name: str) -> HexConfig:
    """The preset called ``name``; an ``UnknownNameError`` lists the valid ones."""
    if name not in _PRESETS:
        raise UnknownNameError("config", name, _PRESETS)
    return _PRESETS[name]()
