"""XLA:CPU's two code generators on the equilibrium's model: compile time and run time.

    python benchmarks/codegen.py

For each generator (the default fusion emitters, and `terrajax.fast_compilation`'s
`--xla_cpu_use_fusion_emitters=false`), in a fresh process each: the residual of Eq. 8, its
structured Jacobian (`residual_and_jacobian`, the Newton loop's evaluation) and a 9-tangent
`jacfwd` (the fit's evaluation), vmapped over 42 conditions; compile time, then run time per
batch (mean of 20 after a warm-up).
"""

from __future__ import annotations

import os
import subprocess
import sys

from terrajax._fusion import FAST_COMPILATION_FLAG

PROBE = """
import time, timeit, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import terrajax as tj
from terrajax import _equilibrium as E
from terrajax._wheel import DEFAULT_QUADRATURE as Q
rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
n = 42
xs = jnp.tile(jnp.array([jnp.log(0.02), jnp.log(0.025), 0.1, -0.05]), (n, 1))
slopes, rolls = jnp.full(n, 0.35), jnp.zeros(n)
def tangents9(x, a, r):
    def g(z):
        s = soil.replace(k=z[4], delta=z[5], ca=z[6], kphi=z[7], phi=z[8])
        return E.residual(rover, s, a, r, z[:4], Q)
    return jax.jacfwd(g)(jnp.concatenate([x, jnp.array([0.025, 0.26, 100., 1e5, 0.6])]))
programs = {
    "residual": lambda x, a, r: E.residual(rover, soil, a, r, x, Q),
    "Newton Jacobian": lambda x, a, r: E.residual_and_jacobian(rover, soil, a, r, x, Q),
    "9-tangent jacfwd": tangents9,
}
for name, f in programs.items():
    lowered = jax.jit(jax.vmap(f)).lower(xs, slopes, rolls)
    t0 = time.perf_counter(); compiled = lowered.compile(); compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(xs, slopes, rolls))
    run = timeit.timeit(lambda: jax.block_until_ready(compiled(xs, slopes, rolls)), number=20) / 20
    print(f"  {name:18s} compile {compile_s:5.2f} s, run {run * 1e3:5.2f} ms per batch of {n}")
"""


def main():
    for label, flags in (("fusion emitters (XLA's default)", ""),
                         (f"{FAST_COMPILATION_FLAG} (the command line's)", FAST_COMPILATION_FLAG)):
        print(label)
        env = dict(os.environ, XLA_FLAGS=flags)
        subprocess.run([sys.executable, "-c", PROBE], env=env, check=True)


if __name__ == "__main__":
    main()
