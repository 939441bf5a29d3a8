"""What the fused DiT kernels ask of an H100 or H200 (sm_90), found on a CPU: shared memory,
registers and spills per kernel, for each ``--fused`` variant.

    pip install -e ".[kernels]"      # Triton's compiler (about 1 GB installed)
    python bench/kernel_resources.py --config small --fused 4/4/2 8/4/2 --json resources.json

Each variant lowers ``sample_actions`` (bfloat16, written out, ``action.kernel = "pallas"``) for
an H100 (``hexjax.vla.fused_dit.h100_mesh``, an abstract GPU target), and keeps the Triton IR
of each distinct kernel. A subprocess compiles each with the ``triton`` package for sm_90 at the
variant's warps and stages (that package's compiler, not the one XLA bundles, so the numbers are
close to the GPU machine's, not the same), and reads the cubin's registers and stack (spills)
with the ``cuobjdump`` Triton ships. A kernel whose shared memory exceeds an sm_90 program's
227 KB does not launch: the script then exits with status 1. A stack frame is register spills,
local-memory traffic on the kernel's critical path.

Measured here (2026-12-25, ``small``): the second version of the kernels (two or three a
block) needed 256 KB in their first kernel, the gate's (w, w) weight whole, with stack frames
of 5-14 KB a thread; the present four a block fit (BENCHMARKS.md, thirty-sixth session).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import tyro

sys.path.insert(0, os.path.dirname(__file__))
from bench_vla import fused_variant  # noqa: E402

from hexjax.errors import HexjaxError  # noqa: E402

SHARED_LIMIT = 232_448  # bytes of shared memory an sm_90 program may take (227 KB)

# Run in a subprocess: Triton's compiler carries its own MLIR, apart from jaxlib's.
_COMPILE = r"""
import json, os, subprocess, sys
try:
    import triton
    from triton.backends.compiler import GPUTarget
except ImportError:
    print(json.dumps({"error": "no triton package"})); sys.exit(0)
os.environ.setdefault("TRITON_DEFAULT_FP_FUSION", "1")
tools = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin")
jobs = json.loads(sys.argv[1])
for job in jobs:
    row = {"file": job["file"]}
    try:
        k = triton.compile(job["file"], target=GPUTarget("cuda", 90, 32),
                           options={"num_warps": job["warps"], "num_stages": job["stages"]})
    except Exception as e:
        row["error"] = (str(e).strip().splitlines() or [type(e).__name__])[-1][:500]
        print(json.dumps(row), flush=True); continue
    cubin = job["file"][:-5] + ".cubin"
    open(cubin, "wb").write(k.asm["cubin"])
    usage = subprocess.run([os.path.join(tools, "cuobjdump"), "--dump-resource-usage", cubin],
                           capture_output=True, text=True).stdout
    row.update(shared=k.metadata.shared, usage=usage)
    print(json.dumps(row), flush=True)
