"""The fit of k, δ, c_a on the shipped logs: terrajax (gradients) against SciPy Nelder–Mead.

    python benchmarks/fit.py

Both minimise the same loss (½χ² of the whitened slip and slip-angle residuals, with the
per-run weights the fit ends with, in the same unconstrained coordinates, from the same
start): terrajax with `terrajax.fit` (its two passes: pooled, then per-condition weights; Levenberg–
Marquardt with the Jacobian through the implicit equilibrium; `profile=False`, the point
estimate and its covariance only, like the baseline), the baseline with
`scipy.optimize.minimize(method="Nelder-Mead")` on a jitted forward-only loss, restarted from
where it stops until it reaches terrajax's loss (it stops early, its simplex collapsed, at a
higher loss) or 4000 evaluations. Reported: wall time (including compilation, each in this
process), loss evaluations, and the time the baseline needs to reach terrajax's final loss
(+1e-6 relative). Then, separately, the cost of the profile-likelihood intervals (the default of
`fit` and the CLI) once compiled.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import numpy as np

from terrajax._fusion import fast_compilation  # noqa: E402

fast_compilation()  # the command line's code generator, for both sides (before any computation)
jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import terrajax as tj  # noqa: E402
from terrajax._equilibrium import solve_one  # noqa: E402
from terrajax._fit_problem import (  # noqa: E402
    to_natural,
    to_unconstrained,
    u_bounds,
)

PARAMS = ("k", "delta", "ca")
KINDS = ("positive", "delta", "nonnegative")


def _nelder_mead_to(f, start, target, trace, budget=4000):
    """Nelder–Mead from `start`, restarted from where it stopped (a fresh simplex: it often
    stops early, collapsed, at a higher loss) until the loss reaches `target` or `budget`
    evaluations are spent; returns the last `OptimizeResult`."""
    from scipy.optimize import minimize

    x = start
    while True:
        res = minimize(f, x, method="Nelder-Mead",
                       options={"xatol": 1e-8, "fatol": 1e-10,
                                "maxfev": max(budget - len(trace), 1)})
        if res.fun <= target or len(trace) >= budget or np.allclose(res.x, x, rtol=0,
                                                                      atol=1e-12):
            return res
        x = res.x


def main():
    data = Path(__file__).parents[1] / "data" / "sandbox"
    campaign = tj.read_campaign(data)
    soil = tj.Soil.toyoura()
    t0 = time.perf_counter()
    result = tj.fit(campaign, soil, PARAMS, starts=2, profile=False, progress=False)
    t_tj = time.perf_counter() - t0
    print(f"terrajax.fit (2 starts, as the CLI): {t_tj:.1f} s including compilation, "
          f"{result.diagnostics.iterations} iterations, loss {result.diagnostics.loss:.6f}, "
          f"{result.code}")

    # the same loss for Nelder-Mead, forward only
    rover = tj.Rover.el_dorado_2a()
    keys = list(zip(np.round(campaign.mass, 6), np.round(campaign.slope, 8),
                    np.round(campaign.roll, 8), strict=True))
    unique = sorted(set(keys))
    index = jnp.asarray([unique.index(k) for k in keys])
    cond = jnp.asarray(np.array(unique))
    # the weights the fit ended with (per condition, from the soil variation it estimated):
    # the baseline gets them for free
    sig_s = jnp.asarray(result.rover_runs.sigma_slip)
    sig_b = jnp.asarray(result.rover_runs.sigma_slip_angle)
    slip, beta = jnp.asarray(campaign.slip), jnp.asarray(campaign.slip_angle)

    lower, upper = (jnp.asarray(b) for b in u_bounds(KINDS))

    @jax.jit
    def loss(u):
        u = jnp.clip(u, lower, upper)  # the fit's bounds (c_a ≥ 0, 0 ≤ δ ≤ φ), by projection
        values = tuple(to_natural(k, u[i], soil) for i, k in enumerate(KINDS))
        s = eqx.tree_at(lambda s: tuple(getattr(s, p) for p in PARAMS), soil, values)

        def one(m, a, p):
            r = eqx.tree_at(lambda rv: rv.mass, rover, m)
            return solve_one(r, s, a, p, jnp.zeros(4), jnp.asarray(False),
                             tj.Quadrature(), 40, 1e-10)

        eq = jax.vmap(one)(cond[:, 0], cond[:, 1], cond[:, 2])
        r = jnp.concatenate([(eq.slip[index] - slip) / sig_s,
                             (eq.slip_angle[index] - beta) / sig_b])
        r = jnp.where(jnp.isfinite(r), r, 1e3)
        return 0.5 * jnp.sum(r * r)


    start = np.array([to_unconstrained(k, v, soil) for k, v in zip(
        KINDS, (float(soil.k), 0.1 * float(soil.phi), 20.0), strict=True)])
    target = result.diagnostics.loss * (1 + 1e-6)
    trace = []
    t0 = time.perf_counter()

    def f(u):
        value = float(loss(jnp.asarray(u)))
        trace.append((time.perf_counter() - t0, value))
        return value

    res = _nelder_mead_to(f, start, target, trace)
    t_nm = time.perf_counter() - t0
    reached = next(((t, i + 1) for i, (t, v) in enumerate(trace) if v <= target), None)
    print(f"Nelder-Mead: {t_nm:.1f} s including compilation, {len(trace)} loss evaluations "
          f"(restarts included), final loss {res.fun:.6f}")
    if reached is None:
        # a lower bound: the baseline's whole run, which ended at a higher loss
        print(f"Nelder-Mead never reached terrajax's loss {result.diagnostics.loss:.6f} "
              f"(best {min(v for _, v in trace):.6f}): terrajax is at least "
              f"{t_nm / t_tj:.1f}x faster, compilation included")
    else:
        print(f"Nelder-Mead reached terrajax's loss after {reached[1]} evaluations, "
              f"{reached[0]:.1f} s: terrajax is {reached[0] / t_tj:.1f}x faster")
    # warm: both again, compiled
    t0 = time.perf_counter()
    tj.fit(campaign, soil, PARAMS, starts=2, profile=False, progress=False)
    t_tj_warm = time.perf_counter() - t0
    trace.clear()
    t0 = time.perf_counter()
    _nelder_mead_to(f, start, target, trace)
    warm = next(((t, i + 1) for i, (t, v) in enumerate(trace) if v <= target), None)
    if warm is not None:
        print(f"compiled (second run of each): terrajax {t_tj_warm:.1f} s, Nelder-Mead to the "
              f"same loss {warm[0]:.1f} s ({warm[1]} evaluations): {warm[0] / t_tj_warm:.1f}x")
    else:
        # a lower bound on the ratio: the baseline stopped at a higher loss
        print(f"compiled (second run of each): terrajax {t_tj_warm:.1f} s, Nelder-Mead to its "
              f"own stop {trace[-1][0]:.1f} s ({len(trace)} evaluations, a higher loss): "
              f"at least {trace[-1][0] / t_tj_warm:.1f}x")
    # the profile's first run (its host-side loops)
    tj.fit(campaign, soil, PARAMS, starts=2, progress=False)
    t0 = time.perf_counter()
    profiled = tj.fit(campaign, soil, PARAMS, starts=2, progress=False)
    print(f"with profile-likelihood intervals (compiled): {time.perf_counter() - t0:.1f} s; "
          f"the same estimates: {profiled.estimate == result.estimate}")
    x_best = np.clip(res.x, *u_bounds(KINDS))
    est = [float(to_natural(k, x_best[i], soil)) for i, k in enumerate(KINDS)]
    print(f"Nelder-Mead estimate: k = {est[0]:.5f} m, delta = {math.degrees(est[1]):.3f} deg, "
          f"ca = {est[2]:.1f} Pa")


if __name__ == "__main__":
    main()
