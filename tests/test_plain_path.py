"""The physics without the XLA:CPU tuning (`TERRAJAX_PLAIN=1`: no `materialise`, `jnp.sin` and
`jnp.cos`, two real sums for Fx and Fz) gives what the tuned path gives: the forces at states
across the model's range (both sidewall faces, the skid pieces, a tilted wheel), their
gradient in k and δ, and an equilibrium."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# The same computation in this process (tuned) and in a plain one; float64 in both.
COMPUTE = """
import jax
import terrajax as tj

# (sinkage [m], slip, slip angle [rad], contact angle [rad], slope [rad])
STATES = [(0.02, 0.2, 0.1, 0.0, 0.0), (0.03, 0.6, -0.3, 0.2, 0.3),
          (0.01, -0.2, 0.05, -0.3, 0.1), (0.015, 0.0, 0.0, 0.0, 0.0),
          (0.04, 0.9, 0.5, 0.35, 0.45)]


def compute():
    soil, wheel = tj.Soil.cohesive_sand(), tj.Wheel.el_dorado_2a()
    forces = [tj.wheel_forces(soil, wheel, *s).tolist() for s in STATES]

    def fx(k, delta, s):
        return tj.wheel_forces(soil.replace(k=k, delta=delta), wheel, *s)[0]

    grads = [[float(g) for g in jax.grad(fx, argnums=(0, 1))(soil.k, soil.delta, s)]
             for s in STATES]
    eq = tj.solve_equilibrium(tj.Rover.el_dorado_2a(), soil, 0.3, 0.1)
    return {"forces": forces, "grads": grads,
            "equilibrium": [float(eq.slip), float(eq.slip_angle), float(eq.sinkage_uphill)]}
"""
PLAIN_RUN = """
import json
import jax
jax.config.update("jax_enable_x64", True)
from terrajax import _fusion
assert _fusion.PLAIN
""" + COMPUTE + """
print(json.dumps(compute()))
"""


@pytest.mark.slow
def test_the_plain_path_equals_the_tuned_one():
    from terrajax import _fusion

    assert not _fusion.PLAIN
    namespace = {}
    exec(COMPUTE, namespace)
    tuned = namespace["compute"]()
    env = dict(os.environ, TERRAJAX_PLAIN="1", JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", PLAIN_RUN], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    plain = json.loads(done.stdout)
    for key in ("forces", "grads", "equilibrium"):
        np.testing.assert_allclose(plain[key], tuned[key], rtol=1e-10, atol=1e-9, err_msg=key)
    assert np.all(np.isfinite(tuned["forces"])) and np.all(np.isfinite(tuned["grads"]))
