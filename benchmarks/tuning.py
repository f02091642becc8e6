"""`tune_gains` twice in one process, on other dunes of the same number: the second reuses
the first's compiled loss and gradient.

    python benchmarks/tuning.py [--dunes 2] [--steps 4] [--iterations 2]

Prints each tuning's wall time (the first includes tracing and XLA's compilation) and its
loss history, in float64 with the command line's code generator.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dunes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2)
    args = parser.parse_args(argv)

    from terrajax._fusion import fast_compilation

    fast_compilation()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from _ab import machine

    import terrajax as tj

    rover = tj.Rover.el_dorado_2b()
    gains = dict(psi_d=-0.02, c_r=0.25, psi_eps=0.04, k_p=0.1, k_i=0.01, k_d=0.3)
    for first in (0, args.dunes):
        seeds = jnp.arange(first, first + args.dunes)
        start = time.perf_counter()
        result = tj.tune_gains(rover, tj.dunes(seeds), gains, steps=args.steps, dt=1.0,
                               start=tj.Pose(4.0, -0.5, 0.0), iterations=args.iterations)
        print(f"dunes {first}-{first + args.dunes - 1}: {time.perf_counter() - start:.1f} s, "
              f"loss {result.loss_history.tolist()}", flush=True)
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
