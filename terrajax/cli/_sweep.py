"""`terrajax sweep`: equilibrium slip against roll, slope and mass (Fig. 10, 16)."""

from __future__ import annotations

from pathlib import Path

from ._common import (
    MAX_CONDITIONS,
    UsageError,
    add_process_flags,
    announce_compilation,
    check_work,
    main_process,
    parse_list,
    positive_int,
    preload_plots,
    progress_bar,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_rover_soil_flags, rover_and_soil

#: The default roll grid's step [deg] over the rover's roll range.
DEFAULT_ROLL_STEP_DEG = 1.0


def cmd_sweep(args):
    setup_jax(args)
    import numpy as np

    import terrajax as tj
    from terrajax._io import csv_text

    rover, rover_label, soil, soil_label = rover_and_soil(args)
    rolls = (parse_list(args.roll, "roll") if args.roll is not None else
             tj.roll_grid(rover, DEFAULT_ROLL_STEP_DEG))
    panels = _panels(args, rover, rolls)
    low, high = np.degrees(float(rover.roll_min)), np.degrees(float(rover.roll_max))
    masses_text = ", ".join(f"{m:g}" for m in dict.fromkeys(m for m, _ in panels))
    print(f"rover: {rover_label}, masses {masses_text} kg; soil: {soil_label}; rolls "
          f"{min(rolls):g} to {max(rolls):g} deg (the rover reaches {low:g} to {high:g})")
    if min(rolls) < low - 1e-9 or max(rolls) > high + 1e-9:
        print("  note: some rolls lie outside the rover's reachable roll range")
    preload_plots()  # the checks are done: the figures will be needed
    cond_mass = np.repeat([m for m, _ in panels], len(rolls))
    cond_slope = np.radians(np.repeat([a for _, a in panels], len(rolls)))
    cond_roll = np.radians(np.tile(rolls, len(panels)))
    announce_compilation("sweep")
    bar = progress_bar("sweep")
    eq = tj.solve_conditions(rover, soil, cond_slope, cond_roll, cond_mass,
                             chunk_size=args.chunk, progress=bar)
    if not main_process():
        return 0
    codes = np.asarray(eq.code)
    weight = cond_mass * float(soil.gravity)
    lateral_up, lateral_down = tj.lateral_loads(eq, cond_slope, cond_roll)
    rows = []
    for i in range(len(cond_mass)):
        rows.append([float(cond_mass[i]), float(np.degrees(cond_slope[i])),
                     float(np.degrees(cond_roll[i])), float(eq.slip[i]),
                     float(np.degrees(eq.slip_angle[i])), float(eq.sinkage_uphill[i] * 1e3),
                     float(eq.sinkage_downhill[i] * 1e3), float(eq.forces_uphill[i, 1]),
                     float(eq.forces_downhill[i, 1]), float(lateral_up[i]),
                     float(lateral_down[i]),
                     float(np.max(np.abs(eq.residual[i]))) if np.all(
                         np.isfinite(eq.residual[i])) else float("nan"),
                     tj.RESULT_CODES[int(codes[i])]])
    out = Path(args.out)
    table = csv_text(
        ["mass_kg", "slope_deg", "roll_deg", "slip", "slip_angle_deg", "sinkage_uphill_mm",
         "sinkage_downhill_mm", "fy_uphill_N", "fy_downhill_N", "lateral_load_uphill_N",
         "lateral_load_downhill_N", "max_residual_per_weight", "code"], rows)
    fig_panels, fig10_panels = [], []
    for k, (m, a) in enumerate(panels):
        sl = slice(k * len(rolls), (k + 1) * len(rolls))
        fig_panels.append(dict(slope_deg=a, mass=m, roll_deg=np.array(rolls),
                               slip=np.asarray(eq.slip[sl]),
                               slip_angle_deg=np.degrees(np.asarray(eq.slip_angle[sl]))))
        fig10_panels.append(dict(slope_deg=a, mass=m, roll_deg=np.array(rolls),
                                 lateral_up=lateral_up[sl], lateral_down=lateral_down[sl],
                                 fy_up=np.asarray(eq.forces_uphill[sl, 1]),
                                 fy_down=np.asarray(eq.forces_downhill[sl, 1])))
    from terrajax import plots

    fig16 = plots.fig16_slip(fig_panels, title=f"{rover_label} on {soil_label}: simulated "
                                              "slip against roll (cf. Fig. 16)")
    fig10 = plots.fig10_lateral_load(fig10_panels, title=f"{rover_label} on {soil_label}: "
                                                         "lateral load per wheel against roll "
                                                         "(cf. Fig. 10)")
    names, counts = np.unique(codes, return_counts=True)
    summary = ", ".join(f"{tj.RESULT_CODES[int(c)]}: {n}"
                        for c, n in zip(names, counts, strict=True))
    print(f"{len(codes)} conditions ({summary}); weight {weight[0]:.1f} N for the first")
    write_outputs(out, {"sweep.csv": table, "sweep_fig16.png": fig16, "sweep_fig10.png": fig10})
    return 0


def _panels(args, rover, rolls):
    """The (mass [kg], slope [deg]) panels of --mass and --slope (default: the rover's
    `sweep_panels`), checked with --roll."""
    import terrajax as tj

    if args.mass is None and args.slope is None:
        panels = tj.sweep_panels(rover)
    else:
        masses = parse_list(args.mass, "mass") if args.mass else [float(rover.mass)]
        slopes = parse_list(args.slope, "slope") if args.slope else [10.0, 15.0, 20.0]
        check_work(len(masses) * len(slopes) * len(rolls), MAX_CONDITIONS,
                   "--mass × --slope × --roll", "use coarser steps or several runs")
        panels = [(m, a) for m in masses for a in slopes]
    for m, a in panels:
        if m <= 0:
            raise UsageError(f"--mass: masses must be positive, got {m:g}.")
        if not 0 <= a < 60:
            raise UsageError(f"--slope: slopes must lie in [0, 60) degrees, got {a:g}.")
    if any(abs(r) >= 60 for r in rolls):
        raise UsageError("--roll: rolls must lie in (-60, 60) degrees.")
    check_work(len(panels) * len(rolls), MAX_CONDITIONS, "--mass × --slope × --roll",
               "use coarser steps or several runs")
    return panels


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("sweep", help="equilibrium slip against roll, slope and mass (Fig. 10, 16)",
                       description="With no --mass/--slope it runs Table 2's pattern for the "
                                   "rover: its mass on 10, 15, 20 deg and with a 10 kg payload "
                                   "on 20 deg (El-Dorado-II-A: Table 2's 23.8 and 33.8 kg).")
    p.add_argument("--mass-kg", "--mass", dest="mass",
                   default=None, help="rover masses [kg], list or start:stop:step "
                                                "(default: the rover's mass_kg)")
    p.add_argument("--slope-deg", "--slope", dest="slope",
                   default=None, help="slope angles [deg], list or start:stop:step")
    p.add_argument("--roll-deg", "--roll", dest="roll",
                   default=None, help="roll angles [deg] (default: the rover's roll "
                                                "range in 1 deg steps)")
    p.add_argument("--chunk", type=positive_int, default=1024, help="conditions per compiled batch")
    add_rover_soil_flags(p)
    add_process_flags(p)
    p.add_argument("--out", default="out/sweep", help="output folder")
    p.set_defaults(func=cmd_sweep)
