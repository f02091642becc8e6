"""Generate `data/second_rover/`: a synthetic campaign of a rover that is not El-Dorado-II-A.

    python experiments/make_second_rover.py [--out data/second_rover] [--seed 31]

The rover is made up (`data/second_rover/rover.toml`, written by this script): ϕ260 × 150 mm
wheels, 700 mm tread, 800 mm wheelbase, 42 kg, the centre of gravity 320 mm from the uphill
and 380 mm from the downhill wheels and 240 mm high, roll 0–20°. The soil and the rest of
the simulation are `data/sandbox`'s (`terrajax._synthetic`: Toyoura sand with k = 0.025 m,
δ = 15°, c_a = 250 Pa, 3 % run-to-run variation of k and kφ, 5 mm motion-capture noise): 42 kg
on 10° and 20°, and 52 kg on 20°, at roll 0°, 5°, 15° and levelled (roll = slope), three
runs each (36 logs). The logs
name the rover as `rover.toml` (relative to their folder).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import terrajax as tj  # noqa: E402
from terrajax._synthetic import simulate_campaign  # noqa: E402

ROVER = tj.Rover(wheel=tj.Wheel(radius=0.13, width=0.15), mass=42.0, lu=0.32, ld=0.38,
                 lh=0.24, tread=0.70, wheelbase=0.80, roll_min=0.0, roll_max=np.radians(20.0))
# roll 0°, 5°, 15° and levelled (roll = slope)
CONDITIONS = [(m, a, p) for m, a in ((42.0, 10.0), (42.0, 20.0), (52.0, 20.0))
              for p in sorted({0.0, 5.0, 15.0, a})]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/second_rover")
    parser.add_argument("--seed", type=int, default=31)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ROVER.to_toml(out / "rover.toml", name="second rover (made up; experiments/"
                  "make_second_rover.py)")
    logs, slip, beta = simulate_campaign(args.seed, out, CONDITIONS, rover=ROVER,
                                         rover_name="rover.toml",
                                         generator="experiments/make_second_rover.py")
    print(f"wrote {len(logs)} logs and rover.toml to {out}; true slips "
          f"{slip.min():.3f}–{slip.max():.3f}, slip angles "
          f"{np.degrees(beta).min():.2f}–{np.degrees(beta).max():.2f} deg")


if __name__ == "__main__":
    main()
