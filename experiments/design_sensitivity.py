"""How much `design_experiment`'s proposal depends on rounding: the design for the shipped
campaign with its Jacobians as computed, and perturbed by relative ±1e-12 and 1e-10 (random,
seed 1). A robust search would propose the same runs every time.

    python experiments/design_sensitivity.py      # about 2 minutes

Measured 2026-12-16 with the search of single-run swaps: unperturbed, 42 × (23.8 kg, 25°, 0°)
and 18 × (43.8 kg, 15°, 20°), log det 21.2511; +1e-12: 18 runs move to (43.8 kg, 5°, 20°),
20.8390; −1e-12: to (43.8 kg, 10°, 15°), 19.4286; +1e-10: 21 × (23.8 kg, 5°, 10°) and 39 ×
(23.8 kg, 5°, 20°), 20.0298. Measured 2026-12-20 with whole conditions moved as well: all four
give 42 × (23.8 kg, 25°, 0°) and 18 × (43.8 kg, 15°, 20°), log det 21.7094 (the model's soil
estimates have moved since the first measurement, hence another log det for the same runs).
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import terrajax as tj  # noqa: E402
from terrajax import _design  # noqa: E402


def main():
    campaign = tj.read_campaign(Path(__file__).parents[1] / "data" / "sandbox")
    rover, params = tj.Rover.el_dorado_2a(), ("k", "delta", "ca")
    current = tj.fit(campaign, tj.Soil.toyoura(), params, rover=rover, starts=2,
                     profile=False)
    keys = sorted({(round(float(m), 6), round(float(a), 8), round(float(p), 8))
                   for m, a, p in zip(campaign.mass, campaign.slope, campaign.roll,
                                      strict=True)})
    reference = np.array(keys)
    runs = max(1, round(len(campaign.runs) / len(reference)))
    se_s = math.sqrt(float(np.mean(campaign.slip_se**2)))
    se_b = math.sqrt(float(np.mean(campaign.slip_angle_se**2)))
    computed = _design._jacobians
    try:
        for eps in (0.0, 1e-12, -1e-12, 1e-10):
            rng = np.random.default_rng(1)

            def perturbed(*args, eps=eps, rng=rng):
                jac = np.asarray(computed(*args))
                return jac * (1 + eps * rng.standard_normal(jac.shape))

            _design._jacobians = perturbed
            d = tj.design_experiment(current.soil, params, reference, se_s, se_b, rover=rover,
                                     runs=runs, soil_variation=current.diagnostics.soil_variation)
            proposal = ", ".join(f"{int(n)} × ({c[0]:.1f} kg, {math.degrees(c[1]):.0f}°, "
                                 f"{math.degrees(c[2]):.0f}°)"
                                 for c, n in zip(d.conditions, d.runs, strict=True))
            print(f"perturbation {eps:+.0e}: {proposal}; log det {d.log_det_design:.4f}")
    finally:
        _design._jacobians = computed


if __name__ == "__main__":
    main()
