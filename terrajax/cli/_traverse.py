"""`terrajax traverse`: closed-loop traverses of procedural dunes (Fig. 23)."""

from __future__ import annotations

import time
from pathlib import Path

from terrajax._io import json_text

from ._common import (
    MAX_STATE_UPDATES,
    UsageError,
    add_process_flags,
    announce_compilation,
    check_work,
    finite_float,
    main_process,
    positive_int,
    progress_bar,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_dune_soil_flags, add_rover_soil_flags, dune_soils_from, rover_and_soil

CONTROLLERS = ("none", "roll", "yaw", "roll+yaw")
PAPER_RATIOS = {"roll": 0.37, "roll+yaw": 0.45}  # §5.3, one run each


def cmd_traverse(args):
    names = _check(args)
    check_work(args.seeds * len(names) * args.steps, MAX_STATE_UPDATES,
               "--seeds × controllers × --steps", "use fewer dunes or steps per run")
    setup_jax(args)

    import jax.numpy as jnp
    import numpy as np

    import terrajax as tj

    rover, rover_label = rover_and_soil(args, rover_default="el_dorado_2b", soil=False)
    soils = dune_soils_from(args)
    seeds = np.arange(args.first_seed, args.first_seed + args.seeds)
    start = tj.Pose(0.0, 0.0, 0.0)
    results, elapsed = _run(args, names, rover, tj.dunes(jnp.asarray(seeds), soils=soils),
                            start)
    if not main_process():
        return 0
    deviation = {n: np.asarray(tj.downhill_deviation(results[n], start)) for n in names}
    summary, ratios, rows = _summarise(args, names, results, deviation, seeds)
    _print_table(args, names, summary, seeds, rover_label, elapsed)
    payload = {"seeds": [int(s) for s in seeds], "steps": args.steps, "dt_s": args.dt,
               "goal_m": args.goal, "speed_m_s": args.speed, "rover": rover_label,
               "elapsed_s": elapsed, "controllers": summary}
    write_outputs(Path(args.out), {
        **_tables(args, names, results, seeds, rows), "traverse.json": json_text(payload),
        **_figures(args, names, results, seeds, deviation, ratios, soils, rover_label)})
    return 0


def _check(args):
    """The controllers named by --controller, every flag checked before any work."""
    names = [c.strip() for c in args.controller.split(",") if c.strip()]
    for name in names:
        if name not in CONTROLLERS:
            raise UsageError(f"--controller: unknown controller '{name}'; choose from "
                             f"{', '.join(CONTROLLERS)}.")
    if not names or len(set(names)) != len(names):
        raise UsageError("--controller: give each controller once, e.g. none,roll,roll+yaw.")
    if args.seeds < 1:
        raise UsageError(f"--seeds: need at least one dune, got {args.seeds}.")
    if not args.first_seed <= args.plot_seed < args.first_seed + args.seeds:
        raise UsageError(f"--plot-seed {args.plot_seed} is not among the seeds "
                         f"{args.first_seed}..{args.first_seed + args.seeds - 1}.")
    if not args.dt > 0 or args.steps < 1:
        raise UsageError("--dt must be positive and --steps at least 1.")
    if not args.goal > 0:
        raise UsageError(f"--goal: the traverse length must be positive, got {args.goal:g}.")
    return names


def _run(args, names, rover, terrains, start):
    """Every controller's batch of traverses, with one progress bar; (results, seconds)."""
    import terrajax as tj

    controllers = tj.table5_controllers(rover, args.speed)
    announce_compilation("traverse")
    bar = progress_bar(f"traverse ({args.seeds} dunes × {len(names)} controllers, steps)")
    began = time.perf_counter()
    results = {}
    for k, name in enumerate(names):
        def progress(done, total, k=k):
            bar(k * total + done, len(names) * total)

        results[name] = tj.traverse(rover, terrains, controllers[name], start, args.steps,
                                    args.dt, goal_x=args.goal, progress=progress)
    return results, time.perf_counter() - began


def _summarise(args, names, results, deviation, seeds):
    """(per-controller summary, ratios to no control per dune, one table row per run)."""
    import numpy as np

    def spread(values):
        return float(np.std(values, ddof=1)) if args.seeds > 1 else 0.0

    summary, rows, ratios = {}, [], {}
    reference = deviation.get("none")
    for name in names:
        tr = results[name]
        status = tr.status_names()
        heading = np.degrees(np.asarray(tr.heading))
        entry = {
            "deviation_m": {"mean": float(np.mean(deviation[name])),
                            "std": spread(deviation[name]),
                            "median": float(np.median(deviation[name]))},
            "final_heading_deg_abs_mean": float(np.mean(np.abs(heading[:, -1]))),
            "heading_deg_rms": float(np.sqrt(np.mean(heading**2))),
            "status": {s: int(np.sum(status == s)) for s in sorted(set(status))},
        }
        if reference is not None and name != "none":
            ratio = deviation[name] / reference
            ratios[name] = ratio
            entry["ratio_to_none"] = {"mean": float(np.mean(ratio)), "std": spread(ratio),
                                      "median": float(np.median(ratio)),
                                      "of_means": float(np.mean(deviation[name]) /
                                                        np.mean(reference))}
            if name in PAPER_RATIOS:
                entry["paper_ratio"] = PAPER_RATIOS[name]
        summary[name] = entry
        for i, seed in enumerate(seeds):
            rows.append([int(seed), name, str(status[i]), float(deviation[name][i]),
                         float(tr.x[i, -1]), float(tr.y[i, -1]), float(heading[i, -1]),
                         float(np.max(np.abs(heading[i]))),
                         float(ratios[name][i]) if name in ratios else float("nan")])
    return summary, ratios, rows


def _print_table(args, names, summary, seeds, rover_label, elapsed):
    print(f"{args.seeds} dunes (seeds {seeds[0]}..{seeds[-1]}), {rover_label} at "
          f"{args.speed * 1e3:.0f} mm/s, {args.goal:g} m, dt = {args.dt:g} s: {elapsed:.1f} s")
    print(f"{'controller':10s} {'deviation [m]':>18s} {'ratio to none':>20s} {'paper':>6s} "
          f"{'|yaw| end':>10s}  status")
    for name in names:
        e = summary[name]
        dev = f"{e['deviation_m']['mean']:.3f} ± {e['deviation_m']['std']:.3f}"
        if "ratio_to_none" in e:
            r = e["ratio_to_none"]
            ratio = f"{100 * r['mean']:.1f} ± {100 * r['std']:.1f} %"
        else:
            ratio = "-"
        paper = f"{100 * PAPER_RATIOS[name]:.0f} %" if name in PAPER_RATIOS else "-"
        counts = ", ".join(f"{s} {c}" for s, c in e["status"].items())
        print(f"{name:10s} {dev:>18s} {ratio:>20s} {paper:>6s} "
              f"{e['final_heading_deg_abs_mean']:9.1f}°  {counts}")


def _plotted(results, name, i):
    """One run's series for the figure (dune index i), in degrees."""
    import numpy as np

    tr = results[name]
    return dict(time=np.asarray(tr.time[i]), x=np.asarray(tr.x[i]), y=np.asarray(tr.y[i]),
                heading_deg=np.degrees(np.asarray(tr.heading[i])),
                roll_deg=np.degrees(np.asarray(tr.roll[i])),
                slope_deg=np.degrees(np.asarray(tr.slope[i])),
                status=str(tr.status_names()[i]))


def _tables(args, names, results, seeds, rows):
    """traverse_runs.csv (one row per run) and the plotted dune's time series."""
    import numpy as np

    import terrajax as tj
    from terrajax._io import csv_text

    i = int(np.where(seeds == args.plot_seed)[0][0])
    series = []
    for name in names:
        tr = results[name]
        for j in range(args.steps):
            series.append([name, float(tr.time[i, j]), float(tr.x[i, j]), float(tr.y[i, j]),
                           float(np.degrees(tr.heading[i, j])), float(np.degrees(tr.roll[i, j])),
                           float(np.degrees(tr.slope[i, j])), float(tr.slip[i, j, 0]),
                           float(tr.slip[i, j, 1]), float(np.degrees(tr.slip_angle[i, j, 0])),
                           float(np.degrees(tr.slip_angle[i, j, 1])),
                           float(tr.legs[i, j, 0] * 1e3), float(tr.legs[i, j, 1] * 1e3),
                           tj.STATUS_CODES[int(tr.status[i, j])]])
    return {
        "traverse_runs.csv": csv_text(
            ["seed", "controller", "status", "downhill_deviation_m", "x_end_m", "y_end_m",
             "heading_end_deg", "max_abs_heading_deg", "ratio_to_none"], rows),
        f"traverse_seed{args.plot_seed}.csv": csv_text(
            ["controller", "time_s", "x_m", "y_m", "heading_deg", "roll_deg", "slope_deg",
             "slip_front", "slip_rear", "slip_angle_front_deg", "slip_angle_rear_deg",
             "leg_right_mm", "leg_left_mm", "status"], series)}


def _figures(args, names, results, seeds, deviation, ratios, soils, rover_label):
    """Fig. 23 of the plotted dune and the summary over all dunes."""
    import numpy as np

    import terrajax as tj
    from terrajax import plots

    i = int(np.where(seeds == args.plot_seed)[0][0])
    terrain = tj.dune(int(args.plot_seed), soils=soils)
    (x0, x1), (y0, y1) = terrain.extent
    terrain_map = dict(x=np.linspace(x0, x1, terrain.height.shape[1]),
                       y=np.linspace(y0, y1, terrain.height.shape[0]),
                       height=np.asarray(terrain.height), looseness=np.asarray(terrain.looseness))
    runs = {name: _plotted(results, name, i) for name in names}
    return {
        "traverse_fig23.png": plots.fig23_traverse(
            runs, terrain_map, title=f"Dune seed {args.plot_seed}: traverses without and "
                                     "with control (cf. Fig. 23)"),
        "traverse_summary.png": plots.traverse_summary(
            {n: deviation[n] for n in names}, ratios, PAPER_RATIOS,
            title=f"{args.seeds} procedural dunes, {rover_label}")}


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("traverse", help="closed-loop traverses of procedural dunes (Fig. 23)",
                       description="El-Dorado-II-B crosses seeded procedural dunes (slope "
                                   "rising from 10-15 to 25-32 deg, wavy, patchy soil) under "
                                   "each controller; prints the downhill deviation and its "
                                   "ratio to the uncontrolled run next to the paper's.")
    p.add_argument("--controller", default="none,roll,roll+yaw",
                   help=f"comma list from {', '.join(CONTROLLERS)} (default none,roll,roll+yaw)")
    p.add_argument("--seeds", type=positive_int, default=64, help="number of dunes (default 64)")
    p.add_argument("--first-seed", type=int, default=0, help="first dune seed (default 0)")
    p.add_argument("--plot-seed", type=int, default=0, help="dune drawn in Fig. 23 (default 0)")
    p.add_argument("--goal-m", "--goal", dest="goal",
                   type=finite_float, default=8.0, help="traverse length along X [m]")
    p.add_argument("--speed-m-s", "--speed", dest="speed",
                   type=finite_float, default=0.05, help="travel speed v0 [m/s]")
    p.add_argument("--steps", type=positive_int, default=220,
                   help="time steps at most (default 220)")
    p.add_argument("--dt-s", "--dt", dest="dt",
                   type=finite_float, default=1.0, help="time step [s] (default 1)")
    add_rover_soil_flags(p, rover_default="el_dorado_2b", soil=False)
    add_dune_soil_flags(p)
    add_process_flags(p)
    p.add_argument("--out", default="out/traverse", help="output folder")
    p.set_defaults(func=cmd_traverse)
