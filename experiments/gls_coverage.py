"""Prototype (not in the library yet): coverage with per-condition weights.

    python experiments/gls_coverage.py

The fit's weights pool the replicate scatter over all conditions (σ² = SE² + σ²_rep). Here
each run is weighted by the soil-variation model that `design` uses: σ² = SE² + v²·diag(GGᵀ)
for its condition, G = ∂(s, β)/∂(log k, log kφ) through the implicit equilibrium at a first
estimate, v² matched to the replicates' scatter (diagonal only; the cluster-robust sandwich
still carries the s–β correlation). Each of `experiments/coverage.py`'s 20 campaigns (seeds
100–119) is fitted twice: with the library's weights (the first estimate), then with these
weights from that estimate. It patches `terrajax._fit._prepare` for the second fit.
"""

import math
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))

import jax.numpy as jnp  # noqa: E402
import make_sandbox  # noqa: E402
import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402
from terrajax import _fit  # noqa: E402

rover = tj.Rover.el_dorado_2a()
TRUTH = make_sandbox.TRUE


@jax.jit
def sensitivities(soil, mass, slope, roll):
    def slips(v):
        s = soil.replace(k=jnp.exp(v[0]), kphi=jnp.exp(v[1]))
        eq = jax.vmap(lambda m, a, p: tj.solve_equilibrium(rover.replace(mass=m), s, a, p))(
            mass, slope, roll)
        return jnp.stack([eq.slip, eq.slip_angle])  # (2, n)
    return jax.jacfwd(slips)(jnp.log(jnp.array([soil.k, soil.kphi])))  # (2, n, 2)


orig = _fit._prepare
state = {}


def gls_prepare(campaign, soil, params, rover_, robust, quadrature):
    prob = orig(campaign, soil, params, rover_, robust, quadrature)
    mass, slope, roll, index = prob.data[:4]
    g = np.asarray(sensitivities(soil, mass, slope, roll))  # (2, n_cond, 2)
    spread = np.einsum("icj,icj->ic", g, g)  # diag of G Gᵀ per component, condition
    rep = np.array(prob.sigma_replicate) ** 2
    v2 = float(np.mean(rep / np.mean(spread, axis=1)))
    idx = np.asarray(index)
    sig_s = np.sqrt(campaign.slip_se**2 + v2 * spread[0, idx])
    sig_b = np.sqrt(campaign.slip_angle_se**2 + v2 * spread[1, idx])
    state["v"] = math.sqrt(v2)
    data = prob.data[:6] + (jnp.asarray(sig_s), jnp.asarray(sig_b))
    return prob._replace(data=data, sigma=np.concatenate([sig_s, sig_b]))


rows = []
t0 = time.perf_counter()
for seed in range(100, 120):
    with tempfile.TemporaryDirectory() as tmp:
        make_sandbox.simulate_campaign(seed, tmp)
        c = tj.read_campaign(tmp)
    _fit._prepare = orig
    first = tj.fit(c, tj.Soil.toyoura(), ("k", "delta", "ca"), starts=2, profile=False)
    _fit._prepare = gls_prepare
    r = tj.fit(c, first.soil, ("k", "delta", "ca"), starts=1)
    cov = {p: r.interval95[p][0] <= TRUTH[p] <= r.interval95[p][1] for p in TRUTH}
    wald = {p: r.wald_interval95[p][0] <= TRUTH[p] <= r.wald_interval95[p][1] for p in TRUTH}
    rows.append((cov, wald, r.misfit))
    print(f"seed {seed} ({time.perf_counter() - t0:.0f} s): v = {state['v']:.3f}, chi2/dof "
          f"{r.chi2_per_dof:.2f}, " + ", ".join(
              f"{p} = {r.estimate[p]:.4g} ({'covers' if cov[p] else 'MISSES'})" for p in TRUTH),
          flush=True)
for p in TRUTH:
    print(f"{p:6s} coverage: profile {100 * np.mean([c[p] for c, _, _ in rows]):.0f} %, "
          f"Wald {100 * np.mean([w[p] for _, w, _ in rows]):.0f} %")
print(f"misfit flagged in {sum(m for _, _, m in rows)} of {len(rows)}")
