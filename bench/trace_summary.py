"""Kernels per call and GPU busy time, in all and by kind, from a ``jax.profiler`` trace
(``bench_vla.py --trace``).

A launch-bound program shows many short kernels and a busy time well below its wall-clock
latency; a compute-bound one shows the reverse. Reads the perfetto JSON that
``jax.profiler.trace(..., create_perfetto_trace=True)`` writes.

``host`` says where the rest of a call goes, per run of the traced program's thunks (XLA's
``GpuExecutable::ExecuteThunks``, the ``calls`` longest): how long after the thunks start the GPU
runs its first kernel, how long it then takes to its last (``gpu_span_us``; busy time near it
means back-to-back kernels), and the host's time in XLA's CUDA graphs (``command_buffer::update``
and ``cuGraphLaunch``). A graph's kernels start only once its launch returns, so a program in
one large graph costs its launch plus its GPU span, one after the other. Medians over the calls;
the profiler itself slows the host down, so compare these with each other, not with latencies
timed without it.

    python bench/trace_summary.py TRACE_DIR --calls 3 [--top 15] [--json out.json]
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Annotated

import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    trace: Annotated[Path, tyro.conf.Positional]
    """A trace folder (searched for perfetto_trace.json.gz) or the file itself."""
    calls: int = 3
    """How many calls of the program the trace covers (bench_vla traces 3)."""
    top: int = 15
    """Longest kernels (by total time) to list."""
    json: str | None = None


def trace_file(path: Path) -> Path:
    if path.is_file():
        return path
    found = sorted(path.rglob("perfetto_trace.json.gz"))
    if not found:
        raise SystemExit(f"error: no perfetto_trace.json.gz under {path}; trace with bench_vla")
    return found[-1]


# Kernel kinds by name, first match wins: the fused DiT blocks' Pallas kernels
# (hexjax/vla/fused_dit.py), cuBLAS / CUTLASS / Triton products, data movement (device copies,
# slices, transposes, concatenations), reductions (norms, softmax), the rest (element-wise
# fusions).
KINDS = (
    ("fused_dit", re.compile(r"dit_(cross|heads|gate|self|qkv|attn|ffn)")),  # every version's
    ("gemm", re.compile(r"gemm|xmma|cutlass|nvjet|cublas|matmul|dot", re.I)),
    ("copy", re.compile(r"memcpy|memset|copy|slice|transpose|concatenate", re.I)),
    ("reduce", re.compile(r"reduce|softmax|norm", re.I)),
)


def kind(name: str) -> str:
    return next((k for k, pattern in KINDS if pattern.search(name)), "other")


def summarise(events: list[dict], calls: int, top: int = 15) -> dict:
    """Kernel events are the complete ('X') events of processes whose name names a GPU."""
    names = {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    device = {pid for pid, name in names.items() if "GPU" in name or "gpu" in name}
    kernels = [e for e in events if e.get("ph") == "X" and e.get("pid") in device]
    total = defaultdict(float)
    count = defaultdict(int)
    for e in kernels:
        total[e["name"]] += float(e.get("dur", 0.0))
        count[e["name"]] += 1
    busy_us = sum(total.values())
    kinds = {k: {"kernels_per_call": 0.0, "us_per_call": 0.0} for k in [*dict(KINDS), "other"]}
    for name, us in total.items():
        row = kinds[kind(name)]
        row["kernels_per_call"] += count[name] / calls
        row["us_per_call"] += us / calls
    longest = sorted(total, key=total.get, reverse=True)[:top]
    return {
        "devices": sorted(names[p] for p in device),
        "kernels_per_call": len(kernels) / calls,
        "busy_us_per_call": busy_us / calls,
        "mean_kernel_us": busy_us / len(kernels) if kernels else 0.0,
        "kinds": kinds,
        "top": [{"name": n, "us_per_call": total[n] / calls, "count": count[n]} for n in longest],
        "host": host_side(events, device, calls),
    }


def _median(values: list[float]) -> float:
    values = sorted(values)
    return values[len(values) // 2] if values else 0.0


def host_side(events: list[dict], device: set, calls: int) -> dict:
    """The per-call host timeline of the module doc (``host``); zeros without thunk events."""
    host = [e for e in events if e.get("ph") == "X" and e.get("pid") not in device]
    thunks = [e for e in host if "GpuExecutable::ExecuteThunks" in e.get("name", "")]
    runs = sorted(sorted(thunks, key=lambda e: -float(e["dur"]))[:calls], key=lambda e: e["ts"])
    kernels = sorted(
        (e for e in events if e.get("ph") == "X" and e.get("pid") in device and "ts" in e),
        key=lambda e: e["ts"],
    )
    keys = ("first_kernel_after_us", "gpu_span_us", "graph_update_us", "graph_launch_us")
    rows: dict[str, list[float]] = {key: [] for key in keys}
    # a run's kernels: those before the next call of any program begins (its input copies too)
    calls_start = sorted(float(e["ts"]) for e in host if "LoadedExecutable::Execute" in e["name"])
    for run in runs:
        start, end = float(run["ts"]), float(run["ts"]) + float(run["dur"])
        until = next((t for t in calls_start if t > end), float("inf"))
        mine = [k for k in kernels if start <= float(k["ts"]) < until]
        if mine:
            rows["first_kernel_after_us"].append(float(mine[0]["ts"]) - start)
            last = max(float(k["ts"]) + float(k["dur"]) for k in mine)
            rows["gpu_span_us"].append(last - float(mine[0]["ts"]))
        inside = [e for e in host if start <= float(e.get("ts", -1.0)) <= end]
        for key, needle in (("graph_update_us", "command_buffer::update"),
                            ("graph_launch_us", "cuGraphLaunch")):  # fmt: skip
            rows[key].append(sum(float(e["dur"]) for e in inside if needle in e["name"]))
    return {"thunk_runs": len(runs), **{k: _median(v) for k, v in rows.items()}}


def main(args: Args) -> dict:
    path = trace_file(args.trace)
    with gzip.open(path) as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    result = summarise(events, args.calls, args.top)
    print(f"{path}: devices {result['devices'] or 'none (a CPU trace?)'}")
    print(
        f"  {result['kernels_per_call']:.0f} kernels per call, GPU busy "
        f"{result['busy_us_per_call'] / 1e3:.3f} ms per call, mean kernel "
        f"{result['mean_kernel_us']:.1f} us"
    )
    for name, row in result["kinds"].items():
        print(
            f"  {name:7s} {row['kernels_per_call']:6.0f} kernels, {row['us_per_call']:9.1f} us/call"
        )
    h = result["host"]
    if h["thunk_runs"]:
        print(
            f"  host: first kernel {h['first_kernel_after_us']:.0f} us after the thunks start, "
            f"then {h['gpu_span_us']:.0f} us to the last; CUDA graphs: update "
            f"{h['graph_update_us']:.0f} us, launch {h['graph_launch_us']:.0f} us (medians)"
        )
    for row in result["top"]:
        print(f"  {row['us_per_call']:9.1f} us/call  x{row['count']:<5d} {row['name'][:90]}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
