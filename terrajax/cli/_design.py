"""`terrajax design`: the sandbox campaign that best pins down the fit, checked by simulation."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from terrajax._io import json_text
from terrajax._params import SOIL_FIELDS

from ._common import (
    IterationLine,
    UsageError,
    announce_compilation,
    fit_params,
    parse_list,
    positive_int,
    preload_plots,
    progress_bar,
    read_logs,
    run_signature,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_rover_soil_flags, rover_and_soil

#: Exit code when the fit of the logs, or a simulated campaign's fit, failed (not a result).
EXIT_FAILED = 3


def cmd_design(args):
    if args.campaigns < 1:
        raise UsageError("--campaigns must be at least 1.")

    setup_jax()
    from terrajax import _export

    signature = run_signature(args)
    _export.prefetch(signature)  # the programs load while the logs are read
    campaign = read_logs(args)

    import terrajax as tj
    from terrajax._io import csv_text

    params = fit_params(args)
    focus = _focus(args, params)
    line = IterationLine()

    def fit_progress(label):
        def progress(it, total, loss):
            line(f"{label}: iteration {it}, loss {loss:.4g}")
        return progress

    rover, rover_label, base, soil_label = rover_and_soil(args, campaign)
    grid = _candidates(args, rover)
    print(f"rover: {rover_label}; soil (the start): {soil_label}; candidates: masses "
          f"{', '.join(f'{m:g}' for m in grid['masses'])} kg, slopes "
          f"{', '.join(f'{a:g}' for a in grid['slopes_deg'])} deg, rolls "
          f"{', '.join(f'{r:g}' for r in grid['rolls_deg'])} deg")
    # The replicates' scatter is modelled per condition: a relative run-to-run variation v of
    # the soil's k and kφ, estimated by the fit from the replicates, scatters each condition's
    # slip and slip angle by its own sensitivity (correlated within a run), and the fit
    # weights each run by it. --homoscedastic instead takes one pooled σ (each run's standard
    # error with the replicates' RMS scatter) for every condition, in the fits and the design.
    weights = "pooled" if args.homoscedastic else "soil-variation"
    preload_plots()  # the checks are done: the figure will be needed
    announce_compilation("design")
    selection = {}

    def selection_progress(done, total):
        if not selection:  # the fit of the logs is done: end its line, start the bar
            line.end()
            selection["bar"] = progress_bar("design (selection steps)", min_seconds=0.0)
        selection["bar"](done, total)

    plan = tj.plan_campaign(campaign, base, params, rover=rover, weights=weights, focus=focus,
                            candidates=tj.candidate_conditions(grid), campaigns=args.campaigns,
                            seed=args.seed, fit_progress=fit_progress("fit the logs"),
                            design_progress=selection_progress,
                            check_progress=_check_progress(line, fit_progress))
    line.end()
    current, ref, design, check = plan
    if current.failure:  # nothing to design around: no output
        sys.stderr.write(f"terrajax design: FAILED: the fit of the logs is not a result "
                         f"({current.failure}); nothing was designed or written (exit "
                         f"{EXIT_FAILED}).\n")
        return EXIT_FAILED
    reference, runs, variation = ref.conditions, ref.runs, ref.soil_variation
    sigma_s, sigma_b = ref.sigma_slip, ref.sigma_slip_angle
    degrees = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in reference]
    proposed = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in design.conditions]
    failed_fits = sum(f.failure is not None for kind in check.fits
                      for f in check.fits[kind])
    table = _report(args, params, focus, campaign, current, design, check, reference, runs,
                    sigma_s, sigma_b, variation)
    fig = _figure(params, focus, table, degrees, proposed, design)
    payload = _payload(params, focus, current, ref, rover_label, soil_label, grid, proposed,
                       design, table, failed_fits)
    write_outputs(Path(args.out), {
        "design.csv": csv_text(["mass_kg", "slope_deg", "roll_deg", "runs"],
                               [[c[0], c[1], c[2], int(n)]
                                for c, n in zip(proposed, design.runs, strict=True)]),
        "design.json": json_text(payload), "design.png": fig})
    _export.remember(signature)
    if failed_fits:
        sys.stderr.write(f"terrajax design: FAILED: {failed_fits} of the simulated campaigns' "
                         "fits did not converge, so the check's standard errors are not "
                         f"results; design.json says so (exit {EXIT_FAILED}).\n")
        return EXIT_FAILED
    return 0


def _check_progress(line, fit_progress):
    """The simulated campaigns' progress: a line per fit, ended when the next fit starts."""
    last = {"label": None}

    def progress(label, it, total, loss):
        if last["label"] not in (None, label):
            line.end()
        last["label"] = label
        fit_progress(label)(it, total, loss)

    return progress


