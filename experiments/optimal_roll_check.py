"""Check `optimal_roll` against a dense grid search, at every slope 5–30° and both masses.

    python experiments/optimal_roll_check.py

El-Dorado-II-B (roll range ±31°) on Toyoura sand at 35 and 45 kg, slopes 5, 6, ..., 30°. The
grid search evaluates the same cost J on every 1° over the whole roll range (to find the basin)
and every 0.02° over [α − 5°, α + 8°], and takes the smallest; the optimum must agree with it
to 0.1°, and its cost must not exceed the grid's.
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402


def main():
    rover, soil = tj.Rover.el_dorado_2b(), tj.Soil.toyoura()
    low, high = float(rover.roll_min), float(rover.roll_max)
    slopes = np.radians(np.arange(5.0, 30.5, 1.0))
    masses = np.array([35.0, 45.0])
    opt = tj.optimal_roll(rover, soil, slopes[:, None], masses[None, :])
    worst, failures = 0.0, 0
    print(f"{'mass':>5s} {'slope':>6s} {'optimal':>9s} {'grid':>9s} {'|Δ|':>7s} "
          f"{'J opt':>10s} {'J grid':>10s}")
    for j, m in enumerate(masses):
        for i, a in enumerate(slopes):
            coarse = np.radians(np.arange(-31.0, 31.0001, 1.0))
            fine = a + np.radians(np.linspace(-5.0, 8.0, 651))  # every 0.02°
            grid = np.clip(np.concatenate([coarse, fine]), low, high)
            values = np.asarray(tj.evaluate_roll(rover, soil, a, grid, m).cost)
            values = np.where(np.isfinite(values), values, np.inf)
            k = int(np.argmin(values))
            delta = abs(np.degrees(float(opt.roll[i, j]) - grid[k]))
            worst = max(worst, delta)
            bad = delta > 0.1 or float(opt.cost[i, j]) > values[k] + 1e-12
            failures += bad
            print(f"{m:5.1f} {np.degrees(a):5.1f}° {np.degrees(float(opt.roll[i, j])):8.3f}° "
                  f"{np.degrees(grid[k]):8.3f}° {delta:6.3f}° {float(opt.cost[i, j]):10.6f} "
                  f"{values[k]:10.6f}{'  FAIL' if bad else ''}", flush=True)
    print(f"worst |optimal − grid| = {worst:.3f}° over {slopes.size * masses.size} conditions; "
          f"{failures} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
