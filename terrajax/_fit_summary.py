"""The fit's report as text: `FitResult.summary()` and the `terrajax fit` table."""

from __future__ import annotations

import math

from ._fit_uncertainty import MISFIT_P_VALUE
from ._params import SOIL_FIELDS

__all__ = ["summary_text"]


def _reference_text(result):
    """How the p-value counts the σ that the replicates estimated (nothing where none was)."""
    d = result.diagnostics
    if not math.isfinite(d.sigma_dof):
        return ""
    return (f"; F reference: the replicates estimated part of sigma, {d.sigma_dof:.0f} "
            "effective dof")


def _component_text(name, part, unit, factor):
    """'fixed scatter of the slip 0.0021 ± 0.0003' (a component not clear of 0: its 95 %
    bound)."""
    value, err, upper = part["value"], part["stderr"], part["upper95"]
    if math.isfinite(err):
        return f"{name} {value * factor:.3g} ± {err * factor:.2g}{unit}"
    return f"{name} {value * factor:.2g} (below {upper * factor:.2g}{unit} at 95 %)"


#: The variance report's components: (label, unit text, factor from SI).
_COMPONENT_LABELS = {
    "soil_variation": ("soil variation of k and kphi", " %", 100.0),
    "fixed_slip": ("fixed scatter of the slip", "", 1.0),
    "fixed_slip_angle_rad": ("of the slip angle", " deg", 180 / math.pi),
    "offset_drawbar_pull_n": ("sensor offsets Fx", " N", 1.0),
    "offset_side_force_n": ("Fy", " N", 1.0),
    "offset_sinkage_m": ("sinkage", " mm", 1000.0),
    "offset_torque_nm": ("torque", " N m", 1.0),
}


def _variance_lines(result, rover_runs):
    """The weights: each data set's variance components with their uncertainty, whether the
    replicates separate them, and each run's σ; or the pooled scatter."""
    import numpy as np

    d = result.diagnostics
    lines = []
    for name, report in d.variance.items():
        parts = [_component_text(_COMPONENT_LABELS[key][0], part, *_COMPONENT_LABELS[key][1:])
                 for key, part in report.items() if key in _COMPONENT_LABELS]
        what = "rover runs" if name == "rover" else "test bed"
        lines.append(f"weights ({what}): each run's SE with, estimated from the replicates, "
                     + ", ".join(parts))
        if not report["separable"]:
            lines.append(f"  the replicates cannot tell the soil's variation from the fixed "
                         f"scatter (their estimates correlate, r = {report['correlation']:.2f}); "
                         "the weights are what the replicates support, the split is not")
    if rover_runs and "rover" in d.variance:
        lines.append(f"  each run's sigma: slip {np.min(result.rover_runs.sigma_slip):.4f}–"
                     f"{np.max(result.rover_runs.sigma_slip):.4f}, slip angle "
                     f"{math.degrees(np.min(result.rover_runs.sigma_slip_angle)):.3f}–"
                     f"{math.degrees(np.max(result.rover_runs.sigma_slip_angle)):.3f} deg")
    elif rover_runs:
        lines.append(f"weights: pooled, one run-to-run scatter for every condition (slip "
                     f"{d.sigma_replicate[0]:.4f}, slip angle "
                     f"{math.degrees(d.sigma_replicate[1]):.3f} deg) with each run's "
                     "standard error")
    return lines


def _misfit_text(result):
    """The misfit warning, saying which test fired."""
    d = result.diagnostics
    lof = d.lack_of_fit
    overall = (f"chi2/dof = {d.chi2_per_dof:.2f} for {d.dof} dof, p = "
               f"{d.p_value:.1e}{_reference_text(result)}")
    if d.misfit_kind == "lack of fit":
        return (f"MISFIT (lack of fit): the condition means do not fit the model (F = "
                f"{lof[0]:.2f} on {lof[1]} and {lof[2]} dof against the replicates' scatter, "
                f"p = {lof[3]:.1e} < {MISFIT_P_VALUE:g}; {overall}): the model does not "
                "describe these data; intervals are widened and the estimates may be biased.")
    if d.misfit_kind == "scatter":
        return (f"MISFIT (scatter): the condition means fit the model (lack of fit p = "
                f"{lof[3]:.2g}), but the runs scatter otherwise than the weights assume "
                f"({overall} < {MISFIT_P_VALUE:g}): intervals are widened by sqrt(chi2/dof); "
                "the estimates are not biased by it, but other weights (--weights) may "
                "suit these data better.")
    return (f"MISFIT: {overall} < {MISFIT_P_VALUE:g}, and without replicates the fit cannot "
            "tell a model that does not describe these data from a scatter larger than the "
            "stated uncertainties; intervals are widened by sqrt(chi2/dof).")


def summary_text(result, counts=None) -> str:
    """The fit's summary (code, iterations, χ²/dof and its p-value), its weights, a misfit
    warning, and the parameter table with each verdict's reason, as `terrajax fit` prints it.
    `counts` ("60 rover runs", ...) opens the first line where given."""
    d = result.diagnostics
    params = result.params
    lines = []
    head = (" + ".join(counts) + ", ") if counts else ""
    lines.append(f"{head}{len(params)} parameters, {result.code} after "
                 f"{d.iterations} iterations, chi2/dof = {d.chi2_per_dof:.2f} "
                 f"({d.dof} dof, p = {d.p_value:.2g}{_reference_text(result)})")
    if len(d.chi2_parts) > 1:
        lines.append("per data set: " + "; ".join(
            f"{kind} chi2/residuals = {c / n:.2f} ({n} residuals)"
            for kind, (c, n) in d.chi2_parts.items()))
    lines += _variance_lines(result, "rover" in d.chi2_parts)
    if d.misfit:
        lines.append(_misfit_text(result))
    lines.append(f"{'parameter':14s} {'estimate':>12s} {'std error':>12s} "
                 f"{'95 % profile interval':>24s} {'95 % Wald interval':>24s}  verdict")

    def bracket(lo, hi, f):
        def one(v):
            return f"{v * f:.4g}" if math.isfinite(v) else ("-inf" if v < 0 else "inf")
        return f"[{one(lo)}, {one(hi)}]"

    for p in params:
        unit, f = SOIL_FIELDS[p].unit, SOIL_FIELDS[p].per_si
        label = f"{p} [{unit}]" if unit else p
        lines.append(f"{label:14s} {result.estimate[p] * f:12.5g} {result.stderr[p] * f:12.3g} "
                     f"{bracket(*result.interval95[p], f):>24s} "
                     f"{bracket(*result.wald_interval95[p], f):>24s}  {result.verdict[p]}")
    for p in params:
        if result.verdict[p] != "determined":
            lines.append(f"  {p}: {result.reason[p]}")
    for a, b, r in result.inseparable:
        if math.isfinite(r):
            lines.append(f"  {a} and {b}: correlation {r:+.2f}, the data separate them poorly "
                         "(fix one, or add runs that move them apart: another wheel width, "
                         "load or slip angle).")
        else:
            lines.append(f"  the data cannot separate {a} and {b} (a flat direction of the "
                         "loss): fix one, or add runs that move them apart.")
    if d.profile_found_lower_loss:
        lines.append("  warning: a profile point reached a lower loss than the fit; the fit "
                     "may have stopped short of the minimum (try more --starts).")
    return "\n".join(lines)
