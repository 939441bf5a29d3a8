"""``bench/kernel_resources.py``: the fused kernels' Triton IR, as it takes it from a lowering
for an H100, and its reading of a cubin's resource usage. (Compiling the IR needs the
``kernels`` extra, Triton's compiler, which the default environment does not install.)"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.filterwarnings("ignore:The Pallas Triton backend:DeprecationWarning")


def test_each_distinct_kernel_of_a_fused_sampler_is_taken_as_triton_ir(kernel_resources):
    modules = kernel_resources.triton_modules("tiny", warps=4, split=2, stages=2)
    kinds = sorted({name.rsplit("_", 1)[0] for name in modules})
    assert kinds == ["dit_attn", "dit_ffn", "dit_gate", "dit_heads", "dit_qkv"]
    for name, text in modules.items():
        assert f"tt.func public @{name.rsplit('_', 1)[0]}" in text
        assert "tt.dot" in text  # the kernel's products, as Triton compiles them
    assert len(set(modules.values())) == len(modules)


def test_resource_usage_is_read_from_cuobjdump(kernel_resources):
    text = (
        "Resource usage:\n Common:\n  GLOBAL:11 CONSTANT[4]:8\n Function dit_gate:\n"
        "  REG:255 STACK:608 SHARED:1024 LOCAL:0 CONSTANT[0]:624 TEXTURE:0\n"
    )
    assert kernel_resources._usage(text) == {"registers": 255, "stack_bytes": 608}
    assert kernel_resources._usage("") == {"registers": -1, "stack_bytes": -1}
