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
    """A one-line progress bar on stderr, shown only once the work has taken over a second."""

    def __init__(self, label, min_seconds=1.0, stream=None):
        self.label = label
        self.start = time.perf_counter()
        self.min_seconds = min_seconds
        self.stream = stream or sys.stderr
        self.shown = False

    def __call__(self, done, total):
        elapsed = time.perf_counter() - self.start
        if elapsed < self.min_seconds and done < total:
            return
        if elapsed < self.min_seconds and not self.shown:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        rate = done / elapsed if elapsed > 0 else 0.0
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                          f"{done}/{total} ({rate:,.0f}/s, {elapsed:.1f} s)")
        if done >= total:
            self.stream.write("\n")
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


def cmd_fit(args):
    from terrajax._logs import LogError, read_campaign

    params = tuple(p.strip() for p in args.params.split(",") if p.strip())
    try:
        campaign = read_campaign(args.folder, skip_bad=args.skip_bad)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    for _path, reason in campaign.skipped:
        print(f"skipped {reason}", file=sys.stderr)
    _setup_jax()
    import json

    import numpy as np

    import terrajax as tj
    from terrajax import plots
    from terrajax._fit import FITTABLE
    from terrajax._io import atomic_savefig, atomic_write_text

    for p in params:
        if p not in FITTABLE:
            raise UsageError(f"--params: cannot fit '{p}'; choose from {', '.join(FITTABLE)}.")
    start = time.perf_counter()

    def progress(it, total, loss):
        elapsed = time.perf_counter() - start
        sys.stderr.write(f"\rfit: iteration {it}/{total}, loss {loss:.4g} ({elapsed:.0f} s)")
        sys.stderr.flush()

    result = tj.fit(campaign, tj.Soil.toyoura(), params, starts=args.starts,
                    robust=args.robust, progress=progress)
    sys.stderr.write("\n")
    units = {"k": ("m", 1.0), "delta": ("deg", 180 / math.pi), "ca": ("Pa", 1.0),
             "c": ("Pa", 1.0), "phi": ("deg", 180 / math.pi)}
    print(f"{len(campaign.runs)} runs, {len(params)} parameters, {result.code} after "
          f"{result.iterations} iterations, chi2/dof = {result.chi2_per_dof:.2f}")
    print(f"{'parameter':14s} {'estimate':>12s} {'std error':>12s} {'95 % interval':>24s}  "
          "verdict")
    for p in params:
        unit, f = units.get(p, ("", 1.0))
        lo, hi = result.interval95[p]
        label = f"{p} [{unit}]" if unit else p
        interval = f"[{lo * f:.4g}, {hi * f:.4g}]"
        print(f"{label:14s} {result.estimate[p] * f:12.5g} {result.stderr[p] * f:12.3g} "
              f"{interval:>24s}  {result.verdict[p]}")
    for p in params:
        if result.verdict[p] != "determined":
            print(f"  {p}: {result.reason[p]}")
    out = Path(args.out)
    payload = {
        "params": list(params),
        "estimate": result.estimate, "stderr": result.stderr,
        "interval95": {p: list(v) for p, v in result.interval95.items()},
        "covariance": np.asarray(result.covariance).tolist(),
        "correlation": np.asarray(result.correlation).tolist(),
        "verdict": result.verdict, "reason": result.reason,
        "information_eigenvalues": np.asarray(result.information_eigenvalues).tolist(),
        "loss": result.loss, "loss_history": np.asarray(result.loss_history).tolist(),
        "chi2_per_dof": result.chi2_per_dof, "code": result.code,
        "iterations": result.iterations, "starts": result.starts,
        "sigma_replicate": {"slip": result.sigma_replicate[0],
                            "slip_angle_rad": result.sigma_replicate[1]},
        "runs": [{"run_id": r.run_id, "path": r.path, "slip": r.slip, "slip_se": r.slip_se,
                  "slip_angle_rad": r.slip_angle, "slip_angle_se_rad": r.slip_angle_se,
                  "predicted_slip": float(ps), "predicted_slip_angle_rad": float(pb)}
                 for r, ps, pb in zip(campaign.runs, result.predicted_slip,
                                      result.predicted_slip_angle, strict=True)],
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
        runs = [r for r in campaign.runs if round(r.mass, 3) == m and
                round(math.degrees(r.slope), 3) == a]
        panels.append(dict(
            slope_deg=a, mass=m, roll_deg=rolls, slip=np.asarray(curves.slip[sl]),
            slip_angle_deg=np.degrees(np.asarray(curves.slip_angle[sl])),
            meas_roll_deg=[math.degrees(r.roll) for r in runs],
            meas_slip=[r.slip for r in runs], meas_slip_err=[1.96 * r.slip_se for r in runs],
            meas_slip_angle_deg=[math.degrees(r.slip_angle) for r in runs],
            meas_slip_angle_err=[1.96 * math.degrees(r.slip_angle_se) for r in runs]))
    est = ", ".join(f"{p} = {result.estimate[p] * units.get(p, ('', 1.0))[1]:.4g} "
                    f"{units.get(p, ('', 1.0))[0]}".rstrip() for p in params)
    fig = plots.fig16_slip(panels, title=f"Fitted model ({est}) and measured slip "
                                         "(95 % error bars), cf. Fig. 16")
    atomic_write_text(out / "fit.json", json.dumps(payload, indent=2) + "\n")
    atomic_savefig(fig, out / "fit.png", dpi=110)
    print(f"wrote {out / 'fit.json'}")
    print(f"wrote {out / 'fit.png'}")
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
    p.add_argument("--skip-bad", action="store_true",
                   help="leave malformed logs out (listed) instead of stopping")
    p.add_argument("--out", default="out/fit", help="output folder")
    p.set_defaults(func=cmd_fit)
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
