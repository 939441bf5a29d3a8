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
