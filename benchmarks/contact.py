"""Wheel-force throughput: terrajax (float64, float32) against a vectorised NumPy baseline.

    python benchmarks/contact.py [--batch 10000] [--repeats 5]

Every number comes from this one run and process: compile time of `wheel_forces`, evaluations
per second after compilation (under `jit`, and called outside it as a script does), the NumPy
baseline at the same rule sizes (accuracy checked first: both against terrajax's converged
reference rule), and the ratio.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.002, 0.04, n), rng.uniform(0.0, 0.9, n),
            np.radians(rng.uniform(-30, 30, n)), np.radians(rng.uniform(0, 30, n)),
            np.radians(rng.uniform(0, 30, n)))


def best_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy_contact
    from _ab import machine

    import terrajax as tj

    wheel = tj.Wheel.el_dorado_2a()
    soil = tj.Soil.regolith_simulant()  # cohesive, adhesive, δ > 0: every term is exercised
    x64 = states(args.batch)
    results = {}

    # accuracy of both implementations against the converged reference (on 300 states)
    sub = tuple(a[:300] for a in x64)
    ref = np.asarray(tj.wheel_forces(soil, wheel, *sub, quadrature=tj.Quadrature.reference()))
    lib = np.asarray(tj.wheel_forces(soil, wheel, *sub))
    p = {k: np.asarray(getattr(soil, k), dtype=float) for k in
         ("c", "phi", "rho", "kc", "kphi", "n", "a0", "a1", "k", "ca", "delta", "lam", "gravity")}
    base = numpy_contact.wheel_forces(p, 0.1, 0.1, *sub)
    err_lib = np.max(np.abs(lib - ref) / np.abs(ref[:, 2:3]))
    err_np = np.max(np.abs(base - ref) / np.abs(ref[:, 2:3]))
    print(f"accuracy vs converged reference, max |dF|/Fz over 300 states: "
          f"terrajax {100 * err_lib:.4f} %, numpy baseline {100 * err_np:.4f} %")

    for dtype in (jnp.float64, jnp.float32):
        name = jnp.dtype(dtype).name
        soil_d = jax.tree_util.tree_map(lambda v, d=dtype: jnp.asarray(v, d), soil)
        wheel_d = jax.tree_util.tree_map(lambda v, d=dtype: jnp.asarray(v, d), wheel)
        xs = tuple(jnp.asarray(a, dtype) for a in x64)
        fn = jax.jit(lambda *x, s=soil_d, w=wheel_d: tj.wheel_forces(s, w, *x))
        t0 = time.perf_counter()
        fn.lower(*xs).compile()
        compile_s = time.perf_counter() - t0
        fn(*xs).block_until_ready()
        dt = best_time(lambda fn=fn, xs=xs: fn(*xs).block_until_ready(), args.repeats)
        results[name] = args.batch / dt
        print(f"terrajax {name}: compile {compile_s:.2f} s, batch of {args.batch} in "
              f"{dt * 1000:.1f} ms = {args.batch / dt:,.0f} evaluations/s")

    # called as a script calls it, outside `jit` (NumPy states, the checks on the host)
    tj.wheel_forces(soil, wheel, *x64).block_until_ready()
    dt = best_time(lambda: tj.wheel_forces(soil, wheel, *x64).block_until_ready(),
                   args.repeats)
    print(f"terrajax float64 outside jit: batch of {args.batch} in {dt * 1000:.1f} ms = "
          f"{args.batch / dt:,.0f} evaluations/s")

    n_np = min(args.batch, 2000)
    sub_np = tuple(a[:n_np] for a in x64)
    dt_np = best_time(lambda: numpy_contact.wheel_forces(p, 0.1, 0.1, *sub_np),
                      max(1, args.repeats // 2))
    rate_np = n_np / dt_np
    print(f"numpy baseline float64: batch of {n_np} in {dt_np * 1000:.1f} ms = "
          f"{rate_np:,.0f} evaluations/s")
    print(f"speed-up float64 terrajax / numpy: {results['float64'] / rate_np:.1f}x")
    print(f"(machine: {machine()}, jax {jax.__version__}, devices {jax.devices()})")


if __name__ == "__main__":
    main()