def _candidates(args, rover):
    """The candidate grid of --masses, --slopes and --rolls (defaults: the rover's)."""
    import terrajax as tj

    try:
        return tj.candidate_grid(
            rover, *(None if text is None else parse_list(text, name) for text, name in
                     ((args.masses, "masses"), (args.slopes, "slopes"), (args.rolls, "rolls"))))
    except tj.InputError as exc:
        raise UsageError(f"design: {exc}") from None


def _payload(params, focus, current, ref, rover_label, soil_label, grid, proposed, design,
             table, failed_fits):
    """design.json's content."""
    return {"params": list(params), "current_estimate": current.estimate,
            "sigma_slip": ref.sigma_slip, "sigma_slip_angle_rad": ref.sigma_slip_angle,
            "soil_variation": ref.soil_variation, "focus": list(focus),
            "rover": rover_label, "soil": soil_label, "rig_limits": grid,
            "criterion": f"log det of the predicted covariance of {', '.join(focus)} "
                         "(D-optimal, Ds with a focus), greedy then Fedorov exchange (single "
                         "runs and whole conditions moved) until no move improves it",
            "proposed": [{"mass_kg": c[0], "slope_deg": c[1], "roll_deg": c[2],
                          "runs": int(n)} for c, n in zip(proposed, design.runs, strict=True)],
            "stderr": table, "failed_simulated_fits": failed_fits}


def _focus(args, params):
    """The parameters of --focus (default all of --params), checked."""
    focus = params if args.focus is None else tuple(
        f.strip() for f in args.focus.split(",") if f.strip())
    if not focus:
        raise UsageError("--focus: name at least one of --params, e.g. delta,ca.")
    if not set(focus) <= set(params):
        raise UsageError(f"--focus: {', '.join(focus)} must be among --params.")
    return focus


def _report(args, params, focus, campaign, current, design, check, reference, runs, sigma_s,
            sigma_b, variation):
    """Print the estimates, the proposal and the predicted against simulated standard errors;
    returns the table per parameter (in the report's units)."""
    fits = check.fits
    print(f"current estimates from {len(campaign.runs)} runs: " + ", ".join(
        f"{p} = {current.estimate[p] * SOIL_FIELDS[p].per_si:.4g} {SOIL_FIELDS[p].unit}"
        for p in params))
    noise = ("" if variation is None else
             f"; run-to-run soil variation (k, kφ) estimated {100 * variation:.1f} %")
    print(f"per-run σ: slip {sigma_s:.4f}, slip angle {math.degrees(sigma_b):.3f}°{noise}; "
          f"criterion: log det of the covariance of {', '.join(focus)}; "
          f"{len(design.conditions)} distinct conditions, {int(design.runs.sum())} runs "
          f"(the reference: {len(reference)} × {runs})")
    print("proposed runs (mass, slope, roll, runs):")
    for (m, a, p), n in zip(design.conditions, design.runs, strict=True):
        print(f"  {m:5.1f} kg  {math.degrees(a):5.1f}°  {math.degrees(p):5.1f}°  × {int(n)}")
    print(f"standard errors: predicted; simulated and fitted over {args.campaigns} campaigns "
          f"each (mean reported standard error; spread = SD of the estimates)")
    print(f"{'parameter':10s} {'predicted: ref':>14s} {'design':>9s} {'reported: ref':>14s} "
          f"{'design':>9s} {'ratio':>6s} {'spread: ref':>12s} {'design':>9s} {'ratio':>6s}")
    table = {}
    for p in params:
        unit, f = SOIL_FIELDS[p].unit, SOIL_FIELDS[p].per_si
        pr, pd = design.stderr_reference[p] * f, design.stderr_design[p] * f
        sr, sd = (check.reported[k][p] * f for k in ("reference", "design"))
        spread = {k: check.spread[k][p] * f for k in fits}
        true_value = check.truth[p]
        covered = {k: check.covered[k][p] for k in fits}
        table[p] = dict(unit=unit, predicted_reference=pr, predicted_design=pd,
                        simulated_reference=sr, simulated_design=sd, simulated_ratio=sr / sd,
                        spread_reference=spread["reference"], spread_design=spread["design"],
                        spread_ratio=spread["reference"] / spread["design"],
                        truth=true_value * f, campaigns=args.campaigns,
                        estimates_reference=[ft.estimate[p] * f for ft in fits["reference"]],
                        estimates_design=[ft.estimate[p] * f for ft in fits["design"]],
                        covered_reference=int(covered["reference"]),
                        covered_design=int(covered["design"]))
        print(f"{p + ' [' + unit + ']':10s} {pr:14.4g} {pd:9.4g} {sr:14.4g} {sd:9.4g} "
              f"{sr / sd:5.2f}× {spread['reference']:12.4g} {spread['design']:9.4g} "
              f"{spread['reference'] / spread['design']:5.2f}×")
    print("95 % intervals covering the generator's truth: " + "; ".join(
        f"{p} reference {table[p]['covered_reference']}/{args.campaigns}, design "
        f"{table[p]['covered_design']}/{args.campaigns}" for p in params))
    return table


