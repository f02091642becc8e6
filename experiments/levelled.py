"""The levelled rover (roll ψh = slope α) against the independent reference, on many soils.

    python experiments/levelled.py [--quick]

At ψh = α neither sidewall face moves into the soil (β = 0), so the reference model's sidewall
forces vanish there and the levelled equilibrium is the balance of the bottom stresses alone.
The independent NumPy reference (`tests/_numpy_reference.py`: no code shared with terrajax,
the exact face switch and unregularised shear direction) finds it by bisection with β = 0.
For El-Dorado-II-A (23.8 and 33.8 kg) and the second rover of `data/second_rover` (42 and
52 kg), on slopes 10°, 15° and 20°, and on the soil of `data/sandbox` and the four soils with
its k and kφ varied by ±6 %, this prints the library's result code, its s and β, the
reference's s, and Δs. Criterion: converged, |Δs| ≤ 5e-4. `--quick` runs the truth soil only.
"""

from __future__ import annotations

import argparse
import itertools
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

ROOT = Path(__file__).resolve().parents[1]


def rovers():
    second = tj.Rover.from_toml(ROOT / "data" / "second_rover" / "rover.toml")
    return {"El-Dorado-II-A": (tj.Rover.el_dorado_2a(), (23.8, 33.8)),
            "second rover": (second, (42.0, 52.0))}


def soils(quick):
    truth = true_soil()
    out = {"sandbox truth": truth}
    if not quick:
        for dk, dkphi in itertools.product((-0.06, 0.06), repeat=2):
            out[f"k {dk:+.0%} kphi {dkphi:+.0%}"] = truth.replace(k=truth.k * (1 + dk),
                                                                   kphi=truth.kphi * (1 + dkphi))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    slopes = (10.0, 15.0, 20.0)
    worst, failures, rows = 0.0, 0, 0
    print(f"{'rover':15s} {'soil':22s} {'kg':>5s} {'slope':>5s} {'code':>10s} {'s':>10s} "
          f"{'beta deg':>9s} {'reference s':>11s} {'Δs':>9s}")
    for (name, (rover, masses)), (soil_name, soil) in itertools.product(
            rovers().items(), soils(args.quick).items()):
        conditions = [(m, a) for m in masses for a in slopes]
        mass = np.array([m for m, _ in conditions])
        slope = np.radians([a for _, a in conditions])
        eq = tj.solve_conditions(rover, soil, slope, slope, mass)
        p = ref.soil_dict(soil)
        for k, (m, a) in enumerate(conditions):
            _, _, s_ref = ref.levelled_equilibrium(
                p, rover.wheel.radius, rover.wheel.width, m, rover.lu, rover.ld, rover.lh,
                math.radians(a))
            code = tj.RESULT_CODES[int(eq.code[k])]
            slip = float(eq.slip[k])
            delta = slip - s_ref
            rows += 1
            if code != "converged" or not abs(delta) <= 5e-4:
                failures += 1
            if math.isfinite(delta):
                worst = max(worst, abs(delta))
            print(f"{name:15s} {soil_name:22s} {m:5.1f} {a:5.0f} {code:>10s} {slip:+10.6f} "
                  f"{math.degrees(float(eq.slip_angle[k])):+9.5f} {s_ref:+11.6f} {delta:+9.1e}")
    print(f"\n{rows} levelled equilibria: {rows - failures} converged within 5e-4 of the "
          f"reference; largest |Δs| {worst:.1e}; {time.perf_counter() - start:.0f} s")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
