"""Generate the synthetic sandbox campaign in `data/sandbox/` (Table 2: 20 conditions × 3 runs).

    python experiments/make_sandbox.py [--out data/sandbox] [--seed 2013]

No real logs of El-Dorado-II-A are public, so this simulates what the paper's sandbox would
record. The "true" soil is Toyoura sand (Table 3) with k = 0.025 m, δ = 15° and c_a = 250 Pa
(so that the sidewall terms matter); each run perturbs k and kphi by 3 % (run-to-run soil
variation), the rover starts from rest (wheels ramp up over 2 s, the sideslip settles with a
3 s time constant) and stops at the end, the motion capture adds 5 mm of white noise (σ) at
20 Hz, the encoders have 2048 counts per revolution, and the wheels turn at rω = 20 mm/s for
about 1 m of travel (Table 2). The equilibrium slip comes from `terrajax.solve_equilibrium`.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from terrajax._synthetic import TRUE, simulate_campaign  # noqa: E402, F401 (coverage.py uses TRUE)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/sandbox")
    parser.add_argument("--seed", type=int, default=2013)
    args = parser.parse_args(argv)
    logs, slip, beta = simulate_campaign(args.seed, args.out)
    print(f"wrote {len(logs)} logs to {args.out}; true slips {slip.min():.3f}–{slip.max():.3f}, "
          f"slip angles {np.degrees(beta).min():.2f}–{np.degrees(beta).max():.2f} deg")


if __name__ == "__main__":
    main()