def _figure(params, focus, table, degrees, proposed, design):
    import numpy as np

    from terrajax import plots

    return plots.design_figure(
        params, {p: f"[{SOIL_FIELDS[p].unit}]" for p in params},
        {"predicted, reference": {p: table[p]["predicted_reference"] for p in params},
         "predicted, design": {p: table[p]["predicted_design"] for p in params},
         "reported, reference": {p: table[p]["simulated_reference"] for p in params},
         "reported, design": {p: table[p]["simulated_design"] for p in params},
         "spread, reference": {p: table[p]["spread_reference"] for p in params},
         "spread, design": {p: table[p]["spread_design"] for p in params}},
        np.array(degrees), np.array(proposed), design.runs,
        title=f"{'D' if set(focus) == set(params) else 'Ds'}-optimal sandbox campaign "
              f"(for {', '.join(focus)}) against the reference grid")


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("design", help="propose the sandbox runs that best pin down the fit",
                       description="Fits the logs, then proposes a campaign of the same size "
                                   "(D-optimal within the rover's and the rig's limits), "
                                   "predicts the standard "
                                   "errors before and after, and checks them by simulating "
                                   "both campaigns and fitting them.")
    p.add_argument("folder", help="folder of sandbox logs, e.g. data/sandbox")
    p.add_argument("--params", default="k,delta,ca", help="Soil fields to fit (comma list)")
    p.add_argument("--seed", type=int, default=7, help="first seed of the simulated check")
    p.add_argument("--campaigns", type=positive_int, default=5,
                   help="simulated campaigns of each kind in the check (default 5)")
    p.add_argument("--focus", default=None,
                   help="parameters whose uncertainty to shrink (Ds-optimal), e.g. delta,ca; "
                        "default all of --params (D-optimal)")
    p.add_argument("--homoscedastic", action="store_true",
                   help="one pooled scatter for every condition instead of the default model "
                        "of run-to-run soil variation (per condition, s and beta correlated)")
    p.add_argument("--masses-kg", "--masses", dest="masses", default=None,
                   help="candidate masses [kg], list or start:stop:step (default: the rover's "
                        "mass with 0, 5, 10, 15, 20 kg of payload)")
    p.add_argument("--slopes-deg", "--slopes", dest="slopes", default=None,
                   help="candidate slopes [deg] (default 5:30:5, the sandbox's tilts)")
    p.add_argument("--rolls-deg", "--rolls", dest="rolls", default=None,
                   help="candidate rolls [deg], within the rover's roll range (default: five "
                        "spanning it)")
    p.add_argument("--skip-bad", action="store_true", help="leave malformed logs out")
    add_rover_soil_flags(p, logs=True)
    p.add_argument("--out", default="out/design", help="output folder")
    p.set_defaults(func=cmd_design)
