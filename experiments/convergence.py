"""Convergence study of the wheel-force quadrature.

Samples random wheel states over the acceptance domain (sinkage 2-40 mm, s in [0, 0.9],
beta in [-30, 30] deg, gamma and alpha in [0, 30] deg) for three soils, computes the forces with a
converged reference rule and with candidate rules, and prints the worst |dF|/Fz per component.

    python experiments/convergence.py [--points 300] [--rule n_theta=6 --rule n_y=4,n_mu=8]

`--rule` (repeatable) replaces the candidate rules by the default rule with the given sizes
changed.
"""

from __future__ import annotations

import argparse
import math

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import terrajax as tj  # noqa: E402

SOILS = {
    "toyoura": tj.Soil.toyoura(),
    "cohesive_sand": tj.Soil.cohesive_sand(),
    "regolith_simulant": tj.Soil.regolith_simulant(),
}

CANDIDATES = [
    tj.Quadrature(n_y=4, n_theta=4, n_wall=4, n_mu=8, n_refine=1),
    tj.Quadrature(n_y=5, n_theta=5, n_wall=5, n_mu=10, n_refine=3),
    tj.Quadrature(n_y=6, n_theta=6, n_wall=6, n_mu=12, n_refine=3),
    tj.Quadrature(n_y=5, n_theta=7, n_wall=6, n_mu=12, n_refine=3),  # the default
    tj.Quadrature(n_y=8, n_theta=8, n_wall=8, n_mu=16, n_refine=3),
]


def sample_domain(n, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.002, 0.040, n), rng.uniform(0.0, 0.9, n),
            np.radians(rng.uniform(-30, 30, n)), np.radians(rng.uniform(0, 30, n)),
            np.radians(rng.uniform(0, 30, n)))


def worst_error(soil, wheel, state, quadrature, reference):
    forces = np.asarray(tj.wheel_forces(soil, wheel, *state, quadrature=quadrature))
    err = np.abs(forces - reference) / np.abs(reference[:, 2:3])
    return err.max(axis=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--rule", action="append", default=[],
                        help="the default rule with these sizes, e.g. n_theta=6,n_mu=8")
    args = parser.parse_args(argv)
    try:
        candidates = [tj.Quadrature(**{key: int(value) for key, value in
                                       (item.split("=") for item in rule.split(","))})
                      for rule in args.rule] or CANDIDATES
    except (TypeError, ValueError) as error:
        parser.error(f"--rule: {error}")
    wheel = tj.Wheel.el_dorado_2a()
    state = sample_domain(args.points)
    # Corner cases: the deepest, shallowest and most tilted states of the domain.
    corners = np.array([(h, s, b, g, a) for h in (0.002, 0.04) for s in (0.0, 0.01, 0.9)
                        for b in (-math.radians(30), -math.radians(1), 0.0, math.radians(30))
                        for g in (0.0, math.radians(30)) for a in (0.0, math.radians(30))]).T
    state = tuple(np.concatenate([x, c]) for x, c in zip(state, corners, strict=False))
    print(f"{len(state[0])} states per soil; error = max |F_rule - F_ref| / Fz_ref")
    print(f"{'rule':44s} " + " ".join(f"{name:>24s}" for name in SOILS))
    refs = {name: np.asarray(tj.wheel_forces(soil, wheel, *state,
                                             quadrature=tj.Quadrature.reference()))
            for name, soil in SOILS.items()}
    for quad in candidates:
        label = (f"n_y={quad.n_y} n_theta={quad.n_theta} n_skid={quad.n_skid} "
                 f"n_wall={quad.n_wall} n_mu={quad.n_mu} n_ref={quad.n_refine}")
        cells = []
        for name, soil in SOILS.items():
            err = worst_error(soil, wheel, state, quad, refs[name])
            cells.append("/".join(f"{100 * e:.3f}" for e in err) + " %")
        print(f"{label:44s} " + " ".join(f"{c:>24s}" for c in cells))


if __name__ == "__main__":
    main()
