"""The benchmark scripts are files, not a package: tests import them by path."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parents[2] / "bench"


def load_script(name: str):
    """``bench/<name>.py`` as a module (registered, so its dataclasses resolve annotations)."""
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def trace_summary():
    return load_script("trace_summary")


@pytest.fixture(scope="module")
def t2w():
    return load_script("bench_time_to_walk")


@pytest.fixture(scope="module")
def kernel_resources():
    return load_script("kernel_resources")
