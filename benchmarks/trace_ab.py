"""Tracing and lowering the library's largest programs, this tree against another's, in one
process: the time before XLA compiles anything, which no compilation cache saves; with
`--compile`, XLA's compilation of the lowered programs instead (the command line's code
generator, `fast_compilation`; no compilation cache), the time of a first call that no
cache holds.

    git worktree add /tmp/base <commit>
    python benchmarks/trace_ab.py /tmp/base [testbed joint rollout gradient roll equilibrium
                                             equilibrium_gradient] [--repeats 3] [--compile]

Programs (each traced and lowered to StableHLO, not compiled):

- `testbed`, `joint`: the programs the fit evaluates at each descent step (loss, gradient and
  the rest of `_fit_objective.evaluate_starts`) for `terrajax fit data/testbed --params
  k,delta,ca,phi,kphi` and for `data/sandbox` with `data/testbed`, `--params k,delta,ca`;
- `rollout`: an 8-step Table 5 rollout on `dune(0)`; `gradient`: its final lateral offset's
  gradient in every controller parameter;
- `roll`: `optimal_roll` on two slopes;
- `equilibrium`: `solve_equilibrium` of El-Dorado-II-A at 21 rolls on a 20° slope;
  `equilibrium_gradient`: the gradient of its slip at one roll in every soil field.

JAX keeps every trace it makes (module-level jits, the transformations of their jaxprs), so
each timing starts from `jax.clear_caches()`: every trace is a first one, in both trees.
The two trees alternate; the best and median seconds per program and tree are printed.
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

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(__file__))
from _ab import HERE, machine, two_libraries  # noqa: E402

PROGRAMS = ("testbed", "joint", "rollout", "gradient", "roll", "equilibrium",
            "equilibrium_gradient")


class _Captured(Exception):
    pass


def _fit_requests(lib, campaign, bed, params):
    """The requests (name, fn, args, ...) the fit hands to `exported_programs` (or, in older
    trees, `exported_together`) at its first evaluation, captured there (nothing is
    traced)."""
    objective = lib._fit_objective
    name = next(n for n in ("exported_programs", "exported_together") if hasattr(objective, n))
    original = getattr(objective, name)

    def capture(requests):
        raise _Captured(requests)

    setattr(objective, name, capture)
    try:
        lib.fit(campaign, lib.Soil.toyoura(), params, testbed=bed, profile=False)
    except _Captured as captured:
        return captured.args[0]
    finally:
        setattr(objective, name, original)
    raise SystemExit(f"the fit evaluated nothing through {name}")


def _lowering(lib, program):
    """A function of no arguments that traces and lowers `program` in library `lib`."""
    if program in ("testbed", "joint"):
        bed = lib.read_testbed(HERE / "data" / "testbed")
        if program == "testbed":
            requests = _fit_requests(lib, None, bed, ("k", "delta", "ca", "phi", "kphi"))
        else:
            requests = _fit_requests(lib, lib.read_campaign(HERE / "data" / "sandbox"), bed,
                                     ("k", "delta", "ca"))
        return lambda: [lib._export.jitted(fn, options).lower(*args)
                        for _name, fn, args, _rebuild, options in requests]
    rover = lib.Rover.el_dorado_2b()
    if program in ("rollout", "gradient"):
        ctrl = lib.combine(lib.roll_controller(rover=rover), lib.yaw_controller(rover=rover))
        pose, terrain = lib.Pose(0.0, 0.0, 0.0), lib.dune(0)

        def final_y(c):
            return lib.rollout(rover, terrain, c, pose, 8, 1.0).y[-1]

        if program == "rollout":
            return lambda: jax.jit(final_y).lower(ctrl)
        return lambda: jax.jit(jax.grad(final_y)).lower(ctrl)
    if program == "roll":
        optimise = lib._optimize
        args = (rover, lib.Soil.toyoura(), jnp.radians(jnp.array([10.0, 25.0])),
                jnp.full(2, 35.0), jnp.asarray(rover.roll_min), jnp.asarray(rover.roll_max),
                optimise.DEFAULT_WEIGHTS, 17, 30, optimise.DEFAULT_QUADRATURE, 40, 1e-10)
        return lambda: optimise._optimise_batch.lower(*args)  # what `optimal_roll` runs
    if program in ("equilibrium", "equilibrium_gradient"):
        rover, soil = lib.Rover.el_dorado_2a(), lib.Soil.toyoura()
        if program == "equilibrium":
            return lambda: jax.jit(lambda r: lib.solve_equilibrium(rover, soil, 0.349, r)).lower(
                jnp.radians(jnp.arange(0.0, 21.0)))
        return lambda: jax.jit(jax.grad(
            lambda s: lib.solve_equilibrium(rover, s, 0.349, 0.1).slip)).lower(soil)
    raise SystemExit(f"unknown program {program!r}; choose from {', '.join(PROGRAMS)}")


def _compiling(lowering):
    """A function of no arguments that compiles what `lowering` lowers (lowered untimed)."""
    def compile_them():
        for lowered in lowered_now:
            lowered.compile()

    lowered_now = []

    def prepare():
        jax.clear_caches()
        out = lowering()
        lowered_now[:] = out if isinstance(out, list) else [out]

    return prepare, compile_them


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=os.path.abspath)
    parser.add_argument("programs", nargs="*", default=list(PROGRAMS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compile", action="store_true",
                        help="time XLA's compilation of the lowered programs instead")
    args = parser.parse_args(argv)
    if args.compile:
        from terrajax._fusion import fast_compilation

        if not fast_compilation() and "xla_cpu_use_fusion_emitters" not in os.environ.get(
                "XLA_FLAGS", ""):
            raise SystemExit("XLA started before its code generator could be chosen")
    with two_libraries(Path(args.base)) as libs:
        for program in args.programs:
            calls = {name: _lowering(lib, program) for name, lib in libs.items()}
            if args.compile:
                calls = {name: _compiling(call) for name, call in calls.items()}
            else:
                calls = {name: (jax.clear_caches, call) for name, call in calls.items()}
            times = {name: [] for name in calls}
            for _ in range(args.repeats):
                for name, (prepare, call) in calls.items():
                    prepare()
                    start = time.perf_counter()
                    call()
                    times[name].append(time.perf_counter() - start)
            line = ", ".join(f"{name} best {min(ts):.2f} s, median {np.median(ts):.2f} s"
                             for name, ts in times.items())
            ratio = np.median(times["base"]) / np.median(times["this tree"])
            print(f"{program}: {line}; base / this tree (medians) {ratio:.2f}x", flush=True)
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
