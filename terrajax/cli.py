"""The `terrajax` command line: `forces` (Fig. 11), `sweep` (Fig. 10, 16).

Degrees at the edges only: every angle flag ends in `_deg` or says "deg" in its help. Errors in
the arguments or the input files print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """A problem the user can fix: printed as one line, exit code 2."""


def parse_list(text, name):
    """'1,2,3' or 'start:stop:step' (inclusive stop) into a list of floats."""
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3 or parts[2] == 0:
                raise ValueError
            start, stop, step = parts
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            if count < 1:
                raise ValueError
            return [start + i * step for i in range(count)]
        values = [float(p) for p in text.split(",") if p.strip()]
        if not values:
            raise ValueError
        return values
    except ValueError:
        raise UsageError(f"--{name}: expected numbers like '0,5,10' or 'start:stop:step', "
                         f"got {text!r}") from None


def _setup_jax():
    import jax

    jax.config.update("jax_enable_x64", True)


def cmd_forces(args):
    _setup_jax()
    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import atomic_savefig, atomic_write_text, csv_text

    slips = np.array(parse_list(args.slips, "slips"))
    betas_deg = parse_list(args.slip_angles_deg, "slip-angles-deg")
    if np.any(slips >= 1.0) or np.any(slips < -0.5):
        raise UsageError("--slips: slip ratios must lie in [-0.5, 1).")
    if any(abs(b) >= 89 for b in betas_deg):
        raise UsageError("--slip-angles-deg: slip angles must lie in (-89, 89) degrees.")
    soil, wheel = tj.Soil.toyoura(), tj.Wheel.el_dorado_2a()
    s_grid, b_grid = np.meshgrid(slips, np.radians(betas_deg))
    if args.sinkage_mm is not None:
        if args.sinkage_mm <= 0:
            raise UsageError("--sinkage-mm must be positive.")
        sinkage = np.full_like(s_grid, args.sinkage_mm / 1000.0)
        condition = f"sinkage {args.sinkage_mm:g} mm"
    else:
        if args.load <= 0:
            raise UsageError("--load must be positive (newtons).")
        sinkage = np.asarray(tj.sinkage_for_load(soil, wheel, args.load, s_grid, b_grid))
        condition = f"vertical load {args.load:.1f} N"
    forces = np.asarray(tj.wheel_forces(soil, wheel, sinkage, s_grid, b_grid))
    out = Path(args.out)
    rows = []
    for i, beta in enumerate(betas_deg):
        for j, s in enumerate(slips):
            rows.append([float(s), float(beta), float(sinkage[i, j] * 1000), *map(float,
                                                                                 forces[i, j])])
    csv_path, png_path = out / "forces.csv", out / "forces.png"
    atomic_write_text(csv_path, csv_text(
        ["slip", "slip_angle_deg", "sinkage_mm", "fx_N", "fy_N", "fz_N"], rows))
    fig = plots.fig11_forces(slips, betas_deg, forces[..., 0], forces[..., 1],
                             title=f"Toyoura sand, El-Dorado-II-A wheel, vertical wheel, "
                                   f"{condition} (cf. Fig. 11)")
    atomic_savefig(fig, png_path, dpi=120)
    print(f"wrote {csv_path}")
    print(f"wrote {png_path}")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="terrajax",
        description="Differentiable terramechanics of rovers on sandy slopes (Inotsume et al.).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("forces", help="drawbar pull and side force against slip (Fig. 11)")
    p.add_argument("--load", type=float, default=23.8 * 9.81 / 4,
                   help="vertical load per wheel [N] (default: a quarter of 23.8 kg)")
    p.add_argument("--sinkage-mm", type=float, default=None,
                   help="fixed central sinkage [mm] instead of a load")
    p.add_argument("--slips", default="0:0.9:0.02", help="slip ratios, list or start:stop:step")
    p.add_argument("--slip-angles-deg", default="0,-5,-10,-15,-20,-30",
                   help="slip angles [deg], negative = sliding downhill")
    p.add_argument("--out", default="out/forces", help="output folder")
    p.set_defaults(func=cmd_forces)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        code = args.func(args)
    except UsageError as exc:
        print(f"terrajax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # parameter validation from the library
        print(f"terrajax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"terrajax {args.command}: interrupted; no partial output was written.",
              file=sys.stderr)
        return 130
    if getattr(args, "verbose", False):
        print(f"done in {time.perf_counter() - start:.1f} s")
    return code


if __name__ == "__main__":
    sys.exit(main())
