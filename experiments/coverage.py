"""Coverage of the fit's 95 % intervals over repeated synthetic campaigns.

    python experiments/coverage.py [--campaigns 20] [--params k,delta,ca]

Each campaign is `experiments/make_sandbox.py`'s simulation with a fresh seed (fresh soil
variation, motion-capture and encoder noise), written to a temporary folder, read back with
`terrajax.read_campaign` and fitted with `terrajax.fit`. Prints, per parameter, how often the
95 % profile-likelihood interval (`interval95`) and the Wald interval covered the truth (over
all campaigns, and over those where the parameter was called determined), the mean estimate and
standard error, and how often the misfit test fired (at p < 0.01 it should fire in about 1 %).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))

import make_sandbox  # noqa: E402

import terrajax as tj  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaigns", type=int, default=20)
    parser.add_argument("--params", default="k,delta,ca")
    parser.add_argument("--first-seed", type=int, default=100)
    args = parser.parse_args(argv)
    params = tuple(args.params.split(","))
    truth = {p: make_sandbox.TRUE[p] for p in params}
    rows = []
    start = time.perf_counter()
    for i in range(args.campaigns):
        seed = args.first_seed + i
        with tempfile.TemporaryDirectory() as tmp:
            make_sandbox.simulate_campaign(seed, tmp)
            campaign = tj.read_campaign(tmp)
        result = tj.fit(campaign, tj.Soil.toyoura(), params, starts=2)
        row = {"misfit": result.misfit}
        for p in params:
            lo, hi = result.interval95[p]
            wlo, whi = result.wald_interval95[p]
            row[p] = (result.estimate[p], result.stderr[p], lo <= truth[p] <= hi,
                      result.verdict[p], wlo <= truth[p] <= whi)
        rows.append(row)
        print(f"campaign {i + 1}/{args.campaigns} (seed {seed}, {result.code}, chi2/dof "
              f"{result.chi2_per_dof:.2f}, {time.perf_counter() - start:.0f} s): " + ", ".join(
                  f"{p} = {row[p][0]:.4g} ± {row[p][1]:.2g} "
                  f"({'covers' if row[p][2] else 'MISSES'}, {row[p][3]})" for p in params),
              flush=True)
    print()
    print(f"{'parameter':10s} {'truth':>10s} {'mean est.':>10s} {'mean SE':>10s} "
          f"{'profile':>9s} {'Wald':>7s} {'determined':>11s} {'profile|det':>12s}")
    for p in params:
        est = np.array([r[p][0] for r in rows])
        se = np.array([r[p][1] for r in rows])
        cov = np.array([r[p][2] for r in rows])
        wald = np.array([r[p][4] for r in rows])
        det = np.array([r[p][3] == "determined" for r in rows])
        cov_det = f"{100 * cov[det].mean():.0f} %" if det.any() else "-"
        print(f"{p:10s} {truth[p]:10.4g} {est.mean():10.4g} {se.mean():10.3g} "
              f"{100 * cov.mean():8.0f} % {100 * wald.mean():5.0f} % {det.sum():>5d}/"
              f"{len(rows):<5d} {cov_det:>12s}")
    print(f"misfit flagged in {sum(r['misfit'] for r in rows)} of {len(rows)} campaigns")


if __name__ == "__main__":
    main()
