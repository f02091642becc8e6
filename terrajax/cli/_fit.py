"""`terrajax fit`: soil parameters from sandbox logs, with intervals and a misfit test."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from terrajax._fit_summary import summary_text
from terrajax._io import json_text
from terrajax._params import FITTABLE, SOIL_FIELDS

from ._common import (
    MAX_STARTS,
    FiguresAhead,
    IterationLine,
    UsageError,
    announce_compilation,
    check_work,
    fit_params,
    positive_int,
    preload_plots,
    run_signature,
    setup_jax,
    write_outputs,
)
from ._rover_soil import add_rover_soil_flags, choose_soil, rover_and_soil

#: Exit code of `terrajax fit` when the fit failed (not converged, or no finite covariance):
#: fit.json is still written, marked failed, for diagnosis; no verdict says "determined".
EXIT_FIT_FAILED = 3


def cmd_fit(args):
    check_work(args.starts, MAX_STARTS, "--starts", "a few starts find the minimum")
    setup_jax()
    from terrajax import _export

    signature = run_signature(args)
    _export.prefetch(signature)  # the programs load while the logs are read
    campaign, testbed = _read_folders(args)

    import terrajax as tj

    found = tj.find_outliers(campaign, testbed)
    for outlier in found:
        action = "kept (--keep-outliers)" if args.keep_outliers else "left out"
        print(f"{action}, a gross outlier: {outlier.describe()}", file=sys.stderr)
    if found and not args.keep_outliers:
        campaign, testbed = tj.without_outliers(campaign, testbed, found)

    params = fit_params(args)
    rover, rover_label, run_rovers, panels = None, "none (test-bed runs only)", [], None
    if campaign is not None:
        rover, rover_label = rover_and_soil(args, campaign, soil=False, per_run=True)
        run_rovers = rover if isinstance(rover, list) else [rover] * len(campaign.runs)
        panels = _panels(campaign, run_rovers)
    runs = (campaign.runs if campaign else ()) + (testbed.runs if testbed else ())
    soil, soil_label = choose_soil(args, runs)
    preload_plots()  # the checks are done: the figure will be needed
    announce_compilation("fit")
    progress, profile_progress, end_progress = _progress_lines()
    # The figures need the estimate and the model at the runs, not the profile intervals:
    # they are drawn while the profiles run.
    figures = FiguresAhead(lambda r: _figures(r, campaign, testbed, params, panels))
    result = tj.fit(campaign, soil, params, rover=rover, starts=args.starts,
                    robust=args.robust, weights=args.weights,
                    curves=None if panels is None else panels.curves, progress=progress,
                    profile_progress=profile_progress, testbed=testbed, outliers="keep",
                    on_estimate=figures.start)
    end_progress()
    failed = result.failure
    _report(result, campaign, testbed, params, rover_label, soil_label)
    payload = result.to_dict(campaign, testbed)
    if campaign is not None:
        distinct = list(dict.fromkeys(map(id, run_rovers)))
        payload["rover"] = {"source": rover_label, "toml": [
            run_rovers[panels.group.index(g)].to_toml() for g in range(len(distinct))]
            if len(distinct) > 1 else run_rovers[0].to_toml()}
    payload["soil"] = {"source": soil_label, "toml": soil.to_toml()}
    payload["outliers"] = [{"path": o.path, "quantity": o.quantity, "value": o.value,
                            "replicates_median": o.median, "robust_scatters": o.scatters,
                            "kept": bool(args.keep_outliers)} for o in found]
    payload["failed"] = failed
    outputs = {"fit.json": json_text(payload), **figures.finish(result)}
    write_outputs(Path(args.out), outputs)
    _export.remember(signature)
    if failed:
        sys.stderr.write(f"terrajax fit: FAILED: {failed}; fit.json is marked failed (exit "
                         f"{EXIT_FIT_FAILED}).\n")
        return EXIT_FIT_FAILED
    return 0


def _read_folders(args):
    """(rover campaign or None, test-bed campaign or None) from the folders (or table files)
    named: each folder holds one kind of input: sandbox logs, test-bed logs (told by a
    `# rig: single-wheel` line; then every log must have it) or tables of steady-state
    results (`# terrajax table v1`, `terrajax._tables`); at most one source of each kind."""
    from terrajax._logs import LogError, read_campaign
    from terrajax._tables import is_table
    from terrajax._testbed import is_testbed, read_testbed

    found = {}
    for folder in args.folders:
        path = Path(folder)
        logs = sorted(path.glob("*.csv")) if path.is_dir() else []
        try:
            if is_table(path) or (logs and all(is_table(f) for f in logs)):
                parts = _read_tables([path] if path.is_file() else logs)
            else:
                kind = _folder_kind(folder, logs, is_testbed)
                reader = read_testbed if kind == "testbed" else read_campaign
                parts = {kind: reader(folder, skip_bad=args.skip_bad)}
            for kind, runs in parts.items():
                if kind in found:
                    what = "test-bed" if kind == "testbed" else "rover"
                    raise UsageError(f"{folder}: a second source of {what} runs (after "
                                     f"{found[kind][0]}); give one folder of each kind.")
                found[kind] = (folder, runs)
        except LogError as exc:
            raise UsageError(str(exc)) from None
        for _folder, runs in (found[k] for k in parts):
            for _path, reason in runs.skipped:
                print(f"skipped {reason}", file=sys.stderr)
    return (found["rover"][1] if "rover" in found else None,
            found["testbed"][1] if "testbed" in found else None)


def _folder_kind(folder, logs, is_testbed):
    """"testbed" or "rover": the one kind of log in `folder`; a folder holding both is
    refused, naming the logs of the rarer kind (a stray log never decides the kind)."""
    bed = [f for f in logs if is_testbed(f)]
    if not bed:
        return "rover"
    if len(bed) == len(logs):
        return "testbed"
    rover = [f for f in logs if f not in bed]
    few, what = (bed, "test-bed") if len(bed) <= len(rover) else (rover, "rover")
    raise UsageError(f"{folder}: holds {len(rover)} rover and {len(bed)} test-bed logs; give "
                     f"one kind per folder (the {what} log{'s' if len(few) > 1 else ''}: "
                     f"{', '.join(f.name for f in few[:3])}{', ...' if len(few) > 3 else ''})."
                     )


def _read_tables(files):
    """{kind: the runs of every table of that kind} of the table `files`."""
    from terrajax import Campaign, TestbedCampaign
    from terrajax._tables import read_table

    runs = {}
    for f in files:
        table = read_table(f)
        kind = "testbed" if isinstance(table, TestbedCampaign) else "rover"
        runs.setdefault(kind, []).extend(table.runs)
    return {kind: (TestbedCampaign if kind == "testbed" else Campaign)(runs=tuple(r))
            for kind, r in runs.items()}


class _Panels:
    """The plot's panels, one per (rover, mass, slope): `keys` (rover group, mass [kg], slope
    [deg]), `runs` (each panel's run indices), `rolls` [deg] of the model curves, `group`
    (each run's rover group), and `curves` = (run index, roll [rad]) for `fit`'s `curves`."""

    def __init__(self, keys, runs, rolls, group):
        import numpy as np

        self.keys, self.runs, self.rolls, self.group = keys, runs, rolls, group
        self.curves = (np.repeat([here[0] for here in runs], len(rolls)),
                       np.radians(np.tile(rolls, len(keys))))


def _panels(campaign, run_rovers):
    import numpy as np

    distinct = list(dict.fromkeys(map(id, run_rovers)))  # the distinct rovers, in log order
    group = [distinct.index(id(r)) for r in run_rovers]
    rolls = np.linspace(min(math.degrees(r.roll) for r in campaign.runs),
                        max(math.degrees(r.roll) for r in campaign.runs), 21)
    keys = sorted({(g, round(r.mass, 3), round(math.degrees(r.slope), 3))
                   for g, r in zip(group, campaign.runs, strict=True)})
    runs = [[i for i, r in enumerate(campaign.runs) if group[i] == g and
             round(r.mass, 3) == m and round(math.degrees(r.slope), 3) == a]
            for g, m, a in keys]
    return _Panels(keys, runs, rolls, group)


def _progress_lines():
    """(descent callback, profile callback, end) of the fit's progress lines."""
    from terrajax._progress import fit_progress_lines

    line = IterationLine()
    return (*fit_progress_lines(line), line.end)


def _report(result, campaign, testbed, params, rover_label, soil_label):
    """The fit's summary, weights, misfit warning and parameter table on stdout."""
    print(f"rover: {rover_label}; soil (the start, and every field not fitted): {soil_label}")
    counts = ([f"{len(campaign.runs)} rover runs"] if campaign else []) + \
        ([f"{len(testbed.runs)} test-bed runs"] if testbed else [])
    print(summary_text(result, counts))


def _figures(result, campaign, testbed, params, panels):
    """{file name: figure} of the fit: the rover runs' (`_figure`), the test bed's."""
    figures = {}
    if campaign is not None:
        figures["fit.png"] = _figure(result, campaign, params, panels)
    if testbed is not None:
        figures["testbed.png"] = _testbed_figure(result, testbed, params)
    return figures


def _figure(result, campaign, params, panels):
    """Fig. 16's panels: the fitted model's curves (from the fit) and the measured runs with
    ±1.96 σ of the fit's weights (measurement and run-to-run scatter)."""
    import numpy as np

    from terrajax import plots

    drawn = []
    for index, ((_g, m, a), here) in enumerate(zip(panels.keys, panels.runs, strict=True)):
        part = slice(index * len(panels.rolls), (index + 1) * len(panels.rolls))
        runs = [campaign.runs[i] for i in here]
        drawn.append(dict(
            slope_deg=a, mass=m, roll_deg=panels.rolls, slip=result.rover_runs.curve_slip[part],
            slip_angle_deg=np.degrees(result.rover_runs.curve_slip_angle[part]),
            meas_roll_deg=[math.degrees(r.roll) for r in runs],
            meas_slip=[r.slip for r in runs],
            meas_slip_err=[1.96 * float(result.rover_runs.sigma_slip[i]) for i in here],
            meas_slip_angle_deg=[math.degrees(r.slip_angle) for r in runs],
            meas_slip_angle_err=[1.96 * math.degrees(float(result.rover_runs.sigma_slip_angle[i]))
                                 for i in here],
            **({"label": Path(runs[0].metadata.get("rover", "")).name}
               if len(set(panels.group)) > 1 else {})))
    est = _estimates_text(result, params)
    return plots.fig16_slip(drawn, title=f"Fitted model ({est}) and measured slip, cf. Fig. 16"
                                         "; error bars ±1.96 σ of each run's weight")


def _testbed_figure(result, testbed, params):
    """The test-bed runs against the fitted model (`plots.testbed_forces`), a row per
    (load, tilt), error bars ±1.96 σ of each run's weight."""
    import numpy as np

    from terrajax import plots

    bed = result.testbed_runs
    torque = bed.predicted_torque is not None
    measured = np.stack([testbed.array("drawbar_pull"), testbed.array("side_force"),
                         1000 * testbed.array("sinkage")] + [testbed.array("torque")] * torque)
    fitted = np.stack([bed.predicted_drawbar_pull, bed.predicted_side_force,
                       1000 * bed.predicted_sinkage] + [bed.predicted_torque] * torque)
    error = 1.96 * np.stack([bed.sigma_drawbar_pull, bed.sigma_side_force,
                             1000 * bed.sigma_sinkage] + [bed.sigma_torque] * torque)
    est = _estimates_text(result, params)
    return plots.testbed_forces(testbed_rows(testbed, measured, error, fitted),
                                title=f"Test-bed runs and the fitted model ({est}); "
                                      "error bars ±1.96 σ of each run's weight",
                                torque=torque)


def testbed_rows(testbed, measured, error, fitted):
    """`plots.testbed_forces`' rows: a row per (load, tilt), a series per slip angle, of the
    per-run columns of `measured`, `error` and `fitted` (each (quantities, n_runs))."""
    import numpy as np

    load = np.round(testbed.array("load"), -1)
    tilt = np.degrees(testbed.array("contact_angle")).round(1)
    beta = np.degrees(testbed.array("slip_angle")).round(1)
    slip = testbed.array("slip")
    rows = []
    for w, g in sorted(set(zip(load, tilt, strict=True))):
        here = (load == w) & (tilt == g)
        series = [dict(slip_angle_deg=b, slip=slip[here & (beta == b)],
                       measured=measured[:, here & (beta == b)],
                       error=error[:, here & (beta == b)], fitted=fitted[:, here & (beta == b)])
                  for b in sorted(set(beta[here]))]
        rows.append(dict(label=f"load ≈ {w:g} N, tilt {g:g}°", series=series))
    return rows


def _estimates_text(result, params):
    """'k = 0.02487 m, delta = 15.28 deg, ...' for a figure's title."""
    return ", ".join(f"{p} = {result.estimate[p] * SOIL_FIELDS[p].per_si:.4g} "
                     f"{SOIL_FIELDS[p].unit}".rstrip() for p in params)


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("fit", help="fit soil parameters to sandbox logs (slip and slip angle) "
                                   "and/or single-wheel test-bed logs (forces, sinkage)")
    p.add_argument("folders", nargs="+", metavar="folder",
                   help="folder of sandbox logs (*.csv), e.g. data/sandbox, of single-wheel "
                        "test-bed logs, e.g. data/testbed, or of tables of steady-state "
                        "results (or one table file); one source of each kind for a joint "
                        "fit")
    p.add_argument("--params", default="k,delta,ca",
                   help="Soil fields to fit, a comma list of: " + ", ".join(FITTABLE))
    p.add_argument("--starts", type=positive_int, default=2, help="starting points, batched")
    p.add_argument("--robust", action="store_true", help="Cauchy loss instead of squares")
    p.add_argument("--weights", choices=("components", "soil-variation", "pooled"),
                   default="components",
                   help="each run's sigma: its SE with a fixed scatter per channel and the "
                        "soil's run-to-run variation (its condition's sensitivity), both "
                        "estimated from the replicates (components, the default); the soil's "
                        "variation alone (soil-variation); or one pooled replicate scatter for "
                        "every condition (pooled)")
    p.add_argument("--skip-bad", action="store_true",
                   help="leave malformed logs out (listed) instead of stopping")
    p.add_argument("--keep-outliers", action="store_true",
                   help="keep runs whose measurement sits more than 20 robust scatters from "
                        "its replicates' median (by default they are left out and listed)")
    add_rover_soil_flags(p, logs=True)
    p.add_argument("--out", default="out/fit", help="output folder")
    p.set_defaults(func=cmd_fit)
