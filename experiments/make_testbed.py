"""Generate the synthetic single-wheel test-bed campaign in `data/testbed/`.

    python experiments/make_testbed.py [--out data/testbed] [--seed 2009] [--truth reference]

No real test-bed logs of El-Dorado-II-A's wheel are public, so this simulates what a
single-wheel test bed would record: El-Dorado-II-A's wheel (r = 0.1 m, b = 0.1 m) on the true
soil of `data/sandbox` (Toyoura sand, Table 3, with k = 0.025 m, δ = 15°, c_a = 250 Pa: one
truth for the joint fit), at slips 0–0.6, slip angles 0–30°, two loads (40 and 80 N), two
wheel tilts (0° and 10°), three repeats each (288 runs), on a level bin.

- Each run has its own soil: k and kphi perturbed by 3 % (run-to-run soil variation, as in
  `data/sandbox`).
- The true forces: with `--truth reference` (the default, for the shipped campaign) from
  docs/model.md as written, by the independent NumPy reference (`tests/_numpy_reference.py`,
  no code shared with terrajax), the sinkage where its Fz equals the load by a safeguarded
  secant; with `--truth library`, from terrajax (`sinkage_for_load`, `wheel_forces`), 40×
  faster, for the coverage study's many campaigns.
- The wheel ramps up over 2 s and turns at ω = 0.2 rad/s (rω = 20 mm/s) for 30 s; the carriage
  moves at rω(1 − s) with 0.05 mm/s of noise; the encoder has 2048 counts per revolution; the
  forces come from a six-axis sensor with 1 N of white noise and a 0.3 N drift (a random
  walk); the sinkage from a laser with 1 mm of noise; the wheel torque (T = r²∫∫τt, docs/model.md's
  extension of Eq. 10–13) from a torque sensor with 0.05 N·m of noise and 0.01 N·m of drift;
  logged at 10 Hz.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import terrajax as tj  # noqa: E402
from terrajax._synthetic import TRUE, VARIATION  # noqa: E402

RADIUS, WIDTH = 0.1, 0.1
SLIPS = (0.0, 0.1, 0.2, 0.3, 0.45, 0.6)
SLIP_ANGLES_DEG = (0.0, 10.0, 20.0, 30.0)
LOADS_N = (40.0, 80.0)
TILTS_DEG = (0.0, 10.0)
REPEATS = 3
RATE_HZ = 10.0  # decimated, as a lab would ship its logs (the data stay small)
DURATION_S = 32.0
OMEGA = 0.2  # [rad/s]
FORCE_NOISE_N, FORCE_DRIFT_N, SINKAGE_NOISE_M = 1.0, 0.3, 0.001
TORQUE_NOISE_NM, TORQUE_DRIFT_NM = 0.05, 0.01
COUNTS_PER_REV = 2048


def conditions():
    """Every run's (slip [-], slip angle [deg], load [N], tilt [deg], repeat)."""
    return [(s, b, w, g, k) for w in LOADS_N for g in TILTS_DEG for b in SLIP_ANGLES_DEG
            for s in SLIPS for k in range(REPEATS)]


def run_soils(rng, n, truth=None):
    """(k, kphi) of each run's soil: the truth's, perturbed by `VARIATION`."""
    truth = tj.Soil.toyoura(**TRUE) if truth is None else truth
    k = float(truth.k) * (1 + VARIATION * rng.standard_normal(n))
    kphi = float(truth.kphi) * (1 + VARIATION * rng.standard_normal(n))
    return truth, k, kphi


def true_forces_library(truth, k, kphi, runs):
    """(Fx, Fy, sinkage, torque) of each run by terrajax, shape (n,) each."""
    slip, beta, load, tilt = (np.array([r[i] for r in runs]) for i in range(4))
    wheel = tj.Wheel(radius=RADIUS, width=WIDTH)

    @jax.jit
    def one(k_, kphi_, s, b, w, g):
        soil = truth.replace(k=k_, kphi=kphi_)
        h = tj.sinkage_for_load(soil, wheel, w, s, b, g, 0.0)
        contact = tj.contact_forces(soil, wheel, h, s, b, g, 0.0)
        return contact.total, contact.torque, h

    f, torque, h = jax.vmap(one)(k, kphi, slip, np.radians(beta), load, np.radians(tilt))
    return np.asarray(f[:, 0]), np.asarray(f[:, 1]), np.asarray(h), np.asarray(torque)


def true_forces_reference(truth, k, kphi, runs):
    """(Fx, Fy, sinkage, torque) of each run by the NumPy reference (docs/model.md as written)."""
    from tests import _numpy_reference as ref

    out = []
    for k_, kphi_, (s, b, w, g, _) in zip(k, kphi, runs, strict=True):
        p = ref.soil_dict(truth.replace(k=k_, kphi=kphi_))
        beta, gamma = math.radians(b), math.radians(g)

        def fz(h, p=p, s=s, beta=beta, gamma=gamma):
            return ref.wheel_forces_fast(p, RADIUS, WIDTH, h, s, beta, gamma, 0.0)[2]

        h = _secant(lambda h, w=w, fz=fz: fz(h) - w, 1e-4, 0.09)
        f = ref.wheel_forces_fast(p, RADIUS, WIDTH, h, s, beta, gamma, 0.0)
        out.append((f[0], f[1], h, ref.wheel_torque_fast(p, RADIUS, WIDTH, h, s, beta, gamma)))
    return tuple(np.array(v) for v in zip(*out, strict=True))


