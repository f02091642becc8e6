"""The equilibrium batch of this tree against another tree's, in one process, calls alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/equilibrium_ab.py /tmp/base [--dtype float32] [--repeats 6]

`tj.solve_conditions` on `benchmarks/equilibrium.py`'s 10,000 random conditions (slope 0–30°,
roll −10° to 31°, mass 15–45 kg; El Dorado II on Toyoura sand) in one chunk, for both
trees' libraries imported into one process (`_ab.two_libraries`): each tree's first call
(compilation included), then the calls alternate. Printed per tree: solves per second (best
and median), the result codes and the largest difference of the converged slips.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _ab import alternate, machine, report, two_libraries  # noqa: E402
from equilibrium import conditions  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", args.dtype == "float64")
    cond = conditions()
    n = len(cond[0])
    with two_libraries(args.base) as libraries:
        calls, results = {}, {}
        for name, tj in libraries.items():
            rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()

            def call(tj=tj, rover=rover, soil=soil):
                eq = tj.solve_conditions(rover, soil, *cond, chunk_size=n)
                jax.block_until_ready(eq.slip)
                return eq

            start = time.perf_counter()
            eq = call()
            print(f"{name}: first call {time.perf_counter() - start:.1f} s (compilation "
                  "included)")
            codes = collections.Counter(tj.RESULT_CODES[int(c)] for c in np.asarray(eq.code))
            print(f"{name}: codes {dict(codes)}")
            calls[name], results[name] = call, eq
        converged = np.asarray(results["base"].converged) & \
            np.asarray(results["this tree"].converged)
        slips = [np.asarray(results[name].slip)[converged] for name in results]
        print(f"converged in both: {converged.sum():,}; largest difference of their slips "
              f"{np.max(np.abs(slips[0] - slips[1])):.1e}")
        times = alternate(calls, args.repeats)
    report(times, f"{n:,} conditions, {args.dtype}")
    for name, ts in times.items():
        print(f"{name}: {n / min(ts):,.0f} solves/s best, {n / np.median(ts):,.0f} median")
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
