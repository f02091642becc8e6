"""The fit's descent against optimistix's Levenberg–Marquardt on the same problem.

    .venv/bin/pip install optimistix   # not a terrajax dependency: this comparison only
    python benchmarks/optimistix_fit.py

The problem: `data/sandbox`, k, δ and c_a, one start (the soil's own values), pooled weights
(one descent: the default's second pass re-weights, which optimistix has no place for), in the
fit's own unconstrained coordinates. terrajax: `tj.fit(..., profile=False)` (its host loop
around one compiled batched evaluation, with projected bounds and a line search).
optimistix: `optx.least_squares` with `optx.LevenbergMarquardt(rtol, atol)` on the same whitened
residuals from the public equilibrium solve (implicit gradients; cold-started each call),
jitted as a whole, without bounds (the optimum is inside them here). Reported, each in this
process: wall time with compilation and compiled, steps, the final ½χ², the estimates.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax

from terrajax._fusion import fast_compilation  # noqa: E402

fast_compilation()
jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import terrajax as tj  # noqa: E402
from terrajax._equilibrium import solve_one  # noqa: E402
from terrajax._fit_objective import prepare  # noqa: E402
from terrajax._fit_problem import start_points, to_natural  # noqa: E402

PARAMS = ("k", "delta", "ca")


def main():
    campaign = tj.read_campaign(Path(__file__).parents[1] / "data" / "sandbox")
    soil = tj.Soil.toyoura()
    timings = []
    for _ in range(2):
        t0 = time.perf_counter()
        result = tj.fit(campaign, soil, PARAMS, starts=1, profile=False, weights="pooled",
                        progress=False)
        timings.append(time.perf_counter() - t0)
    d = result.diagnostics
    print(f"terrajax fit: {timings[0]:.2f} s with compilation, {timings[1]:.2f} s compiled; "
          f"{d.iterations} iterations, loss {d.loss:.9f}, {result.code}; " + ", ".join(
              f"{p} = {result.estimate[p]:.6g}" for p in PARAMS))

    problem = prepare(campaign, soil, PARAMS, [tj.Rover.el_dorado_2a()],
                      np.zeros(len(campaign.runs), int), False, tj.Quadrature())
    u0 = jnp.asarray(start_points(problem, 1, 0)[0])
    rover = tj.Rover.el_dorado_2a()
    mass, slope, roll, index, slip, slip_angle, sigma_s, sigma_b, _ = (
        jnp.asarray(a) for a in problem.data)

    def residuals(u, _):
        # the public, differentiable solve (implicit gradients), cold-started each call: the
        # fit's own residuals carry their Jacobian beside them instead
        values = tuple(to_natural(k, u[i], soil) for i, k in enumerate(problem.kinds))
        s = eqx.tree_at(lambda z: tuple(getattr(z, p) for p in PARAMS), soil, values)

        def one(m, a, p):
            r = eqx.tree_at(lambda rv: rv.mass, rover, m)
            return solve_one(r, s, a, p, jnp.zeros(4), jnp.asarray(False), tj.Quadrature(),
                             40, 1e-10)

        eq = jax.vmap(one)(mass, slope, roll)
        r = jnp.concatenate([(eq.slip[index] - slip) / sigma_s,
                             (eq.slip_angle[index] - slip_angle) / sigma_b])
        return jnp.where(jnp.isfinite(r), r, 1e3)

    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)

    @jax.jit
    def solve(u):
        sol = optx.least_squares(residuals, solver, u, max_steps=200, throw=False)
        return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

    timings = []
    for _ in range(2):
        t0 = time.perf_counter()
        value, successful, steps = jax.block_until_ready(solve(u0))
        timings.append(time.perf_counter() - t0)
    loss = 0.5 * float(jnp.sum(residuals(value, None) ** 2))
    estimate = {p: float(to_natural(k, value[i], soil))
                for i, (p, k) in enumerate(zip(PARAMS, problem.kinds, strict=True))}
    print(f"optimistix LevenbergMarquardt: {timings[0]:.2f} s with compilation, "
          f"{timings[1]:.2f} s compiled; {int(steps)} steps, loss {loss:.9f}, "
          f"{'successful' if bool(successful) else 'not successful'}; " + ", ".join(
              f"{p} = {estimate[p]:.6g}" for p in PARAMS))
    gap = max(abs(estimate[p] - result.estimate[p]) / result.stderr[p] for p in PARAMS)
    print(f"largest difference of the estimates: {gap:.2g} standard errors; "
          f"delta {math.degrees(estimate['delta']):.4f} against "
          f"{math.degrees(result.estimate['delta']):.4f} deg")


if __name__ == "__main__":
    main()
