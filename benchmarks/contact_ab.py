"""`wheel_forces` of this tree against another tree's, in one process, calls alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/contact_ab.py /tmp/base [--dtype float32] [--jacobian] [--repeats 60]

The machine's speed drifts between processes by more than most changes to the contact gain,
so this compares inside one process: the other tree's contact modules (`_trig`, `_sidewall`,
`_contact`, `_wheel`) are executed into the library, its program compiled, then this tree's
modules again and its program; the calls then alternate. Printed per tree: compile time and
the best and median call on 10,000 states of `benchmarks/contact.py` (4,096 states with
`--jacobian`: `jax.jacfwd` along sinkage, slip and slip angle), and the largest difference
of the results.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

MODULES = ("_trig", "_sidewall", "_contact", "_wheel")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument("--jacobian", action="store_true")
    parser.add_argument("--repeats", type=int, default=60)
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    for tree in (args.base, here):
        missing = [m for m in MODULES if not (tree / "terrajax" / f"{m}.py").is_file()]
        if missing:
            parser.error(f"{tree} has no terrajax/{missing[0]}.py")

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from contact import states

    import terrajax as tj

    dtype = jnp.dtype(args.dtype)
    soil, wheel = (jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), p)
                   for p in (tj.Soil.regolith_simulant(), tj.Wheel.el_dorado_2a()))
    xs = tuple(jnp.asarray(a, dtype) for a in states(4096 if args.jacobian else 10000))

    def forces(*x):
        return tj.wheel_forces(soil, wheel, *x)

    if args.jacobian:
        def program(*x):
            return jnp.stack(jax.vmap(jax.jacfwd(forces, argnums=(0, 1, 2)))(*x), -1)
    else:
        program = forces

    compiled = {}
    for name, tree in (("base", args.base), ("this tree", here)):
        for module in MODULES:
            namespace = importlib.import_module(f"terrajax.{module}").__dict__
            path = tree / "terrajax" / f"{module}.py"
            exec(compile(path.read_text(), str(path), "exec"), namespace)
        jax.clear_caches()
        start = time.perf_counter()
        compiled[name] = jax.jit(program).lower(*xs).compile()
        print(f"{name}: compile {time.perf_counter() - start:.2f} s")

    results = {name: np.asarray(fn(*xs)) for name, fn in compiled.items()}
    base, new = results["base"], results["this tree"]
    finite = np.isfinite(base) & np.isfinite(new)
    scale = np.max(np.abs(base[finite]))
    print(f"largest difference: {np.max(np.abs(base - new)[finite]) / scale:.2e} of the largest "
          f"entry; non-finite entries: base {np.sum(~np.isfinite(base))}, this tree "
          f"{np.sum(~np.isfinite(new))}")
    times = {name: [] for name in compiled}
    for _ in range(args.repeats):
        for name, fn in compiled.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(*xs))
            times[name].append(time.perf_counter() - start)
    for name, ts in times.items():
        print(f"{name}: best {1e3 * min(ts):.1f} ms, median {1e3 * np.median(ts):.1f} ms "
              f"({len(xs[0]):,} states, {args.dtype})")
    print(f"ratio base / this tree: best {min(times['base']) / min(times['this tree']):.2f}x, "
          f"median {np.median(times['base']) / np.median(times['this tree']):.2f}x")


if __name__ == "__main__":
    main()
