"""`terrajax forces`: drawbar pull and side force against slip (Fig. 11)."""

from __future__ import annotations

from pathlib import Path

from ._common import (
    UsageError,
    finite_float,
    parse_list,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_rover_soil_flags, rover_and_soil


def cmd_forces(args):
    setup_jax()
    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import csv_text

    slips = np.array(parse_list(args.slips, "slips"))
    betas_deg = parse_list(args.slip_angles_deg, "slip-angles-deg")
    if np.any(slips >= 1.0) or np.any(slips < -0.5):
        raise UsageError("--slips: slip ratios must lie in [-0.5, 1).")
    if any(abs(b) >= 89 for b in betas_deg):
        raise UsageError("--slip-angles-deg: slip angles must lie in (-89, 89) degrees.")
    rover, rover_label, soil, soil_label = rover_and_soil(args)
    wheel = rover.wheel
    s_grid, b_grid = np.meshgrid(slips, np.radians(betas_deg))
    if args.sinkage_mm is not None:
        if args.sinkage_mm <= 0:
            raise UsageError("--sinkage-mm must be positive.")
        sinkage = np.full_like(s_grid, args.sinkage_mm / 1000.0)
        condition = f"sinkage {args.sinkage_mm:g} mm"
    else:
        load, condition = _wheel_load(args, rover, soil)
        sinkage = np.asarray(tj.sinkage_for_load(soil, wheel, load, s_grid, b_grid))
    if not np.all(np.isfinite(sinkage)):
        # sinkage_for_load's NaN: the load exceeds what the wheel carries at full sinkage
        deepest = np.asarray(tj.wheel_forces(soil, wheel, np.full_like(s_grid, wheel.radius),
                                             s_grid, b_grid))[..., 2]
        raise UsageError(f"a load of {load:g} N: the wheel cannot carry it on this soil (at "
                         f"most {float(np.min(deepest)):.4g} N, sunk to its radius "
                         f"{1e3 * float(wheel.radius):.0f} mm).")
    print(f"rover: {rover_label} (wheel radius {1e3 * float(wheel.radius):g} mm, width "
          f"{1e3 * float(wheel.width):g} mm); soil: {soil_label}; {condition}")
    forces = np.asarray(tj.wheel_forces(soil, wheel, sinkage, s_grid, b_grid))
    out = Path(args.out)
    rows = []
    for i, beta in enumerate(betas_deg):
        for j, s in enumerate(slips):
            rows.append([float(s), float(beta), float(sinkage[i, j] * 1000), *map(float,
                                                                                 forces[i, j])])
    table = csv_text(["slip", "slip_angle_deg", "sinkage_mm", "fx_N", "fy_N", "fz_N"], rows)
    fig = plots.fig11_forces(slips, betas_deg, forces[..., 0], forces[..., 1],
                             title=f"{soil_label}, {rover_label} wheel, vertical wheel\n"
                                   f"{condition} (cf. Fig. 11)")
    write_outputs(out, {"forces.csv": table, "forces.png": fig}, dpi=120)
    return 0


def _wheel_load(args, rover, soil):
    """(the vertical load per wheel [N], how it was chosen): --load, else a quarter of the
    weight of --mass, else of the rover's own mass."""
    if args.load is not None and args.mass is not None:
        raise UsageError("give --load or --mass, not both.")
    if args.load is not None:
        if args.load <= 0:
            raise UsageError("--load must be positive (newtons).")
        return args.load, f"vertical load {args.load:.1f} N (--load)"
    mass = float(rover.mass) if args.mass is None else args.mass
    if mass <= 0:
        raise UsageError("--mass must be positive (kg).")
    load = mass * float(soil.gravity) / 4
    source = "--mass" if args.mass is not None else "the rover's mass"
    return load, f"vertical load {load:.1f} N (a quarter of {mass:g} kg, {source})"


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("forces", help="drawbar pull and side force against slip (Fig. 11)")
    p.add_argument("--load-n", "--load", dest="load", type=finite_float, default=None,
                   help="vertical load per wheel [N] (default: a quarter of the weight of "
                        "--mass, else of the rover's own mass)")
    p.add_argument("--mass-kg", "--mass", dest="mass", type=finite_float, default=None,
                   help="rover mass [kg] whose weight the four wheels share (default: the "
                        "rover's mass_kg)")
    p.add_argument("--sinkage-mm", type=finite_float, default=None,
                   help="fixed central sinkage [mm] instead of a load")
    p.add_argument("--slips", default="0:0.9:0.02", help="slip ratios, list or start:stop:step")
    p.add_argument("--slip-angles-deg", default="0,-5,-10,-15,-20,-30",
                   help="slip angles [deg], negative = sliding downhill")
    add_rover_soil_flags(p)
    p.add_argument("--out", default="out/forces", help="output folder")
    p.set_defaults(func=cmd_forces)
