"""Fit a campaign that terrajax's model did not write: truth from docs/model.md as written.

    python experiments/independent_campaign.py [--seed 7] [--out DIR] [--campaigns 1]

The true slip and slip angle of each run come from the independent NumPy reference
(`tests/_numpy_reference.py`: no code shared with terrajax, the shear direction
**unregularised**, adaptive-rule integrals split where it jumps), solved by
`scipy.optimize.fsolve` (the levelled runs, where β = 0, by bisection). Each run has its own
soil (k and kphi perturbed by 3 %, as in `data/sandbox`), on Table 2's conditions, three runs
each, with the true k = 0.025 m, δ = 15°, c_a = 250 Pa. The logs are written by this script, not
by `terrajax._synthetic`, in the documented format but with other units (time in ms, positions
in mm, wheel speeds in rpm), another column order and 50 Hz sampling, 4 mm motion-capture noise
and 4096-count encoders. The campaign is then read and fitted (k, δ, c_a) as a user would, and
the script prints whether each 95 % interval covers the truth and χ²/dof.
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
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import terrajax as tj  # noqa: E402
from tests import _numpy_reference as ref  # noqa: E402

TRUTH = {"k": 0.025, "delta": math.radians(15.0), "ca": 250.0}
R, B, LU, LD, LH = 0.1, 0.1, 0.275, 0.275, 0.187
CONDITIONS = [(m, a, p) for m, a in ((23.8, 10.0), (23.8, 15.0), (23.8, 20.0), (33.8, 20.0))
              for p in (0.0, 5.0, 10.0, 15.0, 20.0)]


def true_slips(rng, runs):
    """(s, β) per run from the unregularised reference, each run on its own soil."""
    base = tj.Soil.toyoura(**TRUTH)
    out = []
    for m, a, p in runs:
        soil = base.replace(k=base.k * (1 + 0.03 * rng.standard_normal()),
                            kphi=base.kphi * (1 + 0.03 * rng.standard_normal()))
        params = ref.soil_dict(soil)
        if a == p:
            # β = 0: the uphill face is passive (β < 0 makes the downhill one passive).
            _, _, s = ref.levelled_equilibrium(params, R, B, m, LU, LD, LH, math.radians(a),
                                               downhill_passive=False)
            out.append((s, 0.0))
            continue
        # a start near the root (the library's solution serves only as a guess)
        eq = tj.solve_equilibrium(tj.Rover.el_dorado_2a(mass=m), soil, math.radians(a),
                                  math.radians(p))
        guess = [float(eq.sinkage_uphill), float(eq.sinkage_downhill), float(eq.slip),
                 float(eq.slip_angle)]
        z, res = ref.solve_equilibrium(params, R, B, m, LU, LD, LH, math.radians(a),
                                       math.radians(p), guess)
        if np.max(np.abs(res)) > 1e-8:
            raise RuntimeError(f"reference equilibrium failed at {m} kg, {a}°, roll {p}°")
        out.append((z[2], z[3]))
    return out


def write_log(path, rng, mass, slope, roll, slip, slip_angle):
    rate, duration, speed, counts_rev = 50.0, 50.0, 0.020, 4096
    t = np.arange(0.0, duration, 1.0 / rate)
    ramp = np.clip(t / 1.5, 0, 1) * np.clip((duration - 0.5 - t) / 1.5, 0, 1)
    omega = speed / R * ramp
    vx = speed * (1 - slip) * ramp
    vy = vx * math.tan(slip_angle) * (1 - np.exp(-t / 2.0))
    dt = 1.0 / rate
    x = (np.cumsum(vx) * dt + 0.004 * rng.standard_normal(t.size)) * 1000.0  # mm
    y = (np.cumsum(vy) * dt + 0.004 * rng.standard_normal(t.size)) * 1000.0
    wheels = []
    for _ in range(4):
        angle = np.cumsum(omega) * dt + rng.uniform(0, 2 * math.pi / counts_rev)
        counts = np.floor(angle / (2 * math.pi) * counts_rev)
        rev_per_s = np.diff(counts, prepend=counts[0]) / counts_rev / dt
        wheels.append(rev_per_s * 60.0)  # rpm
    header = "omega_rr_rpm,y_mm,time_ms,omega_fl_rpm,x_mm,omega_rl_rpm,omega_fr_rpm"
    lines = ["# independent campaign (experiments/independent_campaign.py)",
             f"# wheel_radius_m: {R}", f"# roll_deg: {roll:g}", f"# mass_kg: {mass:g}",
             f"# slope_deg: {slope:g}", header]
    for i in range(t.size):
        lines.append(f"{wheels[3][i]:.4f},{y[i]:.3f},{t[i] * 1000:.1f},{wheels[0][i]:.4f},"
                     f"{x[i]:.3f},{wheels[2][i]:.4f},{wheels[1][i]:.4f}")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--campaigns", type=int, default=1)
    parser.add_argument("--out", default=None, help="keep the logs of the first campaign here")
    args = parser.parse_args(argv)
    covered = {p: 0 for p in TRUTH}
    for c in range(args.campaigns):
        seed = args.seed + c
        rng = np.random.default_rng(seed)
        runs = [cond for cond in CONDITIONS for _ in range(3)]
        t0 = time.perf_counter()
        slips = true_slips(rng, runs)
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(args.out) if (args.out and c == 0) else Path(tmp)
            folder.mkdir(parents=True, exist_ok=True)
            for i, ((m, a, p), (s, b)) in enumerate(zip(runs, slips, strict=True)):
                write_log(folder / f"run{i:03d}.csv", rng, m, a, p, s, b)
            campaign = tj.read_campaign(folder)
        t1 = time.perf_counter()
        result = tj.fit(campaign, tj.Soil.toyoura(), ("k", "delta", "ca"), progress=False)
        print(f"campaign {c + 1} (seed {seed}): truth {t1 - t0:.0f} s, fit "
              f"{time.perf_counter() - t1:.0f} s, {result.code}, chi2/dof = "
              f"{result.diagnostics.chi2_per_dof:.2f} (p = {result.diagnostics.p_value:.2g}, "
              f"misfit: {result.diagnostics.misfit})")
        for p, true in TRUTH.items():
            lo, hi = result.interval95[p]
            wlo, whi = result.wald_interval95[p]
            ok = lo <= true <= hi
            covered[p] += ok
            f = 180 / math.pi if p == "delta" else 1.0
            print(f"  {p:6s} truth {true * f:.4g}: estimate {result.estimate[p] * f:.4g} ± "
                  f"{result.stderr[p] * f:.2g}, profile [{lo * f:.4g}, {hi * f:.4g}] "
                  f"({'covers' if ok else 'MISSES'}), Wald [{wlo * f:.4g}, {whi * f:.4g}], "
                  f"{result.verdict[p]}", flush=True)
    if args.campaigns > 1:
        print("coverage: " + ", ".join(f"{p} {covered[p]}/{args.campaigns}" for p in TRUTH))


if __name__ == "__main__":
    main()
