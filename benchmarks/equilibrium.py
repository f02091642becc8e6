"""Equilibrium solves per second: terrajax (batched, float64 and float32) against SciPy.

    python benchmarks/equilibrium.py

All in one process: batches of 1, 20 (Table 2) and 10,000 random conditions (slope 0–30°,
roll −10° to 31°, mass 15–45 kg), the 31 × 42 × 3 robustness grid, the cost of the gradient of
all slips with respect to the soil against the forward sweep, the cold start of `terrajax
sweep` (a fresh process: import + compile + run), and the baseline: per-condition
`scipy.optimize.fsolve` on the vectorised NumPy force model at the same rule sizes.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def conditions(n=10000, seed=0):
    """Random conditions: slope 0–30°, roll −10° to 31° [rad], mass 15–45 kg."""
    rng = np.random.default_rng(seed)
    return (np.radians(rng.uniform(0, 30, n)), np.radians(rng.uniform(-10, 31, n)),
            rng.uniform(15, 45, n))


def timed(fn, repeats=3):
    best = math.inf
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def scipy_baseline(conditions, guess_fn):
    """fsolve per condition on the vectorised NumPy model (both wheels in one call)."""
    import numpy_contact
    from scipy.optimize import fsolve

    p = {"c": 0.0, "phi": math.radians(38), "rho": 1490.0, "kc": 0.0, "kphi": 122.73,
         "n": 1.703, "a0": 0.4, "a1": 0.15, "k": 0.0283, "ca": 0.0, "delta": 0.0,
         "lam": np.array([0.8151, -1.9494, 2.1033]), "gravity": 9.81}
    results = []
    for slope, roll, mass in conditions:
        weight = mass * 9.81
        w_up = weight * (0.275 * math.cos(slope) - 0.187 * math.sin(slope)) / (
            2 * 0.55 * math.cos(slope))
        w_down = weight * (0.275 * math.cos(slope) + 0.187 * math.sin(slope)) / (
            2 * 0.55 * math.cos(slope))
        eff = slope - roll
        half_tilt = 0.05 * abs(math.tan(roll))

        def res(z, slope=slope, roll=roll, weight=weight, w_up=w_up, w_down=w_down, eff=eff,
                half_tilt=half_tilt):
            h = np.exp(z[:2]) - half_tilt
            s, b = np.full(2, z[2]), np.full(2, z[3])
            f = numpy_contact.wheel_forces(p, 0.1, 0.1, h, s, b, np.full(2, roll),
                                           np.full(2, slope))
            return np.array([f[0, 2] - w_up * math.cos(eff), f[1, 2] - w_down * math.cos(eff),
                             2 * (f[0, 0] + f[1, 0]), 2 * (f[0, 1] + f[1, 1])
                             - weight * math.sin(eff)]) / weight

        z, info, ier, _ = fsolve(res, guess_fn(slope, roll), xtol=1e-12, full_output=True)
        results.append((z, np.max(np.abs(res(z))), info["nfev"]))
    return results


def cold_start():
    """`terrajax sweep` in a fresh process, first with an empty compilation cache, then with
    it filled; run before this process imports JAX, so that nothing else runs beside it."""
    import tempfile

    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, TERRAJAX_CACHE_DIR=cache)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "terrajax.cli", "sweep", "--out", out],
                           check=True, capture_output=True, env=env)
            times.append(time.perf_counter() - t0)
    return times


def main():
    times = cold_start()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from _ab import machine

    import terrajax as tj

    rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
    n_big = 10000
    big = conditions(n_big)
    table2 = np.array([(math.radians(a), math.radians(r), m)
                       for m, a in ((23.8, 10), (23.8, 15), (23.8, 20), (33.8, 20))
                       for r in (0, 5, 10, 15, 20)]).T
    rates = {}
    print(f"machine: {machine()}, jax {jax.__version__}, {jax.devices()}")
    for dtype in (jnp.float64, jnp.float32):
        name = jnp.dtype(dtype).name
        if dtype == jnp.float32:
            jax.config.update("jax_enable_x64", False)
        # parameters made in the dtype of this pass (a float64 leaf under float32 would be
        # truncated, with a warning)
        rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
        for label, cond in (("1", tuple(c[:1] for c in table2)), ("20 (Table 2)", table2),
                            (f"{n_big}", big)):
            chunk = len(cond[0])
            t0 = time.perf_counter()
            eq = tj.solve_conditions(rover, soil, *cond, chunk_size=chunk)
            first = time.perf_counter() - t0
            dt, eq = timed(lambda cond=cond, chunk=chunk, rover=rover, soil=soil:
                           tj.solve_conditions(rover, soil, *cond, chunk_size=chunk),
                           repeats=2 if chunk > 100 else 5)
            conv = np.asarray(eq.converged)
            rates[(name, label)] = len(conv) / dt
            print(f"{name:8s} batch {label:>13s}: {dt * 1000:9.1f} ms = {len(conv) / dt:9,.0f} "
                  f"solves/s  (first call incl. compile {first:5.1f} s; converged "
                  f"{conv.mean() * 100:.1f} %, max iterations {int(np.max(eq.iterations))})")
        jax.config.update("jax_enable_x64", True)
    rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()

    # the robustness grid
    slopes, rolls = np.radians(np.arange(0, 31.0)), np.radians(np.arange(-10, 32.0))
    t0 = time.perf_counter()
    grid = tj.sweep(rover, soil, slopes, rolls, [15.0, 23.8, 45.0], chunk_size=4096)
    dt_grid = time.perf_counter() - t0
    eq = grid.equilibrium
    codes = np.asarray(eq.code)
    conv = np.asarray(eq.converged)
    names = {tj.RESULT_CODES[int(c)]: int((codes == c).sum()) for c in np.unique(codes)}
    print(f"31 x 42 x 3 grid: {dt_grid:.1f} s incl. compile; codes {names}; max residual/W of "
          f"converged {np.max(np.abs(np.asarray(eq.residual)[conv])):.1e}; NaN among converged: "
          f"{bool(np.isnan(np.asarray(eq.slip)[conv]).any())}")

    # gradient of all slips with respect to the soil, against the forward sweep (Table 2)
    a, p, m = (jnp.asarray(v) for v in table2)

    import equinox as eqx

    from terrajax._equilibrium import solve_many

    quad = tj.Quadrature()

    def solve(soil):
        # the differentiable batch (implicit gradients), as the sweep's chunk without them
        def make(shared, b):
            rv, so = shared
            slope, roll, mass = b
            return eqx.tree_at(lambda r: r.mass, rv, mass), so, slope, roll, 0.0

        return solve_many(make, (rover, soil), (a, p, m), jnp.zeros((len(a), 4)),
                          jnp.zeros(len(a), bool), quad, 40, 1e-10)

    def slips(soil):
        eq = solve(soil)
        return jnp.sum(eq.slip) + jnp.sum(eq.slip_angle)

    fwd = jax.jit(slips)
    grad = jax.jit(jax.grad(slips))
    fwd(soil).block_until_ready()
    jax.block_until_ready(grad(soil))
    t_fwd, _ = timed(lambda: fwd(soil).block_until_ready(), 5)
    t_grad, _ = timed(lambda: jax.block_until_ready(grad(soil)), 5)
    jac = jax.jit(jax.jacrev(lambda s: solve(s).slip))
    jax.block_until_ready(jac(soil))
    t_jac, _ = timed(lambda: jax.block_until_ready(jac(soil)), 3)
    print(f"Table-2 forward {t_fwd * 1000:.1f} ms; gradient of sum(s, beta) w.r.t. all Soil "
          f"fields {t_grad * 1000:.1f} ms = {t_grad / t_fwd:.2f}x forward; full Jacobian of the "
          f"20 slips {t_jac * 1000:.1f} ms = {t_jac / t_fwd:.2f}x")

    # SciPy baseline on the Table-2 conditions and 30 of the random ones
    def guess(slope, roll):
        return [math.log(0.022), math.log(0.025), 0.1, -0.5 * (slope - roll)]

    conds = list(zip(*table2, strict=False))
    dt_sp, base = timed(lambda: scipy_baseline(conds, guess), repeats=2)
    ours = tj.solve_conditions(rover, soil, *table2, chunk_size=20)
    ok = [r for r in base if r[1] < 1e-9]
    diff = max(abs(z[2] - float(s))
               for (z, _, _), s in zip(base, np.asarray(ours.slip), strict=True))
    rate_sp = len(conds) / dt_sp
    print(f"scipy fsolve baseline: {len(conds)} conditions in {dt_sp:.2f} s = {rate_sp:.1f} "
          f"solves/s ({len(ok)}/{len(conds)} to 1e-9, mean {np.mean([r[2] for r in base]):.0f} "
          f"evaluations; max |s_scipy - s_terrajax| = {diff:.1e})")
    print(f"cold start `terrajax sweep` (Table 2 at 1°, import + compile + run + plots, measured "
          f"first): {times[0]:.1f} s with an empty compilation cache, {times[1]:.1f} s with it "
          "filled")
    ratio = rates[("float64", str(n_big))] / rate_sp
    print(f"terrajax float64 (batch {n_big}) / scipy: {ratio:.0f}x;"
          f" Table-2 batch / scipy: {rates[('float64', '20 (Table 2)')] / rate_sp:.0f}x")


if __name__ == "__main__":
    main()
