"""Coverage of the fit's 95 % intervals over repeated synthetic campaigns, per noise model.

    python experiments/coverage.py [--campaigns 20] [--params k,delta,ca]
        [--generator soil|fixed|both] [--weights components,soil-variation,pooled]

Each campaign is `experiments/make_sandbox.py`'s simulation with a fresh seed, written to a
temporary folder, read back with `terrajax.read_campaign` and fitted with `terrajax.fit` once
per weighting named in `--weights`. The generator decides how the replicates scatter:

- `soil`: each run's k and kφ perturbed by 3 % (the shipped `data/sandbox`);
- `fixed`: the soil the same in every run, each run's true slip and slip angle offset by a
  scatter that is the same at every condition (σ 0.002 and 0.1°: motion-capture alignment,
  start-up, the operator);
- `both`: the two together.

On top of either, the motion capture's 5 mm noise and the encoders' quantisation. Prints, per
weighting and parameter, how often the 95 % profile-likelihood interval (`interval95`) and the
Wald interval covered the truth, the mean estimate and standard error, the mean χ²/dof and how
often the misfit test fired (at p < 0.01, two tests: in about 2 % of campaigns by chance).
"""

from __future__ import annotations

import argparse
import math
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

#: The generators: (relative soil variation of k and kφ, (slip, slip angle [rad]) scatter).
GENERATORS = {"soil": (0.03, (0.0, 0.0)),
              "fixed": (0.0, (0.002, math.radians(0.1))),
              "both": (0.03, (0.002, math.radians(0.1)))}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaigns", type=int, default=20)
    parser.add_argument("--params", default="k,delta,ca")
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--generator", choices=tuple(GENERATORS), default="soil")
    parser.add_argument("--weights", default="components,soil-variation,pooled",
                        help="the weightings to fit each campaign with (comma list)")
    args = parser.parse_args(argv)
    params = tuple(args.params.split(","))
    weightings = tuple(args.weights.split(","))
    truth = {p: make_sandbox.TRUE[p] for p in params}
    variation, scatter = GENERATORS[args.generator]
    rows = {w: [] for w in weightings}
    start = time.perf_counter()
    for i in range(args.campaigns):
        seed = args.first_seed + i
        with tempfile.TemporaryDirectory() as tmp:
            make_sandbox.simulate_campaign(seed, tmp, variation=variation, run_scatter=scatter)
            campaign = tj.read_campaign(tmp)
        for w in weightings:
            result = tj.fit(campaign, tj.Soil.toyoura(), params, starts=2, weights=w,
                            progress=False)
            d = result.diagnostics
            row = {"misfit": d.misfit, "chi2": d.chi2_per_dof, "code": result.code}
            for p in params:
                lo, hi = result.interval95[p]
                wlo, whi = result.wald_interval95[p]
                row[p] = (result.estimate[p], result.stderr[p], lo <= truth[p] <= hi,
                          result.verdict[p], wlo <= truth[p] <= whi)
            rows[w].append(row)
            print(f"campaign {i + 1}/{args.campaigns} (seed {seed}, {w}, {result.code}, "
                  f"chi2/dof {d.chi2_per_dof:.2f}"
                  f"{', MISFIT ' + str(d.misfit_kind) if d.misfit else ''}, "
                  f"{time.perf_counter() - start:.0f} s): " + ", ".join(
                      f"{p} = {row[p][0]:.4g} ± {row[p][1]:.2g} "
                      f"({'covers' if row[p][2] else 'MISSES'}, {row[p][3]})" for p in params),
                  flush=True)
    print()
    print(f"generator {args.generator}: soil variation {100 * variation:g} %, fixed scatter "
          f"slip {scatter[0]:g}, slip angle {math.degrees(scatter[1]):g} deg; "
          f"{args.campaigns} campaigns from seed {args.first_seed}")
    print(f"{'weights':15s} {'parameter':10s} {'truth':>10s} {'mean est.':>10s} "
          f"{'mean SE':>10s} {'profile':>9s} {'Wald':>7s} {'determined':>11s}")
    for w in weightings:
        for p in params:
            est = np.array([r[p][0] for r in rows[w]])
            se = np.array([r[p][1] for r in rows[w]])
            cov = np.array([r[p][2] for r in rows[w]])
            wald = np.array([r[p][4] for r in rows[w]])
            det = np.array([r[p][3] == "determined" for r in rows[w]])
            print(f"{w:15s} {p:10s} {truth[p]:10.4g} {est.mean():10.4g} {se.mean():10.3g} "
                  f"{100 * cov.mean():8.0f} % {100 * wald.mean():5.0f} % {det.sum():>5d}/"
                  f"{len(rows[w]):<5d}")
        chi2 = np.array([r["chi2"] for r in rows[w]])
        print(f"{w:15s} mean chi2/dof {chi2.mean():.3f} ({chi2.min():.2f}–{chi2.max():.2f}); "
              f"misfit flagged in {sum(r['misfit'] for r in rows[w])} of {len(rows[w])}; "
              f"not converged: {sum(r['code'] != 'converged' for r in rows[w])}")


if __name__ == "__main__":
    main()
