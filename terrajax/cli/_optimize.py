"""`terrajax optimize roll` and `terrajax optimize gains`."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from terrajax._io import json_text

from ._common import (
    MAX_STATE_UPDATES,
    IterationLine,
    UsageError,
    announce_compilation,
    check_work,
    finite_float,
    parse_list,
    positive_int,
    progress_bar,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_dune_soil_flags, add_rover_soil_flags, dune_soils_from, rover_and_soil

#: Exit code when an optimisation did not converge (its outputs are written, marked).
EXIT_FAILED = 3


def cmd_optimize_roll(args):
    slopes = parse_list(args.slope, "slope")
    masses = None if args.mass is None else parse_list(args.mass, "mass")
    if any(not 0 <= a < 60 for a in slopes):
        raise UsageError("--slope: slopes must lie in [0, 60) degrees.")
    if masses is not None and any(m <= 0 for m in masses):
        raise UsageError("--mass: masses must be positive.")
    setup_jax()

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import csv_text

    rover, rover_label, soil, soil_label = rover_and_soil(args, rover_default="el_dorado_2b")
    if masses is None:  # the rover's own mass, and loaded
        masses = sorted({m for m, _ in tj.sweep_panels(rover)})
    source = "--mass" if args.mass else f"its own, and with a {tj.PAYLOAD_KG:g} kg payload"
    print(f"rover: {rover_label}, masses {', '.join(f'{m:g}' for m in masses)} kg ({source}); "
          f"soil: {soil_label}")
    strategies, report = _strategies(rover, soil, slopes, masses)
    w = tj.CostWeights()
    _print_roll(report, w, rover, rover_label, soil_label)
    failed = [(e["mass_kg"], e["slope_deg"]) for e in report if not e["optimal"]["converged"]]
    # ψh = 0 slips 10–50× more: it is in the table and the CSV, not on the same axes.
    shown = {k: v for k, v in strategies.items() if k != "ψh = 0"}
    fig = plots.optimal_roll_figure(slopes, shown, title=f"Optimal roll against the "
                                    f"levelled heuristic ψh = α ({rover_label}, {soil_label})")
    payload = {"rover": rover_label, "soil": soil_label,
               "cost": {"slip_ref": w.slip, "slip_angle_ref_deg": math.degrees(w.slip_angle),
                        "risk_ref": w.risk},
               "stopping": "coarse grid (17 points over the roll range), then 30 bisection "
                           "halvings of dJ/dψh over two grid spacings (bracket < 1e-8 rad)",
               "conditions": report}
    write_outputs(Path(args.out), {"optimize_roll.csv": csv_text(ROLL_COLUMNS, _roll_rows(report)),
                                   "optimize_roll.json": json_text(payload),
                                   "optimize_roll.png": fig})
    if failed:
        sys.stderr.write("terrajax optimize roll: FAILED: no converged optimum at " + ", ".join(
            f"{m:g} kg on {a:g}°" for m, a in failed) + f"; marked in the CSV and JSON (exit "
            f"{EXIT_FAILED}).\n")
        return EXIT_FAILED
    return 0


#: The columns of optimize_roll.csv.
ROLL_COLUMNS = ["mass_kg", "slope_deg", "optimal_roll_deg", "optimal_slip",
                "optimal_slip_angle_deg", "optimal_risk", "optimal_cost", "levelled_roll_deg",
                "levelled_slip", "levelled_slip_angle_deg", "levelled_risk", "levelled_cost",
                "zero_roll_slip", "zero_roll_slip_angle_deg", "zero_roll_risk",
                "zero_roll_cost", "optimal_converged"]
_STRATEGY_KEYS = (("optimal", "optimal"), ("levelled ψh = α", "levelled"),
                  ("ψh = 0", "zero_roll"))


def _strategies(rover, soil, slopes, masses):
    """The optimal roll, the levelled heuristic and zero roll at every (mass, slope):
    (per strategy, per mass: arrays over the slopes (deg); one report entry per condition)."""
    import numpy as np

    import terrajax as tj

    a = np.radians(np.array(slopes))
    announce_compilation("optimize roll")
    bar = progress_bar("optimize roll (masses)", min_seconds=0.0)
    bar(0, len(masses))
    strategies = {label: {} for label, _ in _STRATEGY_KEYS}
    report = []
    for k, m in enumerate(masses):
        found = tj.roll_strategies(rover, soil, a, m)
        opt = found["optimal"]
        for label, key in _STRATEGY_KEYS:
            r = found[key]
            strategies[label][m] = dict(roll_deg=np.degrees(np.asarray(r.roll)),
                                        slip=np.asarray(r.slip),
                                        slip_angle_deg=np.degrees(np.asarray(r.slip_angle)),
                                        risk=np.asarray(r.risk), cost=np.asarray(r.cost))
        for i, slope in enumerate(slopes):
            entry = {"mass_kg": m, "slope_deg": slope}
            for label, key in _STRATEGY_KEYS:
                v = strategies[label][m]
                entry[key] = {f: float(v[f][i]) for f in ("roll_deg", "slip", "slip_angle_deg",
                                                           "risk", "cost")}
            entry["optimal"]["at_bound"] = bool(opt.at_bound[i])
            entry["optimal"]["converged"] = bool(opt.converged[i])
            report.append(entry)
        bar(k + 1, len(masses))
    return strategies, report


def _roll_rows(report):
    rows = []
    for e in report:
        o, lv, z = e["optimal"], e["levelled"], e["zero_roll"]
        rows.append([e["mass_kg"], e["slope_deg"], o["roll_deg"], o["slip"],
                     o["slip_angle_deg"], o["risk"], o["cost"], lv["roll_deg"], lv["slip"],
                     lv["slip_angle_deg"], lv["risk"], lv["cost"], z["slip"],
                     z["slip_angle_deg"], z["risk"], z["cost"], o["converged"]])
    return rows


def _print_roll(report, w, rover, rover_label, soil_label):
    low, high = float(rover.roll_min), float(rover.roll_max)
    print(f"cost J = (s/{w.slip:g})² + (β/{math.degrees(w.slip_angle):g}°)² + "
          f"(risk/{w.risk:g})², risk = (Wd − Wu)/(Wd + Wu); {rover_label}, {soil_label}, "
          f"roll range [{math.degrees(low):g}°, {math.degrees(high):g}°]")
    print(f"{'mass':>5s} {'slope':>5s} | {'optimal ψh':>10s} {'s':>7s} {'β':>7s} {'risk':>6s} | "
          f"{'ψh = α':>7s} {'s':>7s} {'β':>7s} {'risk':>6s} | {'ψh=0: s':>7s} {'β':>7s}")
    for e in report:
        o, lv, z = e["optimal"], e["levelled"], e["zero_roll"]
        bound = "*" if o["at_bound"] else " "
        print(f"{e['mass_kg']:5.1f} {e['slope_deg']:5.1f} | {o['roll_deg']:9.2f}°{bound} "
              f"{o['slip']:7.4f} {o['slip_angle_deg']:6.2f}° {o['risk']:6.3f} | "
              f"{lv['roll_deg']:6.2f}° {lv['slip']:7.4f} {lv['slip_angle_deg']:6.2f}° "
              f"{lv['risk']:6.3f} | {z['slip']:7.4f} {z['slip_angle_deg']:6.2f}°")
    print("* at the roll limit")


def cmd_optimize_gains(args):
    if args.train < 1 or args.heldout < 1 or args.iterations < 1:
        raise UsageError("--train, --heldout and --iterations must be at least 1.")
    if not args.goal > 0:
        raise UsageError(f"--goal: the traverse length must be positive, got {args.goal:g}.")
    if not args.dt > 0:
        raise UsageError(f"--dt must be positive, got {args.dt:g}.")
    if not args.learning_rate > 0:
        raise UsageError(f"--learning-rate must be positive, got {args.learning_rate:g}.")
    check_work((args.train * args.iterations + args.heldout) * args.steps, MAX_STATE_UPDATES,
               "(--train × --iterations + --heldout) × --steps",
               "use fewer dunes, iterations or steps")
    setup_jax()

    import jax.numpy as jnp
    import numpy as np

    import terrajax as tj
    from terrajax import plots

    rover, rover_label = rover_and_soil(args, rover_default="el_dorado_2b", soil=False)
    table5 = dict(tj.TABLE5_GAINS)
    train_seeds = np.arange(1000, 1000 + args.train)
    heldout_seeds = np.arange(2000, 2000 + args.heldout)
    line = IterationLine()

    def progress(it, total, loss):
        line(f"tune gains: iteration {it} of at most {total}, training loss {loss:.4g} m²")

    soils = dune_soils_from(args)
    announce_compilation("optimize gains")
    result = tj.tune_gains(rover, tj.dunes(jnp.asarray(train_seeds), soils=soils), table5,
                           steps=args.steps,
                           dt=args.dt, goal_x=args.goal, iterations=args.iterations,
                           learning_rate=args.learning_rate, progress=progress)
    line.end()
    deviations, statuses, both, reduction, reduction_both = _heldout(
        args, rover, tj.dunes(jnp.asarray(heldout_seeds), soils=soils), table5, result.gains)
    _print_gains(args, result, table5, train_seeds, heldout_seeds, deviations, statuses, both,
                 reduction, reduction_both)
    out = Path(args.out)
    fig = plots.tuning_figure(result.loss_history, deviations,
                              title="Roll and yaw gains tuned through batched rollouts")
    payload = {"train_seeds": train_seeds.tolist(), "heldout_seeds": heldout_seeds.tolist(),
               "table5": table5, "tuned": result.gains, "loss_history_m2":
               result.loss_history.tolist(), "iterations": result.iterations,
               "stopped": result.stopped,
               "heldout_mean_abs_deviation_m": {k: float(v.mean())
                                                for k, v in deviations.items()},
               "heldout_reduction": float(reduction),
               "heldout_reduction_both_arrived": float(reduction_both),
               "heldout_both_arrived": int(both.sum()), "heldout_status": statuses,
               "heldout_abs_deviation_m": {k: v.tolist() for k, v in deviations.items()}}
    write_outputs(out, {"gains.json": json_text(payload), "gains.png": fig})
    return 0


def _heldout(args, rover, heldout, table5, tuned):
    """Table 5's and the tuned gains' traverses of the held-out dunes: (|deviation| [m] per
    label, status counts, dunes where both arrived, mean reduction, reduction there)."""
    import numpy as np

    import terrajax as tj

    pose = tj.Pose(0.0, 0.0, 0.0)
    deviations, statuses, arrived = {}, {}, {}
    bar = progress_bar("held-out traverses (steps)", min_seconds=0.0)
    for k, (label, gains) in enumerate((("Table 5", table5), ("tuned", tuned))):
        def prog(done, total, k=k):
            bar(k * total + done, 2 * total)

        tr = tj.traverse(rover, heldout, tj.gains_controller(gains, rover), pose, 220,
                         1.0, goal_x=args.goal, progress=prog)
        deviations[label] = np.abs(np.asarray(tj.downhill_deviation(tr, pose)))
        arrived[label] = tr.status_names() == "arrived"
        names, counts = np.unique(tr.status_names(), return_counts=True)
        statuses[label] = dict(zip(names.tolist(), counts.tolist(), strict=True))
    reduction = 1 - deviations["tuned"].mean() / deviations["Table 5"].mean()
    both = arrived["Table 5"] & arrived["tuned"]
    reduction_both = (1 - deviations["tuned"][both].mean() / deviations["Table 5"][both].mean()
                      if both.any() else float("nan"))
    return deviations, statuses, both, reduction, reduction_both


def _print_gains(args, result, table5, train_seeds, heldout_seeds, deviations, statuses, both,
                 reduction, reduction_both):
    import terrajax as tj

    units = {"psi_d": ("deg", 180 / math.pi), "c_r": ("mm/deg", 1e3 * math.pi / 180),
             "psi_eps": ("deg", 180 / math.pi), "k_p": ("1/s", 1.0), "k_i": ("1/s²", 1.0),
             "k_d": ("-", 1.0)}
    print(f"trained on {args.train} dunes (seeds {train_seeds[0]}..{train_seeds[-1]}), "
          f"{result.iterations} iterations ({result.stopped}); training loss "
          f"{result.loss_history[0]:.4g} → {result.best_loss:.4g} m²")
    print(f"{'gain':8s} {'Table 5':>10s} {'tuned':>10s}  unit")
    for name in tj.GAIN_NAMES:
        unit, f = units[name]
        print(f"{name:8s} {table5[name] * f:10.4g} {result.gains[name] * f:10.4g}  {unit}")
    print(f"held-out ({args.heldout} dunes, seeds {heldout_seeds[0]}..{heldout_seeds[-1]}, "
          f"exact dead band): mean |deviation| Table 5 {deviations['Table 5'].mean():.3f} m, "
          f"tuned {deviations['tuned'].mean():.3f} m: {100 * reduction:.1f} % lower")
    print(f"  on the {int(both.sum())} dunes where both arrived: "
          f"{100 * reduction_both:.1f} % lower")
    for label in deviations:
        print(f"  {label}: " + ", ".join(f"{s} {c}" for s, c in statuses[label].items()))


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("optimize", help="gradient-based optimisation (optimize roll, "
                                        "optimize gains)")
    opt = p.add_subparsers(dest="target", metavar="TARGET")
    q = opt.add_parser("roll", help="the roll that minimises slip, sideslip and rollover risk",
                       description="Minimises J = (s/0.05)^2 + (beta/2deg)^2 + (risk/0.5)^2 "
                                   "over the rover's roll range, the centre of gravity moving "
                                   "with the legs, and compares with psi_h = alpha and 0.")
    q.add_argument("--slope-deg", "--slope", dest="slope",
                   default="5:30:5", help="slopes [deg] (default 5:30:5)")
    q.add_argument("--mass-kg", "--mass", dest="mass", default=None,
                   help="rover masses [kg] (default: the rover's mass_kg, and with a 10 kg "
                        "payload; El-Dorado-II-B: 35,45)")
    add_rover_soil_flags(q, rover_default="el_dorado_2b")
    q.add_argument("--out", default="out/optimize", help="output folder")
    q.set_defaults(func=cmd_optimize_roll)
    q = opt.add_parser("gains", help="tune the roll and yaw gains through batched rollouts",
                       description="Gradient descent (Adam) on the mean squared final "
                                   "downhill deviation rate plus a traction penalty over "
                                   "training dunes, then the tuned and Table 5's gains on "
                                   "held-out dunes.")
    q.add_argument("--train", type=positive_int, default=8, help="training dunes (default 8)")
    q.add_argument("--heldout", type=positive_int, default=32, help="held-out dunes (default 32)")
    q.add_argument("--iterations", type=positive_int, default=20, help="Adam steps at most")
    q.add_argument("--learning-rate", type=finite_float, default=0.05,
                   help="Adam's step in the scaled coordinates (default 0.05)")
    q.add_argument("--steps", type=positive_int, default=220, help="training rollout steps")
    q.add_argument("--dt-s", "--dt", dest="dt",
                   type=finite_float, default=1.0, help="training time step [s]")
    q.add_argument("--goal-m", "--goal", dest="goal",
                   type=finite_float, default=8.0, help="traverse length [m]")
    add_rover_soil_flags(q, rover_default="el_dorado_2b", soil=False)
    add_dune_soil_flags(q)
    q.add_argument("--out", default="out/optimize", help="output folder")
    q.set_defaults(func=cmd_optimize_gains)
