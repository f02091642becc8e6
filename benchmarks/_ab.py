"""Two versions of terrajax in one process, for the `*_ab.py` benchmarks.

The machine's speed drifts between processes (and between hosts: `machine()` says which CPU
ran a figure) by more than most changes gain, so those benchmarks compare inside one
process. The package imports itself relatively only, so the other tree's `terrajax/`,
copied into a temporary folder as `terrajax_base`, is a second, independent library beside
this tree's.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def two_libraries(base: Path):
    """{"base": the other tree's terrajax, "this tree": this tree's}, imported."""
    if not (base / "terrajax" / "__init__.py").is_file():
        raise SystemExit(f"{base} has no terrajax/__init__.py")
    folder = tempfile.mkdtemp(prefix="terrajax_ab_")
    try:
        shutil.copytree(base / "terrajax", Path(folder) / "terrajax_base",
                        ignore=shutil.ignore_patterns("__pycache__"))
        sys.path[:0] = [folder, str(HERE)]
        yield {"base": importlib.import_module("terrajax_base"),
               "this tree": importlib.import_module("terrajax")}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def alternate(calls: dict, repeats: int) -> dict:
    """Each of `calls` (name → function of no arguments) `repeats` times, in turn; the
    seconds of every call, per name."""
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return times


def report(times: dict, what: str) -> None:
    """Best and median per name, and the base's over this tree's."""
    for name, ts in times.items():
        print(f"{name}: best {1e3 * min(ts):.1f} ms, median {1e3 * np.median(ts):.1f} ms "
              f"({what})")
    print(f"ratio base / this tree: best {min(times['base']) / min(times['this tree']):.2f}x, "
          f"median {np.median(times['base']) / np.median(times['this tree']):.2f}x")


def machine() -> str:
    """The CPU, its core count and its widest vector extension (from /proc/cpuinfo)."""
    name, flags = platform.processor() or platform.machine(), set()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                name = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    vector = next((label for flag, label in (("avx512f", "AVX-512"), ("avx2", "AVX2"),
                                              ("avx", "AVX")) if flag in flags), "no AVX")
    return f"{name}, {os.cpu_count()} cores, {vector}"
