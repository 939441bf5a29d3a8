"""Test-session settings: fast XLA compiles on the CPU and the shared robot models folder."""

import os
from pathlib import Path

# Compile time dominates MJX tests on a 2-core CPU; these flags halve it, runtime barely changes.
os.environ.setdefault(
    "XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
)
_SHARED_ROBOTS = Path(__file__).resolve().parents[1].parent / "shared" / "robots"
if "HEXJAX_ROBOTS" not in os.environ and _SHARED_ROBOTS.is_dir():
    os.environ["HEXJAX_ROBOTS"] = str(_SHARED_ROBOTS)
