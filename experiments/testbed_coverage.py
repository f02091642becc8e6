"""Coverage of the test-bed fit's 95 % intervals over fresh synthetic test-bed campaigns.

    python experiments/testbed_coverage.py [--campaigns 20] [--seed 100] [--truth library]
                                           [--variation 0.03]

Each campaign is `experiments/make_testbed.py`'s design (288 runs: slips 0–0.6, slip angles
0–30°, loads 40 and 80 N, tilts 0° and 10°, three repeats; 3 % run-to-run variation of k and
kphi; 1 N force noise with 0.3 N drift, 1 mm sinkage noise) with a new seed, written as logs,
read back and fitted (k, δ, c_a, φ, kφ; profile intervals, 2 starts, as the command line)
from a soil away from the truth (φ = 35°, kφ = 100; k, δ, c_a from Toyoura's preset). The
truth is `terrajax._synthetic.TRUE` on Toyoura sand (φ = 38°, kφ = 122.73). Printed: each
parameter's coverage, mean estimate and mean standard error, the χ²/dof range and mean and
the misfit flags; exit 1 if a fit failed. `--truth library` (the default) makes the forces
with terrajax (40× faster); `--truth reference` with the independent NumPy reference.
`--variation` sets the run-to-run variation of k and kphi (default the generator's 3 %; 0:
none, where the sensors' offsets and the inputs' errors make all the replicate scatter).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import make_testbed  # noqa: E402

import terrajax as tj  # noqa: E402
from terrajax._synthetic import TRUE  # noqa: E402

PARAMS = ("k", "delta", "ca", "phi", "kphi")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaigns", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--truth", choices=("reference", "library"), default="library")
    parser.add_argument("--variation", type=float, default=make_testbed.VARIATION)
    args = parser.parse_args(argv)
    make_testbed.VARIATION = args.variation  # what run_soils perturbs k and kphi by
    tj.fast_compilation()
    truth_soil = tj.Soil.toyoura(**TRUE)
    truth = {p: float(getattr(truth_soil, p)) for p in PARAMS}
    start = tj.Soil.toyoura(phi=math.radians(35.0), kphi=100.0)
    covered = {p: [] for p in PARAMS}
    estimates = {p: [] for p in PARAMS}
    stderrs = {p: [] for p in PARAMS}
    chi2, misfits, failed = [], 0, 0
    began = time.perf_counter()
    for i in range(args.campaigns):
        seed = args.seed + i
        with tempfile.TemporaryDirectory() as folder:
            make_testbed.simulate_testbed(seed, folder, args.truth)
            result = tj.fit(None, start, PARAMS, testbed=tj.read_testbed(folder), starts=2,
                            progress=False)
        if result.code != "converged" or not all(np.isfinite(list(result.stderr.values()))):
            failed += 1
            print(f"campaign {i + 1} (seed {seed}): FAILED ({result.code})", flush=True)
            continue
        for p in PARAMS:
            low, high = result.interval95[p]
            covered[p].append(low <= truth[p] <= high)
            estimates[p].append(result.estimate[p])
            stderrs[p].append(result.stderr[p])
        chi2.append(result.diagnostics.chi2_per_dof)
        misfits += result.diagnostics.misfit
        print(f"campaign {i + 1}/{args.campaigns} (seed {seed}): chi2/dof "
              f"{result.diagnostics.chi2_per_dof:.2f}, covers "
              f"{', '.join(p for p in PARAMS if covered[p][-1]) or 'none'} "
              f"({time.perf_counter() - began:.0f} s)", flush=True)
    print(f"\n{args.campaigns} campaigns ({args.truth} truth, soil variation "
          f"{100 * args.variation:g} %), {failed} failed, "
          f"{time.perf_counter() - began:.0f} s")
    print("| parameter | truth | coverage of the 95 % interval | mean estimate | "
          "mean standard error |")
    print("| --- | --- | --- | --- | --- |")
    for p in PARAMS:
        scale = 180 / math.pi if p in ("delta", "phi") else 1.0
        n = len(covered[p])
        print(f"| {p} | {truth[p] * scale:.5g} | {100 * np.mean(covered[p]):.0f} % "
              f"({sum(covered[p])}/{n}) | {np.mean(estimates[p]) * scale:.5g} | "
              f"{np.mean(stderrs[p]) * scale:.3g} |")
    if chi2:
        print(f"chi2/dof {min(chi2):.2f}–{max(chi2):.2f} (mean {np.mean(chi2):.3f}), misfit "
              f"flagged in {misfits}/{len(chi2)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
