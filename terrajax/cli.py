"""The `terrajax` command line: `forces` (Fig. 11), `sweep` (Fig. 10, 16), `fit`, `traverse`
(Fig. 23).

Degrees at the edges only: every angle flag ends in `_deg` or says "deg" in its help. Errors in
the arguments or the input files print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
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
    import os

    import jax

    jax.config.update("jax_enable_x64", True)
    # JAX's persistent compilation cache: the first run on a machine compiles (~10 s), later
    # runs load the compiled solver. TERRAJAX_CACHE_DIR="" switches it off.
    cache = os.environ.get("TERRAJAX_CACHE_DIR",
                           os.path.join(os.path.expanduser("~"), ".cache", "terrajax", "jax"))
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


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


class ProgressBar:
    """A one-line progress bar on stderr, shown only once the work has taken over a second.

    On a terminal it redraws in place (at most 10 times a second); into a file or a pipe it
    writes one line per tenth of the work, so that logs stay readable."""

    def __init__(self, label, min_seconds=1.0, stream=None):
        self.label = label
        self.start = time.perf_counter()
        self.min_seconds = min_seconds
        self.stream = stream or sys.stderr
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self.shown = False
        self.last_draw = -1.0
        self.last_tenth = -1

    def __call__(self, done, total):
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.min_seconds and (done < total or not self.shown):
            return
        tenth = int(10 * done / max(total, 1))
        if done < total:
            if self.interactive and now - self.last_draw < 0.1:
                return
            if not self.interactive and tenth == self.last_tenth:
                return
        self.last_draw, self.last_tenth = now, tenth
        width = 30
        filled = int(width * done / max(total, 1))
        rate = done / elapsed if elapsed > 0 else 0.0
        line = (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                f"{done}/{total} ({rate:,.0f}/s, {elapsed:.1f} s)")
        if self.interactive:
            self.stream.write("\r" + line + ("\n" if done >= total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True


TABLE2_PANELS = [(23.8, 10.0), (23.8, 15.0), (23.8, 20.0), (33.8, 20.0)]


def cmd_sweep(args):
    _setup_jax()
    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import atomic_savefig, atomic_write_text, csv_text

    rolls = parse_list(args.roll, "roll")
    if args.mass is None and args.slope is None:
        panels = TABLE2_PANELS
    else:
        masses = parse_list(args.mass, "mass") if args.mass else [23.8]
        slopes = parse_list(args.slope, "slope") if args.slope else [10.0, 15.0, 20.0]
        panels = [(m, a) for m in masses for a in slopes]
    for m, a in panels:
        if m <= 0:
            raise UsageError(f"--mass: masses must be positive, got {m:g}.")
        if not 0 <= a < 60:
            raise UsageError(f"--slope: slopes must lie in [0, 60) degrees, got {a:g}.")
    if any(abs(r) >= 60 for r in rolls):
        raise UsageError("--roll: rolls must lie in (-60, 60) degrees.")
    rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
    cond_mass = np.repeat([m for m, _ in panels], len(rolls))
    cond_slope = np.radians(np.repeat([a for _, a in panels], len(rolls)))
    cond_roll = np.radians(np.tile(rolls, len(panels)))
    bar = ProgressBar("sweep")
    eq = tj.solve_conditions(rover, soil, cond_slope, cond_roll, cond_mass,
                             chunk_size=args.chunk, progress=bar)
    codes = np.asarray(eq.code)
    weight = cond_mass * float(soil.gravity)
    eff = cond_slope - cond_roll
    lateral_up = np.asarray(eq.load_uphill) * np.sin(eff)
    lateral_down = np.asarray(eq.load_downhill) * np.sin(eff)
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
    csv_path = out / "sweep.csv"
    atomic_write_text(csv_path, csv_text(
        ["mass_kg", "slope_deg", "roll_deg", "slip", "slip_angle_deg", "sinkage_uphill_mm",
         "sinkage_downhill_mm", "fy_uphill_N", "fy_downhill_N", "lateral_load_uphill_N",
         "lateral_load_downhill_N", "max_residual_per_weight", "code"], rows))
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
    fig16 = plots.fig16_slip(fig_panels, title="El-Dorado-II-A on Toyoura sand: simulated "
                                              "slip against roll (cf. Fig. 16)")
    fig10 = plots.fig10_lateral_load(fig10_panels, title="Lateral load per wheel against roll "
                                                         "(cf. Fig. 10)")
    atomic_savefig(fig16, out / "sweep_fig16.png", dpi=110)
    atomic_savefig(fig10, out / "sweep_fig10.png", dpi=110)
    names, counts = np.unique(codes, return_counts=True)
    summary = ", ".join(f"{tj.RESULT_CODES[int(c)]}: {n}"
                        for c, n in zip(names, counts, strict=True))
    print(f"{len(codes)} conditions ({summary}); weight {weight[0]:.1f} N for the first")
    for path in (csv_path, out / "sweep_fig16.png", out / "sweep_fig10.png"):
        print(f"wrote {path}")
    return 0


def _read_logs(args):
    """The campaign in `args.folder` (a bad log is a UsageError; skipped ones are listed)."""
    from terrajax._logs import LogError, read_campaign

    try:
        campaign = read_campaign(args.folder, skip_bad=args.skip_bad)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    for _path, reason in campaign.skipped:
        print(f"skipped {reason}", file=sys.stderr)
    return campaign


def _fit_params(args):
    """The fields named by --params, checked against what `fit` can fit (after _setup_jax)."""
    from terrajax._fit import FITTABLE

    params = tuple(p.strip() for p in args.params.split(",") if p.strip())
    for p in params:
        if p not in FITTABLE:
            raise UsageError(f"--params: cannot fit '{p}'; choose from {', '.join(FITTABLE)}.")
    return params


def _strict_json(value):
    """`value` with every non-finite float as None (JSON null: strict JSON has no NaN or
    infinity; an interval's null end is one the data do not bound)."""
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


#: Exit code of `terrajax fit` when the fit failed (not converged, or no finite covariance):
#: fit.json is still written, marked failed, for diagnosis; no verdict says "determined".
EXIT_FIT_FAILED = 3


def _fit_failure(result):
    """Why a fit is not a result (None if it is one): not converged, or no finite covariance."""
    import numpy as np

    if result.code != "converged":
        return f"the fit ended with code '{result.code}' after {result.iterations} iterations"
    if not np.all(np.isfinite(result.covariance)) or not all(
            v > 0 and math.isfinite(v) for v in result.stderr.values()):
        return "the covariance is singular or not finite (a parameter the data cannot move)"
    return None


def cmd_fit(args):
    campaign = _read_logs(args)
    _setup_jax()
    import json

    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import atomic_savefig, atomic_write_text

    params = _fit_params(args)
    start = time.perf_counter()

    def progress(it, total, loss):
        elapsed = time.perf_counter() - start
        sys.stderr.write(f"\rfit: iteration {it}/{total}, loss {loss:.4g} ({elapsed:.0f} s)")
        sys.stderr.flush()

    bar = ProgressBar("fit: profile intervals, fixed values", min_seconds=0.0)

    def profile_progress(done, planned):
        if not bar.shown:
            sys.stderr.write("\n")  # end the descent's line
        bar(done, planned)

    result = tj.fit(campaign, tj.Soil.toyoura(), params, starts=args.starts,
                    robust=args.robust, weights=args.weights, progress=progress,
                    profile_progress=profile_progress)
    if not bar.shown:
        sys.stderr.write("\n")
    failed = _fit_failure(result)
    if failed:
        result = dataclasses.replace(result, verdict={p: "failed" for p in result.params},
                                     reason={p: failed for p in result.params})
    units = {"k": ("m", 1.0), "delta": ("deg", 180 / math.pi), "ca": ("Pa", 1.0),
             "c": ("Pa", 1.0), "phi": ("deg", 180 / math.pi)}
    print(f"{len(campaign.runs)} runs, {len(params)} parameters, {result.code} after "
          f"{result.iterations} iterations, chi2/dof = {result.chi2_per_dof:.2f} "
          f"({result.dof} dof, p = {result.p_value:.2g})")
    if result.soil_variation is not None:
        print(f"weights: per condition, from a run-to-run soil variation of "
              f"{100 * result.soil_variation:.1f} % in k and kphi (estimated from the "
              f"replicates); each run's sigma: slip {np.min(result.sigma_slip):.4f}–"
              f"{np.max(result.sigma_slip):.4f}, slip angle "
              f"{math.degrees(np.min(result.sigma_slip_angle)):.3f}–"
              f"{math.degrees(np.max(result.sigma_slip_angle)):.3f} deg")
    else:
        print(f"weights: pooled, one run-to-run scatter for every condition (slip "
              f"{result.sigma_replicate[0]:.4f}, slip angle "
              f"{math.degrees(result.sigma_replicate[1]):.3f} deg) with each run's standard "
              "error")
    if result.misfit:
        print(f"MISFIT: chi2/dof = {result.chi2_per_dof:.2f} is improbable for {result.dof} "
              f"degrees of freedom (p = {result.p_value:.1e} < {tj.MISFIT_P_VALUE:g}): the model "
              "does not describe these data; intervals are widened by sqrt(chi2/dof) and the "
              "estimates may be biased.")
    print(f"{'parameter':14s} {'estimate':>12s} {'std error':>12s} {'95 % profile interval':>24s} "
          f"{'95 % Wald interval':>24s}  verdict")

    def bracket(lo, hi, f):
        def one(v):
            return f"{v * f:.4g}" if math.isfinite(v) else ("-inf" if v < 0 else "inf")
        return f"[{one(lo)}, {one(hi)}]"

    for p in params:
        unit, f = units.get(p, ("", 1.0))
        label = f"{p} [{unit}]" if unit else p
        print(f"{label:14s} {result.estimate[p] * f:12.5g} {result.stderr[p] * f:12.3g} "
              f"{bracket(*result.interval95[p], f):>24s} "
              f"{bracket(*result.wald_interval95[p], f):>24s}  {result.verdict[p]}")
    for p in params:
        if result.verdict[p] != "determined":
            print(f"  {p}: {result.reason[p]}")
    if result.profile_found_lower_loss:
        print("  warning: a profile point reached a lower loss than the fit; the fit may have "
              "stopped short of the minimum (try more --starts).")
    out = Path(args.out)
    payload = {
        "params": list(params),
        "estimate": result.estimate, "stderr": result.stderr,
        "interval95": {p: list(v) for p, v in result.interval95.items()},
        "interval_kind": result.interval_kind,
        "wald_interval95": {p: list(v) for p, v in result.wald_interval95.items()},
        "profile": None if result.profile is None else {
            p: {"value": np.asarray(g).tolist(), "delta_chi2_scaled": np.asarray(d).tolist()}
            for p, (g, d) in result.profile.items()},
        "covariance": np.asarray(result.covariance).tolist(),
        "correlation": np.asarray(result.correlation).tolist(),
        "verdict": result.verdict, "reason": result.reason,
        "information_eigenvalues": np.asarray(result.information_eigenvalues).tolist(),
        "loss": result.loss, "loss_history": np.asarray(result.loss_history).tolist(),
        "chi2_per_dof": result.chi2_per_dof, "chi2": result.chi2, "dof": result.dof,
        "p_value": result.p_value, "misfit": result.misfit,
        "profile_found_lower_loss": result.profile_found_lower_loss, "code": result.code,
        "iterations": result.iterations, "starts": result.starts,
        "sigma_replicate": {"slip": result.sigma_replicate[0],
                            "slip_angle_rad": result.sigma_replicate[1]},
        "weights": result.weights, "soil_variation": result.soil_variation,
        "runs": [{"run_id": r.run_id, "path": r.path, "slip": r.slip, "slip_se": r.slip_se,
                  "slip_angle_rad": r.slip_angle, "slip_angle_se_rad": r.slip_angle_se,
                  "predicted_slip": float(ps), "predicted_slip_angle_rad": float(pb),
                  "sigma_slip": float(ss), "sigma_slip_angle_rad": float(sb)}
                 for r, ps, pb, ss, sb in zip(campaign.runs, result.predicted_slip,
                                              result.predicted_slip_angle, result.sigma_slip,
                                              result.sigma_slip_angle, strict=True)],
        "skipped": [{"path": p, "reason": why} for p, why in campaign.skipped],
    }
    # model curves at the fitted soil, one panel per (slope, mass)
    rover = tj.Rover.el_dorado_2a()
    keys = sorted({(round(r.mass, 3), round(math.degrees(r.slope), 3)) for r in campaign.runs})
    rolls = np.linspace(min(math.degrees(r.roll) for r in campaign.runs),
                        max(math.degrees(r.roll) for r in campaign.runs), 21)
    cm = np.repeat([k[0] for k in keys], len(rolls))
    ca = np.radians(np.repeat([k[1] for k in keys], len(rolls)))
    cr = np.radians(np.tile(rolls, len(keys)))
    curves = tj.solve_conditions(rover, result.soil, ca, cr, cm, chunk_size=len(cm))
    panels = []
    for k, (m, a) in enumerate(keys):
        sl = slice(k * len(rolls), (k + 1) * len(rolls))
        here = [i for i, r in enumerate(campaign.runs) if round(r.mass, 3) == m and
                round(math.degrees(r.slope), 3) == a]
        runs = [campaign.runs[i] for i in here]
        # error bars: ±1.96 σ of the fit's weights (measurement and run-to-run scatter)
        panels.append(dict(
            slope_deg=a, mass=m, roll_deg=rolls, slip=np.asarray(curves.slip[sl]),
            slip_angle_deg=np.degrees(np.asarray(curves.slip_angle[sl])),
            meas_roll_deg=[math.degrees(r.roll) for r in runs],
            meas_slip=[r.slip for r in runs],
            meas_slip_err=[1.96 * float(result.sigma_slip[i]) for i in here],
            meas_slip_angle_deg=[math.degrees(r.slip_angle) for r in runs],
            meas_slip_angle_err=[1.96 * math.degrees(float(result.sigma_slip_angle[i]))
                                 for i in here]))
    est = ", ".join(f"{p} = {result.estimate[p] * units.get(p, ('', 1.0))[1]:.4g} "
                    f"{units.get(p, ('', 1.0))[0]}".rstrip() for p in params)
    fig = plots.fig16_slip(panels, title=f"Fitted model ({est}) and measured slip, cf. Fig. 16"
                                         "; error bars ±1.96 σ of each run's weight")
    payload["failed"] = failed
    atomic_write_text(out / "fit.json",
                      json.dumps(_strict_json(payload), indent=2, allow_nan=False) + "\n")
    atomic_savefig(fig, out / "fit.png", dpi=110)
    print(f"wrote {out / 'fit.json'}")
    print(f"wrote {out / 'fit.png'}")
    if failed:
        sys.stderr.write(f"terrajax fit: FAILED: {failed}; fit.json is marked failed (exit "
                         f"{EXIT_FIT_FAILED}).\n")
        return EXIT_FIT_FAILED
    return 0


CONTROLLERS = ("none", "roll", "yaw", "roll+yaw")
PAPER_RATIOS = {"roll": 0.37, "roll+yaw": 0.45}  # §5.3, one run each


def cmd_traverse(args):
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
    _setup_jax()
    import json

    import jax.numpy as jnp
    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import atomic_savefig, atomic_write_text, csv_text

    rover = tj.Rover.el_dorado_2b()
    speed = args.speed
    controllers = tj.table5_controllers(rover, speed)
    seeds = np.arange(args.first_seed, args.first_seed + args.seeds)
    terrains = tj.dunes(jnp.asarray(seeds))
    start = tj.Pose(0.0, 0.0, 0.0)
    bar = ProgressBar(f"traverse ({args.seeds} dunes × {len(names)} controllers, steps)")
    results = {}
    for k, name in enumerate(names):
        def progress(done, total, k=k):
            bar(k * total + done, len(names) * total)

        results[name] = tj.traverse(rover, terrains, controllers[name], start, args.steps,
                                    args.dt, goal_x=args.goal, progress=progress)
    elapsed = time.perf_counter() - bar.start

    summary, rows = {}, []
    deviation = {n: np.asarray(tj.downhill_deviation(results[n], start)) for n in names}
    reference = deviation.get("none")
    ratios = {}
    for name in names:
        tr = results[name]
        status = tr.status_names()
        heading = np.degrees(np.asarray(tr.heading))
        entry = {
            "deviation_m": {"mean": float(np.mean(deviation[name])),
                            "std": float(np.std(deviation[name], ddof=1)) if args.seeds > 1
                            else 0.0,
                            "median": float(np.median(deviation[name]))},
            "final_heading_deg_abs_mean": float(np.mean(np.abs(heading[:, -1]))),
            "heading_deg_rms": float(np.sqrt(np.mean(heading**2))),
            "status": {s: int(np.sum(status == s)) for s in sorted(set(status))},
        }
        if reference is not None and name != "none":
            ratio = deviation[name] / reference
            ratios[name] = ratio
            entry["ratio_to_none"] = {"mean": float(np.mean(ratio)),
                                      "std": float(np.std(ratio, ddof=1)) if args.seeds > 1
                                      else 0.0,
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

    print(f"{args.seeds} dunes (seeds {seeds[0]}..{seeds[-1]}), El-Dorado-II-B at "
          f"{speed * 1e3:.0f} mm/s, {args.goal:g} m, dt = {args.dt:g} s: {elapsed:.1f} s")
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

    out = Path(args.out)
    i_plot = int(np.where(seeds == args.plot_seed)[0][0])
    runs, series_rows = {}, []
    for name in names:
        tr = results[name]
        runs[name] = dict(time=np.asarray(tr.time[i_plot]), x=np.asarray(tr.x[i_plot]),
                          y=np.asarray(tr.y[i_plot]),
                          heading_deg=np.degrees(np.asarray(tr.heading[i_plot])),
                          roll_deg=np.degrees(np.asarray(tr.roll[i_plot])),
                          slope_deg=np.degrees(np.asarray(tr.slope[i_plot])),
                          status=str(tr.status_names()[i_plot]))
        for j in range(args.steps):
            series_rows.append([name, float(tr.time[i_plot, j]), float(tr.x[i_plot, j]),
                                float(tr.y[i_plot, j]), float(np.degrees(tr.heading[i_plot, j])),
                                float(np.degrees(tr.roll[i_plot, j])),
                                float(np.degrees(tr.slope[i_plot, j])),
                                float(tr.slip[i_plot, j, 0]), float(tr.slip[i_plot, j, 1]),
                                float(np.degrees(tr.slip_angle[i_plot, j, 0])),
                                float(np.degrees(tr.slip_angle[i_plot, j, 1])),
                                float(tr.legs[i_plot, j, 0] * 1e3),
                                float(tr.legs[i_plot, j, 1] * 1e3),
                                tj.STATUS_CODES[int(tr.status[i_plot, j])]])
    terrain = tj.dune(int(args.plot_seed))
    (x0, x1), (y0, y1) = terrain.extent
    terrain_map = dict(x=np.linspace(x0, x1, terrain.height.shape[1]),
                       y=np.linspace(y0, y1, terrain.height.shape[0]),
                       height=np.asarray(terrain.height), looseness=np.asarray(terrain.looseness))
    fig23 = plots.fig23_traverse(runs, terrain_map, title=f"Dune seed {args.plot_seed}: "
                                 "traverses without and with control (cf. Fig. 23)")
    fig_sum = plots.traverse_summary({n: deviation[n] for n in names}, ratios, PAPER_RATIOS,
                                     title=f"{args.seeds} procedural dunes, El-Dorado-II-B")
    payload = {"seeds": [int(s) for s in seeds], "steps": args.steps, "dt_s": args.dt,
               "goal_m": args.goal, "speed_m_s": speed, "rover": "el_dorado_2b",
               "elapsed_s": elapsed, "controllers": summary}
    atomic_write_text(out / "traverse_runs.csv", csv_text(
        ["seed", "controller", "status", "downhill_deviation_m", "x_end_m", "y_end_m",
         "heading_end_deg", "max_abs_heading_deg", "ratio_to_none"], rows))
    atomic_write_text(out / f"traverse_seed{args.plot_seed}.csv", csv_text(
        ["controller", "time_s", "x_m", "y_m", "heading_deg", "roll_deg", "slope_deg",
         "slip_front", "slip_rear", "slip_angle_front_deg", "slip_angle_rear_deg",
         "leg_right_mm", "leg_left_mm", "status"], series_rows))
    atomic_write_text(out / "traverse.json", json.dumps(payload, indent=2) + "\n")
    atomic_savefig(fig23, out / "traverse_fig23.png", dpi=110)
    atomic_savefig(fig_sum, out / "traverse_summary.png", dpi=110)
    for f in ("traverse_runs.csv", f"traverse_seed{args.plot_seed}.csv", "traverse.json",
              "traverse_fig23.png", "traverse_summary.png"):
        print(f"wrote {out / f}")
    return 0


def cmd_optimize_roll(args):
    slopes = parse_list(args.slope, "slope")
    masses = parse_list(args.mass, "mass")
    if any(not 0 <= a < 60 for a in slopes):
        raise UsageError("--slope: slopes must lie in [0, 60) degrees.")
    if any(m <= 0 for m in masses):
        raise UsageError("--mass: masses must be positive.")
    _setup_jax()
    import json

    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._io import atomic_savefig, atomic_write_text, csv_text

    rover = tj.Rover.el_dorado_2b() if args.rover == "el_dorado_2b" else tj.Rover.el_dorado_2a()
    soil = tj.Soil.toyoura()
    low, high = float(rover.roll_min), float(rover.roll_max)
    a = np.radians(np.array(slopes))
    bar = ProgressBar("optimize roll (masses)", min_seconds=0.0)
    bar(0, len(masses))
    strategies = {"optimal": {}, "levelled ψh = α": {}, "ψh = 0": {}}
    rows, report = [], []
    for k, m in enumerate(masses):
        opt = tj.optimal_roll(rover, soil, a, m)
        level = tj.evaluate_roll(rover, soil, a, np.clip(a, low, high), m)
        flat = tj.evaluate_roll(rover, soil, a, np.clip(0.0, low, high), m)
        for label, r in (("optimal", opt), ("levelled ψh = α", level), ("ψh = 0", flat)):
            strategies[label][m] = dict(roll_deg=np.degrees(np.asarray(r.roll)),
                                        slip=np.asarray(r.slip),
                                        slip_angle_deg=np.degrees(np.asarray(r.slip_angle)),
                                        risk=np.asarray(r.risk), cost=np.asarray(r.cost))
        for i, slope in enumerate(slopes):
            entry = {"mass_kg": m, "slope_deg": slope}
            for label, key in (("optimal", "optimal"), ("levelled ψh = α", "levelled"),
                               ("ψh = 0", "zero_roll")):
                v = strategies[label][m]
                entry[key] = {f: float(v[f][i]) for f in ("roll_deg", "slip", "slip_angle_deg",
                                                           "risk", "cost")}
            entry["optimal"]["at_bound"] = bool(opt.at_bound[i])
            entry["optimal"]["converged"] = bool(opt.converged[i])
            report.append(entry)
            o, lv = entry["optimal"], entry["levelled"]
            rows.append([m, slope, o["roll_deg"], o["slip"], o["slip_angle_deg"], o["risk"],
                         o["cost"], lv["roll_deg"], lv["slip"], lv["slip_angle_deg"],
                         lv["risk"], lv["cost"], entry["zero_roll"]["slip"],
                         entry["zero_roll"]["slip_angle_deg"], entry["zero_roll"]["risk"],
                         entry["zero_roll"]["cost"]])
        bar(k + 1, len(masses))
    w = tj.CostWeights()
    print(f"cost J = (s/{w.slip:g})² + (β/{math.degrees(w.slip_angle):g}°)² + "
          f"(risk/{w.risk:g})², risk = (Wd − Wu)/(Wd + Wu); {args.rover}, Toyoura sand, "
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
    out = Path(args.out)
    # ψh = 0 slips 10–50× more: it is in the table and the CSV, not on the same axes.
    shown = {k: v for k, v in strategies.items() if k != "ψh = 0"}
    fig = plots.optimal_roll_figure(slopes, shown, title=f"Optimal roll against the "
                                    f"levelled heuristic ψh = α ({args.rover}, Toyoura sand)")
    atomic_write_text(out / "optimize_roll.csv", csv_text(
        ["mass_kg", "slope_deg", "optimal_roll_deg", "optimal_slip", "optimal_slip_angle_deg",
         "optimal_risk", "optimal_cost", "levelled_roll_deg", "levelled_slip",
         "levelled_slip_angle_deg", "levelled_risk", "levelled_cost", "zero_roll_slip",
         "zero_roll_slip_angle_deg", "zero_roll_risk", "zero_roll_cost"], rows))
    payload = {"rover": args.rover, "soil": "toyoura",
               "cost": {"slip_ref": w.slip, "slip_angle_ref_deg": math.degrees(w.slip_angle),
                        "risk_ref": w.risk},
               "stopping": "coarse grid (17 points over the roll range), then 30 bisection "
                           "halvings of dJ/dψh over two grid spacings (bracket < 1e-8 rad)",
               "conditions": report}
    atomic_write_text(out / "optimize_roll.json", json.dumps(payload, indent=2) + "\n")
    atomic_savefig(fig, out / "optimize_roll.png", dpi=110)
    for f in ("optimize_roll.csv", "optimize_roll.json", "optimize_roll.png"):
        print(f"wrote {out / f}")
    return 0


def cmd_optimize_gains(args):
    if args.train < 1 or args.heldout < 1 or args.iterations < 1:
        raise UsageError("--train, --heldout and --iterations must be at least 1.")
    _setup_jax()
    import json

    import jax.numpy as jnp
    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._control import TABLE5_C_R, TABLE5_K_P, TABLE5_PSI_EPS
    from terrajax._io import atomic_savefig, atomic_write_text

    rover = tj.Rover.el_dorado_2b()
    table5 = dict(psi_d=0.0, c_r=TABLE5_C_R, psi_eps=TABLE5_PSI_EPS, k_p=TABLE5_K_P, k_i=0.0,
                  k_d=0.0)
    train_seeds = np.arange(1000, 1000 + args.train)
    heldout_seeds = np.arange(2000, 2000 + args.heldout)
    start = time.perf_counter()

    def progress(it, total, loss):
        sys.stderr.write(f"\rtune gains: iteration {it}/{total}, training loss {loss:.4g} m² "
                         f"({time.perf_counter() - start:.0f} s)")
        sys.stderr.flush()

    result = tj.tune_gains(rover, tj.dunes(jnp.asarray(train_seeds)), table5, steps=args.steps,
                           dt=args.dt, goal_x=args.goal, iterations=args.iterations,
                           learning_rate=args.learning_rate, progress=progress)
    sys.stderr.write("\n")
    heldout = tj.dunes(jnp.asarray(heldout_seeds))
    pose = tj.Pose(0.0, 0.0, 0.0)
    deviations, statuses, arrived = {}, {}, {}
    bar = ProgressBar("held-out traverses (steps)", min_seconds=0.0)
    for k, (label, gains) in enumerate((("Table 5", table5), ("tuned", result.gains))):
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
    atomic_write_text(out / "gains.json", json.dumps(payload, indent=2) + "\n")
    atomic_savefig(fig, out / "gains.png", dpi=110)
    for f in ("gains.json", "gains.png"):
        print(f"wrote {out / f}")
    return 0


def cmd_design(args):
    from terrajax._logs import read_campaign

    if args.campaigns < 1:
        raise UsageError("--campaigns must be at least 1.")

    campaign = _read_logs(args)
    _setup_jax()
    import json
    import tempfile

    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._design import RIG_LIMITS
    from terrajax._io import atomic_savefig, atomic_write_text, csv_text
    from terrajax._synthetic import simulate_campaign, true_soil

    params = _fit_params(args)
    start = time.perf_counter()

    def fit_progress(label):
        def progress(it, total, loss):
            sys.stderr.write(f"\r{label}: iteration {it}/{total}, loss {loss:.4g} "
                             f"({time.perf_counter() - start:.0f} s)")
            sys.stderr.flush()
        return progress

    base = tj.Soil.toyoura()
    # The replicates' scatter is modelled per condition: a relative run-to-run variation v of
    # the soil's k and kφ, estimated by the fit from the replicates, scatters each condition's
    # slip and slip angle by its own sensitivity (correlated within a run), and the fit
    # weights each run by it. --homoscedastic instead takes one pooled σ (each run's standard
    # error with the replicates' RMS scatter) for every condition, in the fits and the design.
    weights = "pooled" if args.homoscedastic else "soil-variation"
    current = tj.fit(campaign, base, params, starts=2, profile=False, weights=weights,
                     progress=fit_progress("fit the logs"))
    sys.stderr.write("\n")
    keys = sorted({(round(float(m), 6), round(float(a), 8), round(float(p), 8))
                   for m, a, p in zip(campaign.mass, campaign.slope, campaign.roll, strict=True)})
    reference = np.array(keys)
    runs = max(1, round(len(campaign.runs) / len(reference)))
    se_s = math.sqrt(float(np.mean(campaign.slip_se**2)))
    se_b = math.sqrt(float(np.mean(campaign.slip_angle_se**2)))
    if current.soil_variation is not None:
        variation = current.soil_variation
        sigma_s, sigma_b = se_s, se_b
    else:
        variation = None
        sigma_s = math.sqrt(se_s**2 + current.sigma_replicate[0] ** 2)
        sigma_b = math.sqrt(se_b**2 + current.sigma_replicate[1] ** 2)
    focus = params if args.focus is None else tuple(
        f.strip() for f in args.focus.split(",") if f.strip())
    if not set(focus) <= set(params):
        raise UsageError(f"--focus: {', '.join(focus)} must be among --params.")
    bar = ProgressBar("design (selection steps)", min_seconds=0.0)
    design = tj.design_experiment(current.soil, params, reference, sigma_s, sigma_b, runs=runs,
                                  soil_variation=variation,
                                  pooled_weights=current.soil_variation is None, focus=focus,
                                  progress=bar)
    # Check by simulation: the same generator, fresh noise and soil, both campaigns, fitted
    # alike, `--campaigns` times each (one campaign's standard error is itself uncertain).
    degrees = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in reference]
    proposed = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in design.conditions]
    truth = true_soil()
    fits = {"reference": [], "design": []}
    for label, conds, counts, offset in (
            ("reference", degrees, [runs] * len(degrees), 0),
            ("design", proposed, [int(n) for n in design.runs], 1)):
        for r in range(args.campaigns):
            with tempfile.TemporaryDirectory() as tmp:
                simulate_campaign(args.seed + 2 * r + offset, tmp, conds, counts)
                simulated = read_campaign(tmp)
            fits[label].append(tj.fit(simulated, base, params, starts=2, profile=False,
                                      weights=weights, progress=fit_progress(
                f"simulate and fit the {label} ({r + 1}/{args.campaigns})")))
        sys.stderr.write("\n")
    units = {"k": ("mm", 1e3), "delta": ("deg", 180 / math.pi), "ca": ("Pa", 1.0),
             "c": ("Pa", 1.0), "phi": ("deg", 180 / math.pi), "kphi": ("", 1.0),
             "n": ("", 1.0)}
    print(f"current estimates from {len(campaign.runs)} runs: " + ", ".join(
        f"{p} = {current.estimate[p] * units.get(p, ('', 1.0))[1]:.4g} "
        f"{units.get(p, ('', 1.0))[0]}" for p in params))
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
        unit, f = units.get(p, ("", 1.0))
        pr, pd = design.stderr_reference[p] * f, design.stderr_design[p] * f
        sr, sd = (float(np.mean([ft.stderr[p] for ft in fits[k]])) * f
                  for k in ("reference", "design"))
        spread = {k: float(np.std([ft.estimate[p] for ft in fits[k]], ddof=1)) * f
                  if args.campaigns > 1 else float("nan") for k in fits}
        true_value = float(getattr(truth, p))
        covered = {k: sum(abs(ft.estimate[p] - true_value) <= 1.96 * ft.stderr[p]
                          for ft in fits[k]) for k in fits}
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
    out = Path(args.out)
    fig = plots.design_figure(
        params, {p: f"[{units.get(p, ('', 1.0))[0]}]" for p in params},
        {"predicted, reference": {p: table[p]["predicted_reference"] for p in params},
         "predicted, design": {p: table[p]["predicted_design"] for p in params},
         "reported, reference": {p: table[p]["simulated_reference"] for p in params},
         "reported, design": {p: table[p]["simulated_design"] for p in params},
         "spread, reference": {p: table[p]["spread_reference"] for p in params},
         "spread, design": {p: table[p]["spread_design"] for p in params}},
        np.array(degrees), np.array(proposed), design.runs,
        title=f"{'D' if set(focus) == set(params) else 'Ds'}-optimal sandbox campaign "
              f"(for {', '.join(focus)}) against the reference grid")
    payload = {"params": list(params), "current_estimate": current.estimate,
               "sigma_slip": sigma_s, "sigma_slip_angle_rad": sigma_b,
               "soil_variation": variation, "focus": list(focus),
               "rig_limits": RIG_LIMITS,
               "criterion": f"log det of the predicted covariance of {', '.join(focus)} "
                            "(D-optimal, Ds with a focus), greedy then Fedorov exchange until "
                            "no swap improves it",
               "proposed": [{"mass_kg": c[0], "slope_deg": c[1], "roll_deg": c[2],
                             "runs": int(n)} for c, n in zip(proposed, design.runs,
                                                              strict=True)],
               "stderr": table}
    atomic_write_text(out / "design.csv", csv_text(
        ["mass_kg", "slope_deg", "roll_deg", "runs"],
        [[c[0], c[1], c[2], int(n)] for c, n in zip(proposed, design.runs, strict=True)]))
    atomic_write_text(out / "design.json", json.dumps(payload, indent=2) + "\n")
    atomic_savefig(fig, out / "design.png", dpi=110)
    for f in ("design.csv", "design.json", "design.png"):
        print(f"wrote {out / f}")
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

    p = sub.add_parser("sweep", help="equilibrium slip against roll, slope and mass (Fig. 10, 16)",
                       description="With no --mass/--slope it runs Table 2's conditions: 23.8 kg "
                                   "on 10, 15, 20 deg and 33.8 kg on 20 deg.")
    p.add_argument("--mass", default=None, help="rover masses [kg], list or start:stop:step")
    p.add_argument("--slope", default=None, help="slope angles [deg], list or start:stop:step")
    p.add_argument("--roll", default="0:20:1", help="roll angles [deg] (default 0:20:1)")
    p.add_argument("--chunk", type=int, default=1024, help="conditions per compiled batch")
    p.add_argument("--out", default="out/sweep", help="output folder")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("fit", help="fit soil parameters to sandbox logs (slip and slip angle)")
    p.add_argument("folder", help="folder of sandbox logs (*.csv), e.g. data/sandbox")
    p.add_argument("--params", default="k,delta,ca", help="Soil fields to fit (comma list)")
    p.add_argument("--starts", type=int, default=2, help="starting points, batched")
    p.add_argument("--robust", action="store_true", help="Cauchy loss instead of squares")
    p.add_argument("--weights", choices=("soil-variation", "pooled"), default="soil-variation",
                   help="each run's sigma: from the run-to-run soil variation per condition "
                        "(default) or one pooled replicate scatter for every condition")
    p.add_argument("--skip-bad", action="store_true",
                   help="leave malformed logs out (listed) instead of stopping")
    p.add_argument("--out", default="out/fit", help="output folder")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("traverse", help="closed-loop traverses of procedural dunes (Fig. 23)",
                       description="El-Dorado-II-B crosses seeded procedural dunes (slope "
                                   "rising from 10-15 to 25-32 deg, wavy, patchy soil) under "
                                   "each controller; prints the downhill deviation and its "
                                   "ratio to the uncontrolled run next to the paper's.")
    p.add_argument("--controller", default="none,roll,roll+yaw",
                   help=f"comma list from {', '.join(CONTROLLERS)} (default none,roll,roll+yaw)")
    p.add_argument("--seeds", type=int, default=64, help="number of dunes (default 64)")
    p.add_argument("--first-seed", type=int, default=0, help="first dune seed (default 0)")
    p.add_argument("--plot-seed", type=int, default=0, help="dune drawn in Fig. 23 (default 0)")
    p.add_argument("--goal", type=float, default=8.0, help="traverse length along X [m]")
    p.add_argument("--speed", type=float, default=0.05, help="travel speed v0 [m/s]")
    p.add_argument("--steps", type=int, default=220, help="time steps at most (default 220)")
    p.add_argument("--dt", type=float, default=1.0, help="time step [s] (default 1)")
    p.add_argument("--out", default="out/traverse", help="output folder")
    p.set_defaults(func=cmd_traverse)

    p = sub.add_parser("optimize", help="gradient-based optimisation (optimize roll, "
                                        "optimize gains)")
    opt = p.add_subparsers(dest="target", required=True)
    q = opt.add_parser("roll", help="the roll that minimises slip, sideslip and rollover risk",
                       description="Minimises J = (s/0.05)^2 + (beta/2deg)^2 + (risk/0.5)^2 "
                                   "over the rover's roll range, the centre of gravity moving "
                                   "with the legs, and compares with psi_h = alpha and 0.")
    q.add_argument("--slope", default="5:30:5", help="slopes [deg] (default 5:30:5)")
    q.add_argument("--mass", default="35,45", help="rover masses [kg] (default 35,45)")
    q.add_argument("--rover", default="el_dorado_2b", choices=["el_dorado_2b", "el_dorado_2a"])
    q.add_argument("--out", default="out/optimize", help="output folder")
    q.set_defaults(func=cmd_optimize_roll)
    q = opt.add_parser("gains", help="tune the roll and yaw gains through batched rollouts",
                       description="Gradient descent (Adam) on the mean squared final "
                                   "downhill deviation rate plus a traction penalty over "
                                   "training dunes, then the tuned and Table 5's gains on "
                                   "held-out dunes.")
    q.add_argument("--train", type=int, default=8, help="training dunes (default 8)")
    q.add_argument("--heldout", type=int, default=32, help="held-out dunes (default 32)")
    q.add_argument("--iterations", type=int, default=20, help="Adam steps at most")
    q.add_argument("--learning-rate", type=float, default=0.05,
                   help="Adam's step in the scaled coordinates (default 0.05)")
    q.add_argument("--steps", type=int, default=220, help="training rollout steps")
    q.add_argument("--dt", type=float, default=1.0, help="training time step [s]")
    q.add_argument("--goal", type=float, default=8.0, help="traverse length [m]")
    q.add_argument("--out", default="out/optimize", help="output folder")
    q.set_defaults(func=cmd_optimize_gains)

    p = sub.add_parser("design", help="propose the sandbox runs that best pin down the fit",
                       description="Fits the logs, then proposes a campaign of the same size "
                                   "(D-optimal within the rig's limits), predicts the standard "
                                   "errors before and after, and checks them by simulating "
                                   "both campaigns and fitting them.")
    p.add_argument("folder", help="folder of sandbox logs, e.g. data/sandbox")
    p.add_argument("--params", default="k,delta,ca", help="Soil fields to fit (comma list)")
    p.add_argument("--seed", type=int, default=7, help="first seed of the simulated check")
    p.add_argument("--campaigns", type=int, default=5,
                   help="simulated campaigns of each kind in the check (default 5)")
    p.add_argument("--focus", default=None,
                   help="parameters whose uncertainty to shrink (Ds-optimal), e.g. delta,ca; "
                        "default all of --params (D-optimal)")
    p.add_argument("--homoscedastic", action="store_true",
                   help="one pooled scatter for every condition instead of the default model "
                        "of run-to-run soil variation (per condition, s and beta correlated)")
    p.add_argument("--skip-bad", action="store_true", help="leave malformed logs out")
    p.add_argument("--out", default="out/design", help="output folder")
    p.set_defaults(func=cmd_design)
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
