"""Time to first result: each command's wall time in a fresh process, with an empty cache and
with a filled one, and where it goes.

    python benchmarks/startup.py            # fit, sweep (5 runs each), design (2 runs)
    python benchmarks/startup.py fit sweep  # only these
    python benchmarks/startup.py testbed joint  # the test-bed fit, alone and with the rover

Each run is the `terrajax` command (its entry point, `_terrajax_main.run`, with its exit) in
its own process, as a user types it, with `TERRAJAX_CACHE_DIR` pointing at a folder of this
script's: emptied before the cold run, kept for the warm ones (JAX's compilation cache and
the exported programs, `terrajax._export`). Reported per command: the cold wall time, the
warm ones, and a breakdown of the last warm run from JAX's compile log (`jax_log_compiles`):
import, tracing, lowering, compilation or cache loading, the rest (the compiled work, the
descent's host loop, plots and files), and the interpreter's start and exit. The same
estimates in every run are checked (a fit that printed other numbers would be a failed
benchmark, exit 1).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).parents[1]
COMMANDS = {
    "fit": ["fit", "data/sandbox", "--params", "k,delta,ca"],
    "sweep": ["sweep"],
    "design": ["design", "data/sandbox"],
    "testbed": ["fit", "data/testbed", "--params", "k,delta,ca,phi,kphi"],
    "joint": ["fit", "data/sandbox", "data/testbed", "--params", "k,delta,ca"],
}
RUNS = {"fit": 5, "sweep": 5, "design": 2, "testbed": 3, "joint": 3}
#: Run when none is named (the test-bed fits on request: `startup.py testbed joint`).
DEFAULT = ("fit", "sweep", "design")
PROBE = """
import logging, sys, time
t0 = time.perf_counter()
import jax
jax.config.update("jax_log_compiles", True)
logging.basicConfig(level=logging.WARNING, format="@%(relativeCreated)d %(message)s")
import terrajax.cli
import _terrajax_main
print(f"@import {time.perf_counter() - t0:.3f}", file=sys.stderr)
command = terrajax.cli.main
def main():
    code = command()
    print(f"@total {time.perf_counter() - t0:.3f}", file=sys.stderr)
    return code
terrajax.cli.main = main
_terrajax_main.run()  # the `terrajax` command's own entry point, with its exit
"""


def run(command, cache, out):
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(cache))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", PROBE, *COMMANDS[command], "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"{command} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return wall, done.stdout, done.stderr


def breakdown(log):
    """Seconds in import, tracing, lowering and XLA compilation (or cache loading)."""
    parts = {"import": 0.0, "tracing": 0.0, "lowering": 0.0, "compiling/loading": 0.0}
    for line in log.splitlines():
        if line.startswith("@import"):
            parts["import"] = float(line.split()[1])
        m = re.search(r"Finished (tracing|jaxpr to MLIR|XLA compilation).* in ([0-9.e-]+) sec",
                      line)
        if m:
            kind = {"tracing": "tracing", "jaxpr to MLIR": "lowering",
                    "XLA compilation": "compiling/loading"}[m.group(1)]
            parts[kind] += float(m.group(2))
    total = next((float(line.split()[1]) for line in log.splitlines()
                  if line.startswith("@total")), float("nan"))
    parts["the rest"] = total - sum(parts.values())
    return parts


def main(names):
    work = Path(tempfile.mkdtemp(prefix="terrajax-startup-"))
    try:
        for name in names:
            cache = work / f"cache-{name}"
            shutil.rmtree(cache, ignore_errors=True)
            walls, outputs = [], set()
            for i in range(RUNS[name]):
                wall, stdout, stderr = run(name, cache, work / f"out-{name}-{i}")
                walls.append(wall)
                outputs.add("\n".join(line for line in stdout.splitlines()
                                      if not line.startswith("wrote ")))
            if len(outputs) != 1:
                sys.exit(f"{name}: the runs printed different results")
            warm = ", ".join(f"{w:.1f}" for w in walls[1:]) or "-"
            print(f"{name}: empty cache {walls[0]:.1f} s; filled cache {warm} s")
            parts = breakdown(stderr)
            parts["start and exit"] = wall - sum(parts.values())
            print("  last run: " + ", ".join(f"{k} {v:.2f} s" for k, v in parts.items()))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    unknown = [n for n in sys.argv[1:] if n not in COMMANDS]
    if unknown:
        sys.exit(f"unknown command {unknown[0]!r}; choose from {', '.join(COMMANDS)}")
    main(sys.argv[1:] or list(DEFAULT))
