"""Benchmark of the HEX policy: inference latency, training throughput, MFU, peak memory.

    python bench/bench_vla.py --config tiny                     # CPU smoke run
    python bench/bench_vla.py --config small paper --json bench.json

For each config:
  * ``sample_actions`` latency, jitted, one observation, the config's chunk (100 steps), for each
    ``--flow-steps`` (4 and 10) and each ``--dtypes`` (float32; bfloat16 with parameters stored
    in bfloat16) and each ``--unroll`` (the Euler loop and the layer stacks as scans, or all
    written out: ``action.unroll_flow`` and the ``unroll_layers`` switches) and each
    ``--attention`` (XLA's attention or cuDNN's fused kernel, bfloat16 only) and each
    ``--joint`` (the DiT's two cross-attentions as two attentions or one masked attention over
    both memories: ``action.joint_cross_attention``) and each ``--kernel`` (the DiT blocks as
    XLA's ops or fused Pallas kernels: ``action.kernel``, in each ``--fused`` variant of its
    settings), the history cache carried from call to call as in a rollout (``--carry``:
    returned in new buffers, or donated with the key so that no argument moves between calls,
    or ``LoadedPolicy.act``), with ``host_ms``: what the same arguments cost a compiled program
    that does nothing with them (flattening them, dispatch, a new key);
  * one training step (AdamW, the joint loss, ``noise_repeats`` draws, bfloat16 compute with
    float32 parameters unless ``--train-dtype``): samples/s and an MFU estimate (model FLOPs
    counted analytically, top-1 MoE, over the card's dense bf16 peak);
  * memory: XLA's own account of each compiled program (arguments + temporaries), and where the
    device reports it, ``memory_stats()["peak_bytes_in_use"]`` read after inference and again
    after training (a process-wide peak, so the training figure includes inference's).
Results print as a table and, with ``--json PATH``, as JSON.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import statistics
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from hexjax.vla import HexConfig, HexPolicy, cast_params, get_config, param_breakdown, param_count
from hexjax.vla.checkpoint import bind_params
from hexjax.vla.optim import OptimConfig, init_train_state, make_train_step
from hexjax.vla.program import executed_dots

# dense bf16 tensor-core peak (FLOP/s) by device kind substring
PEAK_BF16 = {"H100": 989.4e12, "H200": 989.4e12, "A100": 312e12, "RTX 4090": 165.2e12}


def peak_flops(device) -> float | None:
    kind = getattr(device, "device_kind", "")
    return next((v for k, v in PEAK_BF16.items() if k in kind), None)


def peak_bytes(device) -> int | None:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    return None if not stats else stats.get("peak_bytes_in_use")


def program_bytes(compiled) -> int | None:
    m = compiled.memory_analysis()
    if m is None:
        return None
    return int(
        m.argument_size_in_bytes
        + m.temp_size_in_bytes
        + m.output_size_in_bytes
        - m.alias_size_in_bytes
    )


def timed(fn, iters: int) -> list[float]:
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return times


def train_flops(cfg: HexConfig, params, batch: int) -> float:
    """Model FLOPs of one training step: 6 x active parameters x tokens per component (forward
    2, backward 4), top-1 MoE experts only, rematerialisation not counted (the MFU convention)."""
    g = param_breakdown(params, depth=2)
    v, u, a = cfg.vlm, cfg.upp, cfg.action
    frames = batch * (cfg.history + 1)
    patches = (v.image_size // v.patch_size) ** 2
    lm_tokens = v.max_text_len + v.num_vision_tokens + v.num_query_tokens
    upp_tokens = cfg.num_parts * u.time_slots
    expert = 3 * u.width * u.moe.expert_mlp_dim
    moe_active = 2 * (expert * (1 + u.moe.num_shared_experts) + u.width * u.moe.num_experts)
    upp_dense = g["upp/blocks"] + moe_active
    dit = (
        g["action/blocks"]
        + g["action/enc1"]
        + g["action/enc2"]
        + g["action/enc3"]
        + g["action/proj_out"]
        + g["action/dec1"]
        + g["action/dec2"]
    )
    fwd = 2 * (
        frames * (g["vlm/vision_blocks"] + g["vlm/patch_embed"]) * patches
        + frames * g["vlm/merger"] * v.num_vision_tokens
        + frames * g["vlm/lm_blocks"] * lm_tokens
        + batch * upp_dense * upp_tokens
        + batch * a.noise_repeats * dit * a.chunk_len
    )
    return 3.0 * fwd


def _rollout(compiled, params, obs, cache):
    """A call of the compiled sampler that carries the cache on, as a rollout does."""
    state = {"cache": cache, "i": 0}

    def call():
        state["i"] += 1
        out = compiled(params, obs, state["cache"], jax.random.key(state["i"]))
        state["cache"] = out.cache
        return out.actions

    return call


def _donating_step(policy: HexPolicy):
    """The sampler as a control loop's step that hands its cache and key over: ``(params, obs,
    cache, key) -> (out, key)``, with the cache and the key donated, so each comes back in the
    buffer it went in with (a new key is split off inside)."""

    def step(params, obs, cache, key, *, num_steps):
        key, sub = jax.random.split(key)
        return policy.sample_actions(params, obs, cache, sub, num_steps=num_steps), key

    return jax.jit(step, static_argnames="num_steps", donate_argnames=("cache", "key"))


def _donated_rollout(compiled, params, obs, cache):
    """``_rollout`` for ``_donating_step``: every argument of every call sits where it sat in the
    call before, which lets XLA launch its CUDA graph of the program without updating it."""
    state = {"cache": cache, "key": jax.random.key(0)}

    def call():
        out, state["key"] = compiled(params, obs, state["cache"], state["key"])
        state["cache"] = out.cache
        return out.actions

    return call


def _host_call(params, obs, cache):
    """What a call costs before and after the device's work: a program that takes the sampler's
    arguments (a new key each call, as ``_rollout`` makes) and does nothing with them."""
    noop = jax.jit(lambda p, o, c, k: jnp.zeros((), jnp.int32))
    noop(params, obs, cache, jax.random.key(0))
    return lambda: noop(params, obs, cache, jax.random.key(1))


def bench_inference(
    cfg,
    params,
    dtype,
    flow_steps,
    iters,
    trace=None,
    unroll=(False,),
    attention=("xla",),
    joint=(False,),
    carry=("new",),
    kernel=("xla",),
    fused=((4, 4, 2),),
):
    """One row per (attention, unroll, joint, carry, DiT kernel, flow steps), yielded as each is
    measured. Each row's ``max_abs_diff`` compares its first call's actions with those of the
    first variant measured with the same carry and flow steps (same parameters, observation,
    cache and key)."""
    p = cast_params(params, jnp.bfloat16) if dtype == "bfloat16" else params
    obs = cfg.fake_obs(1)
    host_ms = 1e3 * statistics.median(timed(_host_call(p, obs, HexPolicy(cfg).init_cache(1)), 50))
    first = {}  # (carry, flow steps) -> the first variant's actions
    kernels = [(k, *f) for k in kernel for f in (fused if k == "pallas" else [(None,) * 3])]
    variants = itertools.product(attention, unroll, joint, carry, kernels)
    for impl, unrolled, joined, carried, (kern, warps, split, stages) in variants:
        if impl == "cudnn" and dtype != "bfloat16":
            continue  # cuDNN's fused attention takes 16-bit inputs only
        if kern == "pallas" and joined:
            continue  # the fused blocks run both cross-attentions themselves
        action = dataclasses.replace(
            cfg.action,
            unroll_flow=unrolled,
            unroll_layers=unrolled,
            attention=impl,
            joint_cross_attention=joined,
            kernel=kern,
            kernel_warps=warps or cfg.action.kernel_warps,
            kernel_split=split or cfg.action.kernel_split,
            kernel_stages=stages or cfg.action.kernel_stages,
        )
        vlm = dataclasses.replace(cfg.vlm, unroll_layers=unrolled, attention=impl)
        upp = dataclasses.replace(cfg.upp, attention=impl)
        variant = dataclasses.replace(
            cfg, compute_dtype=dtype, remat=False, action=action, vlm=vlm, upp=upp
        )
        policy = HexPolicy(variant)
        rollout = _donated_rollout if carried != "new" else _rollout
        for steps in flow_steps:
            row = {
                "dtype": dtype,
                "flow_steps": steps,
                "unroll_flow": unrolled,
                "unroll_layers": unrolled,
                "attention": impl,
                "joint_cross_attention": joined,
                "carry": carried,
                "kernel": kern,  # the DiT blocks': XLA's ops or the fused Pallas kernels
                "fused_warps": warps,  # warps per program of the fused kernels
                "fused_split": split,  # programs per row block, at most (action.kernel_split)
                "fused_stages": stages,  # Triton's loop pipelining (action.kernel_stages)
            }
            try:
                row |= _measure(policy, p, obs, steps, carried, rollout, iters, first, host_ms)
            except Exception as e:  # e.g. a kernel that does not compile: keep the other rows
                row["error"] = f"{type(e).__name__}: {str(e)[:2000]}"
                print(f"  {row}")
                yield row
                continue
            if trace:  # three calls under the profiler: bench/trace_summary.py reads them
                folder = f"{trace}/{cfg.name}_{dtype}_{steps}" + ("_unrolled" if unrolled else "")
                folder += ("_cudnn" if impl == "cudnn" else "") + ("_joint" if joined else "")
                folder += "" if carried == "new" else f"_{carried}"
                folder += "" if kern == "xla" else f"_{kern}_{_variant_name(warps, split, stages)}"
                with jax.profiler.trace(folder, create_perfetto_trace=True):
                    timed(row.pop("_call"), 3)
            row.pop("_call", None)
            yield row


def _measure(policy, p, obs, steps, carried, rollout, iters, first, host_ms) -> dict:
    """One variant's compile, first actions (against ``first``'s) and timed calls."""
    args = p
    if carried == "act":  # LoadedPolicy.act: flat leaves in, cache and key donated
        args, _, sample = bind_params(policy, p, steps)
        traced = sample.trace(args, obs, policy.init_cache(1), jax.random.key(0))
    else:
        sample = (
            _donating_step(policy)
            if carried == "donated"
            else jax.jit(policy.sample_actions, static_argnames="num_steps")
        )
        traced = sample.trace(p, obs, policy.init_cache(1), jax.random.key(0), num_steps=steps)
    lowered = traced.lower()  # one trace serves the count and the compile
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    call = rollout(compiled, args, obs, policy.init_cache(1))
    actions = np.asarray(jax.device_get(call()), np.float32)
    ref = first.setdefault((carried, steps), actions)
    timed(call, 2)  # warm-up
    t = timed(call, iters)
    return {
        "max_abs_diff": float(np.abs(actions - ref).max()),
        "dots_per_call": executed_dots(traced.jaxpr.jaxpr),  # matrix products (any backend)
        "compile_s": compile_s,
        "latency_ms_median": 1e3 * statistics.median(t),
        "latency_ms_p90": 1e3 * float(np.percentile(t, 90)),
        # the same call's arguments to a program that does nothing with them
        "host_ms_median": host_ms,
        "program_bytes": program_bytes(compiled),
        "_call": call,  # for the trace; not saved
    }


def fused_variant(text: str) -> tuple[int, int, int]:
    """``--fused`` "WARPS/SPLIT/STAGES" as (warps, split, stages)."""
    try:
        warps, split, stages = (int(v) for v in text.split("/"))
    except ValueError:
        msg = f"error: --fused {text!r}: give WARPS/SPLIT/STAGES, e.g. 4/4/2"
        raise SystemExit(msg) from None
    return warps, split, stages


def _variant_name(warps, split, stages) -> str:
    """A fused variant's name in trace folders and tables, e.g. w4s4p2 (p: Triton's stages)."""
    return f"w{warps}s{split}p{stages}"


def _row_variant(row: dict) -> str:
    if row.get("kernel", "xla") == "xla":
        return ""
    return _variant_name(row["fused_warps"], row["fused_split"], row["fused_stages"])


def bench_training(cfg, params, batch_size, iters, dtype):
    policy = HexPolicy(dataclasses.replace(cfg, compute_dtype=dtype))
    ocfg = OptimConfig(total_steps=1_000_000, upp_stage_steps=0)
    step = make_train_step(policy, ocfg)
    batch = cfg.fake_batch(batch_size)
    flops = train_flops(cfg, params, batch_size)  # before the step donates the parameters
    state = init_train_state(params, ocfg)
    rng = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch, rng).compile()
    compile_s = time.perf_counter() - t0
    holder = {"state": state}

    def call():
        holder["state"], metrics = compiled(holder["state"], batch, rng)
        return metrics["loss/total"]

    timed(call, 2)
    t = timed(call, iters)
    step_s = statistics.median(t)
    peak = peak_flops(jax.local_devices()[0])
    return {
        "batch": batch_size,
        "dtype": dtype,
        "compile_s": compile_s,
        "step_s": step_s,
        "samples_per_s": batch_size / step_s,
        "model_tflop_per_step": flops / 1e12,
        "mfu": None if peak is None else flops / step_s / peak,
        "program_bytes": program_bytes(compiled),
        "loss": float(jax.device_get(call())),
    }


def run(name, args, save=lambda partial: None):
    cfg = get_config(name)
    device = jax.local_devices()[0]
    on_accelerator = device.platform != "cpu"
    policy = HexPolicy(cfg)
    t0 = time.perf_counter()
    params = jax.block_until_ready(policy.init(jax.random.key(0), jit=on_accelerator))
    result = {
        "config": name,
        "device": device.device_kind,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "params": param_count(params),
        "init_s": time.perf_counter() - t0,
        "inference": [],
        "training": None,
    }
    if not args.skip_inference:
        for dtype in args.dtypes:
            rows = bench_inference(
                cfg, params, dtype, args.flow_steps, args.iters, args.trace, args.unroll,
                args.attention, args.joint, args.carry, args.kernel,
                tuple(fused_variant(v) for v in args.fused),
            )  # fmt: skip
            for row in rows:  # saved one by one: a stage that runs out of time keeps them
                result["inference"].append(row)
                save(result)
        result["peak_bytes_after_inference"] = peak_bytes(device)
        save(result)
        print_table([result])  # progress, in case a later phase runs out of time
    if not args.skip_training:
        batch = args.batch or (2 if name == "tiny" else 16)
        try:
            result["training"] = bench_training(
                cfg, params, batch, max(2, args.iters // 5), args.train_dtype
            )
        except Exception as e:  # e.g. out of device memory: keep the inference numbers
            result["training_error"] = f"{type(e).__name__}: {str(e)[:500]}"
            print(result["training_error"])
        result["peak_bytes_after_training"] = peak_bytes(device)
    return result


def _gib(x):
    return "-" if x is None else f"{x / 2**30:.2f}"


def print_table(results):
    for r in results:
        print(
            f"\n== {r['config']} on {r['device']}: {r['params'] / 1e6:,.1f}M parameters, "
            f"init {r['init_s']:.1f} s"
            + (f", XLA_FLAGS {r['xla_flags']}" if r["xla_flags"] else "")
        )
        for row in r["inference"]:
            if "error" in row:
                print(f"  sample_actions {row['dtype']} {row['kernel']}: {row['error'][:300]}")
                continue
            print(
                f"  sample_actions {row['dtype']:9s} {row['flow_steps']:2d} steps"
                f"{' unrolled' if row.get('unroll_flow') else '         '}"
                f"{' cudnn' if row.get('attention') == 'cudnn' else '      '}"
                f"{' joint' if row.get('joint_cross_attention') else '      '}"
                f" {row.get('kernel', 'xla'):6s} {_row_variant(row):9s} "
                f"{row.get('carry', 'new'):7s}: "
                f"{row['latency_ms_median']:8.2f} ms median ({row['latency_ms_p90']:.2f} p90, "
                f"host {row.get('host_ms_median', float('nan')):.2f}), "
                f"{row['dots_per_call']} matmuls, program {_gib(row['program_bytes'])} GiB, "
                f"max |a - a_first| {row.get('max_abs_diff', float('nan')):.1e}, "
                f"compile {row['compile_s']:.0f} s"
            )
        if r["inference"]:
            print(
                f"  peak device memory after inference: "
                f"{_gib(r.get('peak_bytes_after_inference'))} GiB"
            )
        tr = r["training"]
        if tr:
            mfu = "-" if tr["mfu"] is None else f"{100 * tr['mfu']:.1f}%"
            print(
                f"  train step batch {tr['batch']} ({tr['dtype']}): {tr['step_s'] * 1e3:.1f} ms, "
                f"{tr['samples_per_s']:.1f} samples/s, {tr['model_tflop_per_step']:.2f} "
                f"TFLOP/step, MFU {mfu}, program {_gib(tr['program_bytes'])} GiB, "
                f"compile {tr['compile_s']:.0f} s, loss {tr['loss']:.3f}"
            )
            print(
                f"  peak device memory after training: "
                f"{_gib(r.get('peak_bytes_after_training'))} GiB"
            )


@dataclasses.dataclass(frozen=True)
class Args:
    """Benchmark of the HEX policy (see the module docstring)."""

    config: tuple[str, ...] = ("tiny",)  # presets: tiny, small, paper
    flow_steps: tuple[int, ...] = (4, 10)
    # Euler loop and layer stacks as scans (False) and/or all written out (True), per variant.
    unroll: tuple[bool, ...] = (False,)
    # attention kernels per variant: XLA's, and/or cuDNN's fused one (GPU, bfloat16 rows only)
    attention: tuple[Literal["xla", "cudnn"], ...] = ("xla",)
    # the DiT's cross-attentions as two attentions (False) and/or one joint one (True)
    joint: tuple[bool, ...] = (False,)
    # how the cache and key go from call to call: "new" (the cache returned, a new key made
    # each call, so their buffers move), "donated" (a step that donates both and returns them
    # in the same buffers: nothing the program reads moves between calls) and "act" (that, as
    # `LoadedPolicy.act` does it: the parameters as a flat list, not flattened every call)
    carry: tuple[Literal["new", "donated", "act"], ...] = ("new",)
    # the DiT blocks of sample_actions as XLA's ops and/or as fused Pallas kernels
    # (``action.kernel``; off a GPU the kernels run in Pallas' interpreter)
    kernel: tuple[Literal["xla", "pallas"], ...] = ("xla",)
    # the fused kernels' variants, each WARPS/SPLIT/STAGES: warps per program
    # (action.kernel_warps), programs per row block of the FFN kernel at most (kernel_split),
    # Triton's loop pipelining (kernel_stages); e.g. 4/4/2
    fused: tuple[str, ...] = ("4/4/2",)
    dtypes: tuple[Literal["float32", "bfloat16"], ...] = ("float32", "bfloat16")
    train_dtype: Literal["float32", "bfloat16"] = "bfloat16"
    batch: int | None = None  # training batch; default 16 (tiny: 2)
    iters: int = 20  # timed calls per inference variant (training: a fifth, at least 2)
    skip_inference: bool = False
    skip_training: bool = False
    json: str | None = None  # write the results here (after each phase)
    trace: str | None = None  # profile 3 calls of each inference variant into this folder


def main(args: Args) -> list[dict]:
    results = []

    def save(partial=None):  # after each phase, so a later failure keeps what was measured
        if args.json:
            with open(args.json, "w") as f:
                json.dump(results + ([partial] if partial else []), f, indent=2)

    for name in args.config:
        results.append(run(name, args, save))
        save()
    print_table(results)
    return results


if __name__ == "__main__":
    main(tyro.cli(Args))
