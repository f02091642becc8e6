"""How far the regularisations of the shear direction and of the sidewall face switch move
the model from the reference model, per ε.

    python experiments/regularisation.py [--eps 1e-2,1e-3,3e-4,1e-4,3e-5,1e-5] [--quick]

The reference model's shear direction (vjt, vjl)/|v| is a sign function where the slip
velocity vanishes, and its sidewall forces switch faces with the sign of β (vanishing at
β = 0). The library uses (vjt, vjl)/√(|v|² + ε²) (`Quadrature.slip_speed_eps`) and lets
the sidewall's Fz = Fs·sinδ rise from 0 at β = 0 to its full value at |β| = 0.5°·√(ε/1e-4)
(`_wheel.face_switch`), both reached by the equilibrium solver through continuation from
ε = 1e-2. For each ε this prints, against the **unregularised**
model of the independent NumPy reference (`tests/_numpy_reference.py`, which shares no code
with terrajax, splits its integrals where the direction jumps and switches faces exactly):

1. wheel forces: the largest |ΔF| / Fz over random states with s ≥ 0.005 or |β| ≥ 0.5° on
   Toyoura sand (δ = 0), and with |β| ≥ 0.5° on the soil of `data/sandbox` (δ = 15°,
   c_a = 250 Pa, where the sidewall's Fz = Fs·sinδ is not zero and the face switch's bound
   applies), at the default rule (what users get) and at the converged rule (the
   regularisation alone);
2. the levelled rover (ψh = α) for 23.8 and 33.8 kg on 10°, 15° and 20°: Δs against the
   reference's balance with the sidewall forces at 0, found by bisection with β = 0
   (`experiments/levelled.py` covers more rovers and soils);
3. Table 2's 20 conditions and the same with the loaded rover (33.8 kg on 10°, 15°): Δs and
   Δβ against `scipy.optimize.fsolve` on the unregularised model (the levelled ones against
   item 2), for Toyoura sand and the soil of `data/sandbox`;
4. the 31 × 42 × 3 robustness grid's result codes (NaN among converged ones, if any).

Criteria of the reference model: forces within 0.1 % of Fz; equilibria within 5e-4 in s and
0.02° in β; no more failure codes than at ε = 1e-2. `--quick` skips the grid and uses fewer
random states.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import terrajax as tj  # noqa: E402
from terrajax._synthetic import true_soil  # noqa: E402
from tests import _numpy_reference as ref  # noqa: E402

R, B, LU, LD, LH = 0.1, 0.1, 0.275, 0.275, 0.187


def force_states(n, seed=0):
    """Random states (h, s, β, γ, α) with s ≥ 0.005 or |β| ≥ 0.5°, a third of them at the
    edges of that domain (s ∈ [0.005, 0.02] with β ≈ 0, or |β| ∈ [0.5°, 1°] with s ≈ 0)."""
    rng = np.random.default_rng(seed)
    states = []
    for i in range(n):
        h = rng.uniform(0.005, 0.035)
        gamma, alpha = np.radians(rng.uniform(0, 25)), np.radians(rng.uniform(0, 25))
        kind = i % 3
        if kind == 0:
            s, beta = rng.uniform(0.005, 0.6), np.radians(rng.uniform(-20, 20))
        elif kind == 1:
            s, beta = rng.uniform(0.005, 0.02), np.radians(rng.uniform(-0.05, 0.05))
        else:
            s = rng.uniform(-0.01, 0.01)
            beta = np.radians(rng.choice([-1, 1]) * rng.uniform(0.5, 1.0))
        states.append((h, s, beta, gamma, alpha))
    return states


def reference_table2(soil, conditions, library):
    """Unregularised (s, β) per condition: fsolve from the library's root, or the levelled
    bisection where roll = slope."""
    p = ref.soil_dict(soil)
    out = []
    for (m, a, r), eq in zip(conditions, library, strict=True):
        if abs(a - r) < 1e-9:  # β = 0: no sidewall face moves into the soil
            _, _, s = ref.levelled_equilibrium(p, R, B, m, LU, LD, LH, math.radians(a))
            out.append((s, 0.0))
            continue
        guess = [eq[2], eq[3], eq[0], eq[1]]
        z, res = ref.solve_equilibrium(p, R, B, m, LU, LD, LH, math.radians(a),
                                       math.radians(r), guess)
        out.append((z[2], z[3]) if np.max(np.abs(res)) < 1e-8 else (math.nan, math.nan))
    return np.array(out)


def library_conditions(soil, conditions, quadrature):
    mass = np.array([c[0] for c in conditions])
    slope = np.radians([c[1] for c in conditions])
    roll = np.radians([c[2] for c in conditions])
    eq = tj.solve_conditions(tj.Rover.el_dorado_2a(), soil, slope, roll, mass,
                             quadrature=quadrature)
    return np.stack([np.asarray(eq.slip), np.asarray(eq.slip_angle),
                     np.asarray(eq.sinkage_uphill), np.asarray(eq.sinkage_downhill)], axis=1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eps", default="1e-2,1e-3,3e-4,1e-4,3e-5,1e-5")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    eps_values = [float(e) for e in args.eps.split(",")]
    t_start = time.perf_counter()
    soils = {"toyoura": tj.Soil.toyoura(), "sandbox truth": true_soil()}
    conditions = [(m, a, r) for m, a in ((23.8, 10.0), (23.8, 15.0), (23.8, 20.0),
                                         (33.8, 10.0), (33.8, 15.0), (33.8, 20.0))
                  for r in (0.0, 5.0, 10.0, 15.0, 20.0)]
    levelled = [c for c in conditions if c[1] == c[2]]

    # 1. wheel forces against the reference's unregularised fixed rule
    states = force_states(12 if args.quick else 60)
    expected = {name: np.array([ref.wheel_forces_fast(ref.soil_dict(soil), R, B, *st, n=64)
                                for st in states]) for name, soil in soils.items()}
    # The fixed rule itself against the reference's adaptive quadrature on a few states.
    p_ref = ref.soil_dict(soils["sandbox truth"])
    adaptive = np.array([ref.wheel_forces(p_ref, R, B, *st) for st in states[:3]])
    fixed = expected["sandbox truth"][:3]
    ref_err = np.max(np.abs(adaptive - fixed) / np.abs(fixed[:, 2:3]))
    print(f"reference: fixed rule (n=64) against adaptive quad on 3 states: "
          f"{100 * ref_err:.5f} % of Fz")

    # 2.-3. the unregularised equilibria, computed once (from the library's ε = 1e-4 roots)
    reference = {}
    start_rule = tj.Quadrature(slip_speed_eps=1e-4)
    for name, soil in soils.items():
        lib = library_conditions(soil, conditions, start_rule)
        reference[name] = reference_table2(soil, conditions, lib)
    print(f"reference equilibria: {time.perf_counter() - t_start:.0f} s")

    base_codes = None
    rows = []
    for eps in eps_values:
        rule = tj.Quadrature(slip_speed_eps=eps)
        fine = tj.Quadrature.reference().with_slip_speed_eps(eps)
        hs, ss, bs, gs, als = (np.array(v) for v in zip(*states, strict=True))
        force_err = force_err_fine = 0.0
        for name, soil in soils.items():
            # Where the sidewalls carry Fz (δ > 0), the face switch's bound is |β| ≥ 0.5°.
            keep = np.ones(len(states), bool) if soil.delta == 0 else np.abs(bs) >= np.radians(
                0.5)
            scale = np.abs(expected[name][:, 2:3])
            got = np.asarray(tj.wheel_forces(soil, tj.Wheel.el_dorado_2a(), hs, ss, bs, gs,
                                             als, quadrature=rule))
            got_fine = np.asarray(tj.wheel_forces(soil, tj.Wheel.el_dorado_2a(), hs, ss, bs,
                                                  gs, als, quadrature=fine))
            force_err = max(force_err, np.max((np.abs(got - expected[name]) / scale)[keep]))
            force_err_fine = max(force_err_fine,
                                 np.max((np.abs(got_fine - expected[name]) / scale)[keep]))
        row = {"eps": eps, "force": force_err, "force_fine": force_err_fine}
        for name, soil in soils.items():
            lib = library_conditions(soil, conditions, rule)
            d_s = np.abs(lib[:, 0] - reference[name][:, 0])
            d_b = np.degrees(np.abs(lib[:, 1] - reference[name][:, 1]))
            is_lev = np.array([c in levelled for c in conditions])
            row[name] = (np.nanmax(d_s[~is_lev]), np.nanmax(d_b[~is_lev]),
                         np.nanmax(d_s[is_lev]), np.nanmax(d_b[is_lev]),
                         int(np.sum(~np.isfinite(lib[:, 0]))))
            if eps == eps_values[0] or eps == 1e-4:
                print(f"\nε = {eps:g}, {name}: condition, library s, reference s, library β°, "
                      "reference β°")
                for c, li, re in zip(conditions, lib, reference[name], strict=True):
                    print(f"  {c[0]:4.1f} kg {c[1]:4.0f}° roll {c[2]:4.0f}°: s {li[0]:+.5f} "
                          f"{re[0]:+.5f}   β {math.degrees(li[1]):+.3f} "
                          f"{math.degrees(re[1]):+.3f}")
        if not args.quick:
            slopes, rolls = np.radians(np.arange(0, 31.0)), np.radians(np.arange(-10, 32.0))
            grid = tj.sweep(tj.Rover.el_dorado_2a(), soils["toyoura"], slopes, rolls,
                            [15.0, 23.8, 45.0], chunk_size=4096, quadrature=rule).equilibrium
            codes = np.asarray(grid.code)
            conv = np.asarray(grid.converged)
            row["grid"] = ({tj.RESULT_CODES[int(c)]: int((codes == c).sum())
                            for c in np.unique(codes)},
                           int(np.isnan(np.asarray(grid.slip)[conv]).sum()),
                           float(np.mean(np.asarray(grid.iterations))))
            if base_codes is None:
                base_codes = codes
            row["grid_changed"] = int(np.sum(codes != base_codes))
        rows.append(row)
        print(f"ε = {eps:g} done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    print("\nmax deviation from the unregularised model (criteria: forces 0.1 % of Fz; "
          "equilibria 5e-4 in s, 0.02° in β)")
    print(f"{'ε':>7s} {'forces':>8s} {'(fine)':>8s} | {'soil':13s} {'Δs':>8s} {'Δβ°':>7s} "
          f"{'Δs lev':>8s} {'Δβ° lev':>8s} {'failed':>6s}")
    for row in rows:
        for k, name in enumerate(soils):
            ds, db, dsl, dbl, nf = row[name]
            head = (f"{row['eps']:7.0e} {100 * row['force']:7.3f}% {100 * row['force_fine']:7.3f}%"
                    if k == 0 else " " * 25)
            print(f"{head} | {name:13s} {ds:8.1e} {db:7.3f} {dsl:8.1e} {dbl:8.3f} {nf:6d}")
    if not args.quick:
        print("\n31 x 42 x 3 grid (Toyoura): codes, NaN among converged, mean iterations, "
              "codes changed from the first ε")
        for row in rows:
            codes, nan, it = row["grid"]
            print(f"{row['eps']:7.0e} {codes} NaN {nan} mean it {it:.1f} "
                  f"changed {row['grid_changed']}")
    print(f"\ntotal {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
