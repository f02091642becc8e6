"""Where a compiled fit's time goes: evaluations of the batched equilibria and Jacobian
against the host-side loop around them, per descent.

    python benchmarks/fit_anatomy.py

Fits data/sandbox (k, δ, c_a, 2 starts, profile intervals, as the CLI) once to compile,
then again counting `evaluate_starts` calls and the time spent in them (blocking on
each result). Reported: evaluations, their time, the host loop's share (everything else),
and each descent's iterations (the two passes, then the profile's constrained fits).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import terrajax as tj  # noqa: E402
from terrajax import _fit, _fit_descent, _fit_profile  # noqa: E402


def _patch(evaluate, descend):
    """Put `evaluate` and `descend` where the fit calls them (the descent, the fit's curves,
    the fit's and the profile's descents)."""
    _fit_descent.evaluate_starts = _fit.evaluate_starts = evaluate
    _fit.descend = _fit_profile.descend = descend


def main():
    campaign = tj.read_campaign(Path(__file__).parents[1] / "data" / "sandbox")
    soil, params = tj.Soil.toyoura(), ("k", "delta", "ca")
    tj.fit(campaign, soil, params, starts=2, progress=False)  # compile
    evaluate, descend = _fit_descent.evaluate_starts, _fit_descent.descend
    inside, descents = {"time": 0.0, "calls": 0}, []

    def timed_evaluate(*args):
        t0 = time.perf_counter()
        out = jax.block_until_ready(evaluate(*args))
        inside["time"] += time.perf_counter() - t0
        inside["calls"] += 1
        return out

    def counted_descend(*args, **kwargs):
        run = descend(*args, **kwargs)
        descents.append((run.iterations, kwargs.get("fixed") is not None))
        return run

    _patch(timed_evaluate, counted_descend)
    try:
        t0 = time.perf_counter()
        result = tj.fit(campaign, soil, params, starts=2, progress=False)
        total = time.perf_counter() - t0
    finally:
        _patch(evaluate, descend)
    host = total - inside["time"]
    print(f"compiled fit {total:.2f} s: {inside['calls']} evaluations {inside['time']:.2f} s, "
          f"host loop {host:.2f} s ({100 * host / total:.0f} %)")
    print("descents (iterations): " + ", ".join(
        f"{it}{' (profile)' if profile else ''}" for it, profile in descents))
    print("estimates: " + ", ".join(f"{p} = {v:.6g}" for p, v in result.estimate.items()))


if __name__ == "__main__":
    main()
