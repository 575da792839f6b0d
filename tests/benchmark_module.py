"""Import a script of ``benchmarks/`` (not a package) as a module, for the tests of its helpers and ``main``."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str) -> ModuleType:
    """The module of ``benchmarks/<name>.py``, freshly executed."""
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None, f"no benchmark script {name}.py in {BENCHMARKS}"
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
