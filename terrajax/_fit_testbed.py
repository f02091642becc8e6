"""The single-wheel test bed's part of a fit: its runs' model inputs, measurements and weights,
and their whitened residuals (Fx, Fy, sinkage, torque) with the Jacobian."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._fit_problem import (
    Problem,
    mark_absent,
    se_estimates,
    se_shares,
    varied_fields,
    varied_values,
)
from ._fusion import vmap_in_chunks
from ._params import Wheel, with_fields
from ._statistics import estimated_variance
from ._testbed import TestbedCampaign, replicate_groups
from ._variance import replicate_dof, replicate_sigma
from ._wheel import contact_jacobian, sinkage_scalar

__all__ = ["BED_MEASURED", "BED_SINKAGE_METHOD", "BED_SINKAGE_STEPS", "bed_channels",
           "bed_parts", "bed_residuals", "bed_sinkages", "prepare_bed"]


#: The test-bed sinkage's solve: Newton steps in log h after a power-law guess
#: (`sinkage_scalar`'s "newton"); 4 reach 48 halvings' root to 4e-17 m on data/testbed and
#: on most soils far from it (`tests/test_testbed.py`), in 7 model calls with one tangent
#: each (up to 4 more where the last step still moves). In a descent each evaluation starts
#: from the previous one's sinkages, in 2–5 calls.
BED_SINKAGE_METHOD, BED_SINKAGE_STEPS = "newton", 4


def bed_parts(bed):
    """(the model's inputs (load, slip, slip angle, tilt, slope, wheel radius, width), the
    measurements, their σ) of `Problem.bed`: 7 arrays, then one measurement per channel
    (Fx, Fy, sinkage, and the torque where logged), then one σ per channel, each (n_bed,)."""
    channels = (len(bed) - 7) // 2
    return bed[:7], bed[7:7 + channels], bed[7 + channels:]


#: Runs of one start evaluated together (the starts go one after another): the forward pass's
#: tangents (the sinkage, the soil fields the fit varies, the slip) for many more runs at once
#: outgrow the caches (benchmarks/README.md).
BED_CHUNK = 288


def _run_wheel(template, radius, width):
    return eqx.tree_at(lambda z: (z.radius, z.width), template, (radius, width))


def bed_sinkages(u, soil, bed, params, kinds, quadrature, init_sinkage=None):
    """Each test-bed run's model sinkage [m] (n_bed,): the central sinkage at which the
    wheel's Fz equals the run's measured load (`sinkage_scalar`), NaN beyond the wheel's
    capacity; `u`, `init_sinkage` as in `bed_residuals`."""
    (load, slip, slip_angle, contact, slope, radius, width), _, _ = bed_parts(bed)
    template = Wheel(radius=1.0, width=1.0)
    values, _ = varied_values(u, soil, params, kinds)
    at = with_fields(soil, varied_fields(params), values)

    def one(w, s, b, g, a, r, wd, h0):
        return sinkage_scalar(at, _run_wheel(template, r, wd), w, s, b, g, a, quadrature, r,
                              BED_SINKAGE_STEPS, BED_SINKAGE_METHOD, h0)

    if init_sinkage is None:
        init_sinkage = jnp.full(load.shape, jnp.nan, values.dtype)
    return vmap_in_chunks(one, BED_CHUNK, load, slip, slip_angle, contact, slope, radius,
                          width, init_sinkage)


def bed_residuals(u, soil, bed, params, kinds, quadrature, init_sinkage=None, sinkages=None):
    """Whitened residuals of every test-bed run, (Fx, then Fy [N], then sinkage [m], then,
    where the logs have it, the torque [N·m]) shape (channels·n_bed,), and their Jacobian in
    `u` (channels·n_bed, p + 2) (`u` as in `rover_residuals`), and in the run's measured slip and
    load (channels·n_bed, 2) (the inputs' errors, which `component_weights` adds to σ), and
    each run's model sinkage [m] (n_bed,). `init_sinkage` (n_bed,): a previous evaluation's
    sinkages, where the sinkage solves start (NaN or None: cold; `sinkage_scalar`'s `guess`).
    `sinkages` (n_bed,): the runs' sinkages at `u` as `bed_sinkages` gives them, solved
    elsewhere (a program of their own); None: solved here.

    A run's model: the central sinkage at which the wheel's Fz equals the measured load
    (`sinkage_scalar`), then Fx, Fy and T there at the run's slip, slip angle, tilt and bin
    slope (Eq. 9–31; T = r²∫∫τt). The derivatives come from one forward pass through the
    contact (`contact_jacobian`: the bottom's and the sidewalls', each with the tangents it
    reads) with the sinkage among its tangents: the sinkage's own by the implicit function
    theorem, dh/dz = −∂(Fz − load)/∂z / ∂Fz/∂h, the forces' by the chain rule through it,
    so the tangents go through the model once rather than through the sinkage's implicit
    root and then the contact."""
    if sinkages is None:
        sinkages = bed_sinkages(u, soil, bed, params, kinds, quadrature, init_sinkage)
    (load, slip, slip_angle, contact, slope, radius, width), measured, sigma = bed_parts(bed)
    channels = len(measured)
    template = Wheel(radius=1.0, width=1.0)
    names = varied_fields(params)
    # The tangents go along the soil fields that u sets (F of them), not along u itself
    # (p + 2): the chain rule through `values`' derivatives gives the same Jacobian.
    values, dvalues_du = varied_values(u, soil, params, kinds)
    load_column = jnp.asarray([0.0, 0.0, -1.0, 0.0], values.dtype)[:, None]  # ∂(Fz − load)

    def one(w, s, b, g, a, r, wd, h):
        wheel = _run_wheel(template, r, wd)
        # The returned Jacobian takes the sinkage's derivatives from the contact's below; the
        # sinkage keeps its own (implicit) ones for whoever differentiates the residuals.
        at = with_fields(soil, names, values)
        sink = sinkage_scalar(at, wheel, w, s, b, g, a, quadrature, r, BED_SINKAGE_STEPS,
                              BED_SINKAGE_METHOD, root=h)
        # The forward pass with the sinkage as a tangent too; the sinkage's own derivative
        # is the implicit function's, dh/dz = −∂(Fz − load)/∂z / ∂Fz/∂h, z = (u, slip, load).
        contact, d = contact_jacobian(at, wheel, (sink, s, b, g, a), quadrature,
                                      ("sinkage", *names, "slip"))
        value = jnp.stack([contact.total[0], contact.total[1], contact.total[2] - w,
                           contact.torque])
        d_z = jnp.concatenate([d[:, 1:-1] @ dvalues_du, d[:, -1:], load_column], axis=1)
        dh_dz = -d_z[2] / d[2, 0]
        total = d_z + d[:, :1] * dh_dz[None, :]
        out = jnp.stack([value[0], value[1], sink, value[3]])[:channels]
        jac = jnp.stack([total[0], total[1], dh_dz, total[3]])[:channels]
        return jac, out, sink

    jac, value, sinkages = vmap_in_chunks(one, BED_CHUNK, load, slip, slip_angle, contact,
                                          slope, radius, width, sinkages)
    sigma = jnp.concatenate(sigma)
    residuals = (value.T.reshape(-1) - jnp.concatenate(measured)) / sigma
    jacobian = jnp.concatenate([jac[:, j] for j in range(channels)]) / sigma[:, None]
    return residuals, jacobian[:, :-2], jacobian[:, -2:], sinkages


#: The measurements of a test-bed run, in the residuals' order: (field, its SE's field);
#: the torque only where a test-bed run has it.
BED_MEASURED = (("drawbar_pull", "drawbar_pull_se"), ("side_force", "side_force_se"),
                ("sinkage", "sinkage_se"), ("torque", "torque_se"))


def bed_channels(testbed: TestbedCampaign):
    """The measured quantities of `testbed` that the fit uses: Fx, Fy, sinkage, and the
    torque where a run has it (a run without it leaves out its own torque only)."""
    torque = any(math.isfinite(r.torque) and math.isfinite(r.torque_se) for r in testbed.runs)
    return tuple(name for name, _ in BED_MEASURED[:4 if torque else 3])


def prepare_bed(problem: Problem, testbed: TestbedCampaign) -> Problem:
    """`problem` with the test-bed runs appended: the model's inputs (measured load, slip;
    the metadata's slip angle, tilt, slope, wheel), the measurements (Fx, Fy, sinkage) and
    their σ² = SE² + the replicates' pooled scatter (`replicate_groups`); the torque too
    where a run has it (`bed_channels`)."""
    runs = testbed.runs
    labels = replicate_groups(runs)
    index = np.array(labels)
    used = bed_channels(testbed)
    # a value a table leaves out: measured 0 with σ = inf (`mark_absent`)
    parts = [mark_absent(testbed.array(name), testbed.array(se))
             for name, se in BED_MEASURED if name in used]
    measured = [value for value, _ in parts]
    se2 = [se**2 for _, se in parts]
    scatter2 = [replicate_sigma(labels, testbed.array(name)) ** 2 for name in used]
    sigma = [np.sqrt(e + r) for e, r in zip(se2, scatter2, strict=True)]
    # The load is applied (a dead weight, the same for a condition's replicates) and
    # measured by the force sensor, whose drift the mean's SE does not see: its error is the
    # replicates' pooled scatter where that is larger.
    load_error = np.maximum(testbed.array("load_se"),
                            replicate_sigma(labels, testbed.array("load")))
    bed = tuple(testbed.array(n) for n in ("load", "slip", "slip_angle", "contact_angle",
                                           "slope", "wheel_radius", "wheel_width"))
    bed += tuple(measured) + tuple(sigma)
    estimated = [(r / sg**2, replicate_dof(index)) for r, sg in zip(scatter2, sigma,
                                                                    strict=True)]
    offset = len(problem.sigma)
    problem = problem._replace(
        bed=bed, n_bed=len(runs), bed_index=index, bed_se2=np.concatenate(se2),
        bed_input_se=np.stack([testbed.array("slip_se"), load_error]),
        sigma=np.concatenate([problem.sigma, *sigma]),
        measured=np.concatenate([problem.measured, *measured]),
        se_estimates=problem.se_estimates + tuple(se_estimates(runs, used, offset)))
    return problem._replace(estimated_variance=problem.estimated_variance + estimated_variance(
        estimated + se_shares(problem, problem.sigma, offset)))
