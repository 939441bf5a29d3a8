"""``bench/trace_summary.py``: kernel counts and busy time of the GPU processes of a trace."""

from __future__ import annotations

import gzip
import json

import pytest


def _events() -> list[dict]:
    meta = [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/device:GPU:0"}},
    ]
    host = [{"ph": "X", "pid": 1, "name": "PjitFunction", "dur": 900.0}] * 2
    # two calls: each a 30 us matmul and two 5 us fusions
    gpu = [
        {"ph": "X", "pid": 2, "name": n, "dur": d}
        for _ in range(2)
        for n, d in (("gemm", 30.0), ("fusion_1", 5.0), ("fusion_2", 5.0))
    ]
    return meta + host + gpu + [{"ph": "i", "pid": 2, "name": "marker"}]


def test_only_gpu_kernels_are_counted_per_call(trace_summary):
    result = trace_summary.summarise(_events(), calls=2, top=2)
    assert result["devices"] == ["/device:GPU:0"]
    assert result["kernels_per_call"] == 3
    assert result["busy_us_per_call"] == pytest.approx(40.0)
    assert result["mean_kernel_us"] == pytest.approx(40.0 / 3)
    assert [r["name"] for r in result["top"]] == ["gemm", "fusion_1"]
    assert result["top"][0] == {"name": "gemm", "us_per_call": 30.0, "count": 2}
    assert result["kinds"]["gemm"] == {"kernels_per_call": 1.0, "us_per_call": 30.0}
    assert result["kinds"]["other"] == {"kernels_per_call": 2.0, "us_per_call": 10.0}
    assert result["kinds"]["copy"]["kernels_per_call"] == 0.0


def test_kernels_are_sorted_into_kinds_by_name(trace_summary):
    names = {
        "sm90_xmma_gemm_bf16bf16_bf16f32": "gemm",
        "nvjet_tst_128x64": "gemm",
        "MemcpyDtoD": "copy",
        "wrapped_slice_3": "copy",
        "input_reduce_fusion_2": "reduce",
        "loop_multiply_fusion": "other",
        "dit_cross": "fused_dit",  # hexjax/vla/fused_dit.py's kernels, by their pallas_call names
        "dit_self": "fused_dit",
        "dit_heads": "fused_dit",
        "dit_qkv": "fused_dit",
        "dit_attn": "fused_dit",
        "dit_ffn": "fused_dit",
    }
    assert {n: trace_summary.kind(n) for n in names} == names


def test_a_trace_folder_is_searched_and_summarised(trace_summary, tmp_path, capsys):
    folder = tmp_path / "small_bfloat16_4" / "plugins" / "profile" / "run"
    folder.mkdir(parents=True)
    with gzip.open(folder / "perfetto_trace.json.gz", "wt") as f:
        json.dump({"traceEvents": _events()}, f)
    out = tmp_path / "summary.json"
    args = trace_summary.Args(trace=tmp_path, calls=2, json=str(out))
    assert trace_summary.main(args)["kernels_per_call"] == 3
    assert json.loads(out.read_text())["busy_us_per_call"] == pytest.approx(40.0)
    assert "3 kernels per call" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no perfetto_trace"):
        trace_summary.trace_file(tmp_path / "small_bfloat16_4" / "plugins" / "profile" / "none")


def _x(pid: int, ts: float, dur: float, name: str) -> dict:
    return {"ph": "X", "pid": pid, "ts": ts, "dur": dur, "name": name}


def test_host_side_times_the_graph_launch_before_the_kernels(trace_summary):
    """Two calls of a program in one CUDA graph: the host updates and launches the graph, and
    the GPU starts only when the launch returns; a short second program's run (and the next
    call's input copy) must not count as the first program's."""
    events = [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/device:GPU:0"}},
    ]
    execute, thunks = "PjRtCApiLoadedExecutable::Execute", "[0] GpuExecutable::ExecuteThunks"
    for t0 in (0.0, 10_000.0):
        events += [
            _x(1, t0, 3000.0, execute),
            _x(1, t0 + 10, 2900.0, thunks),
            _x(1, t0 + 20, 300.0, "command_buffer::update"),
            _x(1, t0 + 330, 2000.0, "cuGraphLaunch (CudaGraph:1)"),
        ]
        # the graph's 100 kernels of 10 us, back to back, from the launch's end
        events += [_x(2, t0 + 2330 + 10 * k, 10.0, f"fusion_{k}") for k in range(100)]
        # a short program after it (its own call), then the next call's input copy
        events += [
            _x(1, t0 + 5000, 50.0, execute),
            _x(1, t0 + 5010, 20.0, thunks),
            _x(2, t0 + 5040, 5.0, "other_program"),
            _x(2, t0 + 9990, 2.0, "MemcpyH2D"),
        ]
    host = trace_summary.summarise(events, calls=2)["host"]
    assert host["thunk_runs"] == 2
    assert host["first_kernel_after_us"] == pytest.approx(2320.0)
    assert host["gpu_span_us"] == pytest.approx(1000.0)
    assert host["graph_update_us"] == pytest.approx(300.0)
    assert host["graph_launch_us"] == pytest.approx(2000.0)
    assert trace_summary.summarise(_events(), calls=2)["host"]["thunk_runs"] == 0  # no thunks
