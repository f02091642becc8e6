"""Synthetic sandbox campaigns: what the paper's sandbox would record (Table 2 style).

Used by `experiments/make_sandbox.py` (the shipped `data/sandbox`) and by `terrajax design`
(to check a proposed campaign by simulating and fitting it). The "true" soil is Toyoura sand
(Table 3) with k = 0.025 m, δ = 15° and c_a = 250 Pa; each run perturbs k and kphi by 3 %
(run-to-run soil variation), the rover starts from rest (wheels ramp up over 2 s, the sideslip
settles with a 3 s time constant) and stops at the end, the motion capture adds 5 mm of white
noise (σ) at 20 Hz, the encoders have 2048 counts per revolution, and the wheels turn at
rω = 20 mm/s for about 1 m of travel. The equilibrium slip comes from `solve_equilibrium`.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._equilibrium import Equilibrium, solve_many_primal
from ._export import exported
from ._params import Rover, Soil
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["TRUE", "TABLE2_CONDITIONS", "true_soil", "simulate_campaign", "simulate_campaigns"]

TRUE = dict(k=0.025, delta=math.radians(15.0), ca=250.0)
VARIATION = 0.03  # relative run-to-run variation of k and kphi
NOISE_M = 0.005
RATE_HZ = 20.0
COUNTS_PER_REV = 2048
WHEEL_SPEED = 0.020  # rω [m/s]
DURATION_S = 55.0
TABLE2 = [(23.8, 10.0), (23.8, 15.0), (23.8, 20.0), (33.8, 20.0)]
ROLLS_DEG = [0.0, 5.0, 10.0, 15.0, 20.0]
RUNS = 3


#: Table 2's conditions (mass [kg], slope [deg], roll [deg]).
TABLE2_CONDITIONS = [(m, a, p) for m, a in TABLE2 for p in ROLLS_DEG]


def _equilibria(rover, soils, mass, slope, roll):
    """Each run's equilibrium on its own soil (compiled once per campaign size, and kept
    across processes where the command line keeps programs: `exported`)."""
    return exported("synthetic_equilibria", _equilibria_traced,
                    (rover, soils, mass, slope, roll), Equilibrium)


def _equilibria_traced(rover, soils, mass, slope, roll):
    def make(shared, run):
        soil, m, a, p = run
        return shared.replace(mass=m), soil, a, p, 0.0

    n = mass.shape[0]
    tol = 1e-10 if mass.dtype == jnp.float64 else 1e-5  # `solve_equilibrium`'s defaults
    # The batch solver without gradients: the model compiled once, where a vmapped
    # `solve_equilibrium` holds it in the Newton loop, the implicit rule and the finish.
    return solve_many_primal(make, rover, (soils, mass, slope, roll),
                             jnp.zeros((n, 4), mass.dtype), jnp.zeros(n, bool),
                             DEFAULT_QUADRATURE, 40, tol)


def true_soil():
    return Soil.toyoura(**TRUE)


def simulate_campaign(seed, out=None, conditions=None, runs_per_condition=None, truth=None,
                      rover=None, rover_name="el_dorado_2a",
                      generator="experiments/make_sandbox.py", variation=VARIATION,
                      run_scatter=(0.0, 0.0)):
    """Simulate a campaign: `RUNS` runs (or `runs_per_condition[i]`) of each (mass [kg],
    slope [deg], roll [deg]) in `conditions` (default Table 2), on the soil `truth` (default
    `true_soil()`), with `rover` (default El-Dorado-II-A; each run's mass replaces its own),
    which the logs name as `rover_name` (a preset, or a file relative to the log folder), and
    `generator` the script named in their metadata. `variation`: the relative run-to-run
    variation of k and kφ (σ, default 3 %); `run_scatter`: (slip [-], slip angle [rad]) σ of a
    scatter of each run's true slip and slip angle that is the same at every condition (the
    rig's: motion-capture alignment, start-up, the operator; default none).
    Writes the logs into `out` if given.

    Returns (logs, true slips, true slip angles [rad]): logs as (file name, text) pairs."""
    (logs, slip, slip_angle), = simulate_campaigns(
        [(seed, conditions, runs_per_condition)], truth=truth, rover=rover,
        rover_name=rover_name, generator=generator, variation=variation,
        run_scatter=run_scatter)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for name, text in logs:
            (out / name).write_text(text)
    return logs, slip, slip_angle


def simulate_campaigns(campaigns, truth=None, rover=None, rover_name="el_dorado_2a",
                       generator="experiments/make_sandbox.py", variation=VARIATION,
                       run_scatter=(0.0, 0.0)):
    """`simulate_campaign` of several campaigns, `campaigns` a sequence of (seed, conditions,
    runs_per_condition) (None: the defaults), the other arguments shared; all their runs'
    equilibria in one batch. Each campaign draws from its own seed's stream as it would
    alone. Returns one (logs, true slips, true slip angles [rad]) per campaign."""
    base = true_soil() if truth is None else truth
    rover = Rover.el_dorado_2a() if rover is None else rover
    drawn = []
    for seed, conditions, runs_per_condition in campaigns:
        rng = np.random.default_rng(seed)
        conditions = conditions or [(m, a, p) for m, a in TABLE2 for p in ROLLS_DEG]
        counts = [RUNS] * len(conditions) if runs_per_condition is None else runs_per_condition
        runs = [(m, a, p, k) for (m, a, p), n in zip(conditions, counts, strict=True)
                for k in range(n)]
        k_run = base.k * (1 + variation * rng.standard_normal(len(runs)))
        kphi_run = base.kphi * (1 + variation * rng.standard_normal(len(runs)))
        drawn.append((seed, rng, runs, k_run, kphi_run))
    runs = [run for _, _, rs, _, _ in drawn for run in rs]
    soils = jax.vmap(lambda k, kp: base.replace(k=k, kphi=kp))(
        np.concatenate([d[3] for d in drawn]), np.concatenate([d[4] for d in drawn]))
    mass = np.array([r[0] for r in runs])
    slope = np.radians([r[1] for r in runs])
    roll = np.radians([r[2] for r in runs])

    eq = _equilibria(rover, soils, mass, slope, roll)
    if not np.all(np.asarray(eq.converged)):
        raise RuntimeError("an equilibrium of the synthetic campaign did not converge")
    slips, slip_angles = np.asarray(eq.slip), np.asarray(eq.slip_angle)
    results, first = [], 0
    for seed, rng, own_runs, _, _ in drawn:
        slip = slips[first:first + len(own_runs)]
        slip_angle = slip_angles[first:first + len(own_runs)]
        first += len(own_runs)
        if any(run_scatter):  # drawn only when asked for: the default stream unchanged
            slip = slip + run_scatter[0] * rng.standard_normal(len(own_runs))
            slip_angle = slip_angle + run_scatter[1] * rng.standard_normal(len(own_runs))
        logs = []
        for i, (m, a, p, k) in enumerate(own_runs):
            text = _log_text(rng, m, a, p, k, float(slip[i]), float(slip_angle[i]), seed,
                             float(rover.wheel.radius), rover_name, generator)
            logs.append((f"m{m:g}_a{a:02.0f}_r{p:02.0f}_{k + 1}.csv", text))
        results.append((logs, slip, slip_angle))
    return results


def _log_text(rng, mass, slope_deg, roll_deg, run, slip, slip_angle, seed, r, rover_name,
              generator):
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    ramp = np.clip(t / 2.0, 0, 1) * np.clip((DURATION_S - 1.0 - t) / 2.0, 0, 1)
    omega = WHEEL_SPEED / r * ramp  # rad/s
    vx = WHEEL_SPEED * (1 - slip) * ramp
    vy = vx * math.tan(slip_angle) * (1 - np.exp(-t / 3.0))
    dt = 1.0 / RATE_HZ
    x = np.cumsum(vx) * dt + NOISE_M * rng.standard_normal(t.size)
    y = np.cumsum(vy) * dt + NOISE_M * rng.standard_normal(t.size)
    heading = np.degrees(0.002 * rng.standard_normal(t.size))
    lines = [
        "# terrajax sandbox log v1",
        f"# generator: {generator} (synthetic; see data/README.md)",
        f"# seed: {seed}",
        f"# rover: {rover_name}",
        f"# mass_kg: {mass:g}",
        f"# slope_deg: {slope_deg:g}",
        f"# roll_deg: {roll_deg:g}",
        f"# wheel_radius_m: {r:g}",
        "# soil: toyoura (synthetic truth)",
        f"# run_id: m{mass:g}_a{slope_deg:g}_r{roll_deg:g}_{run + 1}",
        "# date: 2026-12-13",
        "time_s,x_m,y_m,heading_deg,omega_fl_rad_s,omega_fr_rad_s,omega_rl_rad_s,omega_rr_rad_s",
    ]
    counts_per_rad = COUNTS_PER_REV / (2 * math.pi)
    wheel_cols = []
    for _ in range(4):
        angle = np.cumsum(omega) * dt + rng.uniform(0, 1 / counts_per_rad)
        counts = np.floor(angle * counts_per_rad)
        measured = np.diff(counts, prepend=counts[0]) / counts_per_rad / dt
        wheel_cols.append(measured)
    row = "%.3f,%.5f,%.5f,%.3f,%.5f,%.5f,%.5f,%.5f"  # one format per row: the text of f"{v:.5f}"
    columns = [a.tolist() for a in (t, x, y, heading, *wheel_cols)]
    lines += [row % values for values in zip(*columns, strict=True)]
    return "\n".join(lines) + "\n"