def _secant(g, lo, hi, tol=1e-12):
    """A root of the increasing g in [lo, hi]: the Illinois variant of regula falsi."""
    g_lo, g_hi = g(lo), g(hi)
    if not g_lo < 0 < g_hi:
        raise ValueError(f"no sinkage in [{lo}, {hi}] m carries this load")
    side = 0
    for _ in range(100):
        x = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        gx = g(x)
        if abs(gx) < tol or hi - lo < tol:
            return x
        if gx < 0:
            lo, g_lo = x, gx
            if side == -1:
                g_hi *= 0.5
            side = -1
        else:
            hi, g_hi = x, gx
            if side == 1:
                g_lo *= 0.5
            side = 1
    return x


def write_logs(rng, out, runs, fx, fy, h, torque, seed, truth_name, generator):
    """One log per run into `out` (a fresh folder)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    ramp = np.clip(t / 2.0, 0.0, 1.0)
    n = len(t)
    for i, ((s, b, w, g, rep), fx_i, fy_i, h_i, t_i) in enumerate(
            zip(runs, fx, fy, h, torque, strict=True)):
        omega_true = OMEGA * ramp
        counts = np.floor(np.cumsum(omega_true) / RATE_HZ / (2 * math.pi) * COUNTS_PER_REV)
        omega = np.gradient(counts * 2 * math.pi / COUNTS_PER_REV, t)
        speed = RADIUS * omega_true * (1 - s) + 5e-5 * rng.standard_normal(n)

        def sensor(value, noise=FORCE_NOISE_N, drift=FORCE_DRIFT_N):
            walk = np.cumsum(rng.standard_normal(n)) * drift / math.sqrt(n)
            return value + noise * rng.standard_normal(n) + walk

        fz = sensor(w)
        fx_t = sensor(fx_i * ramp)
        fy_t = sensor(fy_i * ramp)
        sink = h_i * (0.8 + 0.2 * ramp) + SINKAGE_NOISE_M * rng.standard_normal(n)
        torque_t = sensor(t_i * ramp, TORQUE_NOISE_NM, TORQUE_DRIFT_NM)
        name = f"run_{i + 1:03d}_s{s:.2f}_b{b:02.0f}_w{w:02.0f}_g{g:02.0f}_r{rep + 1}.csv"
        header = [
            "# rig: single-wheel",
            f"# run_id: {name[:-4]}",
            f"# wheel_radius_m: {RADIUS}",
            f"# wheel_width_m: {WIDTH}",
            f"# slip_angle_deg: {b}",
            f"# contact_angle_deg: {g}",
            "# slope_deg: 0",
            f"# condition: s{s:.2f}_b{b:02.0f}_w{w:02.0f}_g{g:02.0f}",
            "# soil: toyoura",
            f"# generator: {generator} (seed {seed}, truth {truth_name}); synthetic, not "
            "measured",
            "time_s,carriage_speed_mm_s,omega_rad_s,fz_N,fx_N,fy_N,sinkage_mm,torque_Nm",
        ]
        rows = np.column_stack([t, 1000 * speed, omega, fz, fx_t, fy_t, 1000 * sink, torque_t])
        body = "\n".join(",".join(f"{v:.6g}" for v in row) for row in rows)
        (out / name).write_text("\n".join(header) + "\n" + body + "\n")


def simulate_testbed(seed, out, truth="reference", soil=None,
                     generator="experiments/make_testbed.py"):
    """Write a campaign into `out`; returns the true (Fx, Fy, sinkage, torque) per run."""
    rng = np.random.default_rng(seed)
    runs = conditions()
    soil, k, kphi = run_soils(rng, len(runs), soil)
    forces = (true_forces_reference if truth == "reference" else true_forces_library)(
        soil, k, kphi, runs)
    write_logs(rng, out, runs, *forces, seed, truth, generator)
    return forces


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/testbed")
    parser.add_argument("--seed", type=int, default=2009)
    parser.add_argument("--truth", choices=("reference", "library"), default="reference")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    fx, fy, h, torque = simulate_testbed(args.seed, args.out, args.truth)
    print(f"wrote {len(fx)} logs to {args.out} in {time.perf_counter() - start:.0f} s; true "
          f"Fx {fx.min():.1f}–{fx.max():.1f} N, Fy {fy.min():.1f}–{fy.max():.1f} N, sinkage "
          f"{1000 * h.min():.1f}–{1000 * h.max():.1f} mm, torque {torque.min():.2f}–"
          f"{torque.max():.2f} N m")


if __name__ == "__main__":
    main()
