"""`wheel_forces` of this tree against another tree's, in one process, calls alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/contact_ab.py /tmp/base [--dtype float32] [--jacobian] [--repeats 60]
        [--accuracy]

Both trees' libraries are imported into one process (`_ab.two_libraries`), each tree's
program is compiled on its own soil, wheel and rule, and the calls then alternate. Printed
per tree: compile time and the best and median call on 10,000 states of
`benchmarks/contact.py` (4,096 states with `--jacobian`: `jax.jacfwd` along sinkage, slip
and slip angle), and the largest difference of the results. `--accuracy` also prints each
tree's error against this tree's converged rule (`Quadrature.reference()`) on 300 of the
states, as `benchmarks/contact.py` does, in the chosen precision.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _ab import alternate, machine, report, two_libraries  # noqa: E402
from contact import states  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument("--jacobian", action="store_true")
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--accuracy", action="store_true")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    with two_libraries(args.base) as libraries:
        run(args, libraries)
    print(f"(machine: {machine()})")


def run(args, libraries):
    dtype = jnp.dtype(args.dtype)
    x64 = states(4096 if args.jacobian else 10000)
    xs = tuple(jnp.asarray(a, dtype) for a in x64)

    def program_of(tj):
        soil, wheel = (jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), p)
                       for p in (tj.Soil.regolith_simulant(), tj.Wheel.el_dorado_2a()))

        def forces(*x):
            return tj.wheel_forces(soil, wheel, *x)

        if args.jacobian:
            return lambda *x: jnp.stack(jax.vmap(jax.jacfwd(forces, argnums=(0, 1, 2)))(*x),
                                        -1)
        return forces

    if args.accuracy:
        tj = libraries["this tree"]
        sub = tuple(a[:300] for a in x64)
        reference = np.asarray(tj.wheel_forces(tj.Soil.regolith_simulant(),
                                               tj.Wheel.el_dorado_2a(), *sub,
                                               quadrature=tj.Quadrature.reference()))
    compiled = {}
    for name, tj in libraries.items():
        start = time.perf_counter()
        compiled[name] = jax.jit(program_of(tj)).lower(*xs).compile()
        print(f"{name}: compile {time.perf_counter() - start:.2f} s")
        if args.accuracy and not args.jacobian:
            value = np.asarray(compiled[name](*xs))[:300]
            error = np.max(np.abs(value - reference) / np.abs(reference[:, 2:3]))
            print(f"{name}: max |dF|/Fz against the converged rule over 300 states "
                  f"({args.dtype}): {100 * error:.4f} %")

    results = {name: np.asarray(fn(*xs)) for name, fn in compiled.items()}
    base, new = results["base"], results["this tree"]
    finite = np.isfinite(base) & np.isfinite(new)
    scale = np.max(np.abs(base[finite]))
    print(f"largest difference: {np.max(np.abs(base - new)[finite]) / scale:.2e} of the largest "
          f"entry; non-finite entries: base {np.sum(~np.isfinite(base))}, this tree "
          f"{np.sum(~np.isfinite(new))}")
    times = alternate({name: lambda fn=fn: jax.block_until_ready(fn(*xs))
                       for name, fn in compiled.items()}, args.repeats)
    report(times, f"{len(xs[0]):,} states, {args.dtype}")


if __name__ == "__main__":
    main()