"""


@dataclasses.dataclass
class Args:
    config: str = "small"  # a policy config the fused kernels can run: tiny or small
    # WARPS/SPLIT/STAGES each, as bench_vla.py --fused
    fused: tuple[str, ...] = ("4/4/2", "8/4/2", "8/8/2", "4/8/2")
    json: str | None = None  # write the rows here
    keep: str | None = None  # keep each kernel's Triton IR and cubin in this folder


def triton_modules(config: str, warps: int, split: int, stages: int) -> dict[str, str]:
    """Each distinct Triton kernel of the variant's bfloat16 sampler, lowered for an H100: the
    kernel's name (with a count, where layers differ in shape) -> its Triton IR as text."""
    import jax

    # the Pallas lowering's internals: its Triton module is kept as text for the subprocess
    from jax._src.pallas.triton import pallas_call_registration as registration

    from hexjax.vla import HexPolicy, get_config
    from hexjax.vla.fused_dit import h100_mesh

    cfg = get_config(config)
    action = dataclasses.replace(
        cfg.action, kernel="pallas", kernel_warps=warps, kernel_split=split,
        kernel_stages=stages, unroll_flow=True, unroll_layers=True,
    )  # fmt: skip
    cfg = dataclasses.replace(cfg, action=action, compute_dtype="bfloat16")
    policy = HexPolicy(cfg)
    args = (
        policy.abstract_params(),
        jax.eval_shape(lambda: cfg.fake_obs(1)),
        jax.eval_shape(lambda: policy.init_cache(1)),
        jax.eval_shape(lambda: jax.random.key(0)),
    )
    lower = registration.lowering.lower_jaxpr_to_triton_module
    seen: dict[str, str] = {}

    def keep(*a, **k):
        result = lower(*a, **k)
        text = result.module.operation.get_asm()
        if text not in seen.values():
            name = re.search(r"tt\.func public @(\w+)", text)
            base = name.group(1) if name else "kernel"
            seen[f"{base}_{sum(n.startswith(base) for n in seen)}"] = text
        return result

    registration.lowering.lower_jaxpr_to_triton_module = keep
    try:
        with jax.sharding.use_abstract_mesh(h100_mesh()):
            jax.jit(policy.sample_actions).trace(*args).lower(lowering_platforms=("cuda",))
    finally:
        registration.lowering.lower_jaxpr_to_triton_module = lower
    return seen


def _usage(text: str) -> dict[str, int]:
    found = {k: int(v) for k, v in re.findall(r"\b(REG|STACK|LOCAL):(\d+)", text)}
    return {"registers": found.get("REG", -1), "stack_bytes": found.get("STACK", -1)}


def measure(args: Args) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep or tmp)
        for text in args.fused:
            warps, split, stages = fused_variant(text)
            try:
                modules = triton_modules(args.config, warps, split, stages)
            except HexjaxError as e:  # e.g. a DiT the kernels cannot run, an unknown config
                raise SystemExit(f"error: {e}") from None
            jobs = []
            for name, ir in modules.items():
                path = folder / f"w{warps}s{split}p{stages}_{name}.ttir"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(ir)
                jobs.append({"file": str(path), "warps": warps, "stages": stages})
            proc = subprocess.run(
                [sys.executable, "-c", _COMPILE, json.dumps(jobs)], capture_output=True, text=True
            )
            lines = [json.loads(ln) for ln in proc.stdout.splitlines() if ln.startswith("{")]
            if proc.returncode or not lines:
                raise SystemExit(f"error: compiling with Triton failed:\n{proc.stderr[-3000:]}")
            if "error" in lines[0] and lines[0]["error"] == "no triton package":
                raise SystemExit(
                    'error: the triton package is missing: pip install -e ".[kernels]"'
                )
            for job, out in zip(jobs, lines, strict=True):
                row = {
                    "config": args.config,
                    "variant": text,
                    "kernel": Path(job["file"]).stem.split("_", 1)[1],
                    "warps": warps,
                    "stages": stages,
                }
                if "error" in out:
                    row |= {"error": out["error"], "fits": False}
                else:
                    row |= {"shared_bytes": out["shared"], **_usage(out["usage"])}
                    row["fits"] = out["shared"] <= SHARED_LIMIT
                rows.append(row)
                print_row(row)
    return rows


def print_row(row: dict) -> None:
    if "error" in row:
        print(f"{row['variant']:8s} {row['kernel']:14s} error: {row['error']}")
        return
    print(
        f"{row['variant']:8s} {row['kernel']:14s} {row['shared_bytes'] / 1024:8.1f} KB "
        f"{row['registers']:5d} {row['stack_bytes']:7d} B  {'yes' if row['fits'] else 'NO'}"
    )


def main(args: Args) -> int:
    print(f"{'variant':8s} {'kernel':14s} {'shared':>11s} {'regs':>5s} {'stack':>9s}  fits")
    rows = measure(args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0 if all(r["fits"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
