"""The one quadrature module: Gauss–Legendre rules and the discretisation sizes.

Every integral in terrajax (bottom stresses over θ and y, sidewall pressure along the chord)
goes through `gauss_legendre` and `map_nodes`, so a change of rule is made in one place.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._errors import InputError
from ._typing import ArrayLike

__all__ = ["Quadrature", "gauss_legendre", "map_nodes", "map_nodes_even",
           "SLIP_SPEED_CONTINUATION"]

#: The regularisations ε the equilibrium solver passes through before the rule's own
#: `slip_speed_eps` (each stage starts where the previous one reached ‖F‖ < 1e-4, in a batch
#: 1e-3): at ε = 1e-2 the equilibrium is smooth enough for Newton from a cold start everywhere
#: the model has one.
SLIP_SPEED_CONTINUATION = (1e-2, 1e-3)


class Quadrature(eqx.Module):
    """Discretisation sizes of the wheel–soil integrals (static: they fix array shapes).

    - `n_y`: Gauss–Legendre nodes across the contact width [y_lo, y_hi].
    - `n_theta`: nodes on each of the smooth pieces [θr, −θ0], [θ0, θm] and [θm, θf] of a
      slice (±θ0: where a skidding wheel's tangential slip velocity changes sign).
    - `n_skid`: nodes on the piece [−θ0, θ0] between them (a sliver about 0 at s ≥ 0).
    - `n_wall`: nodes along each sidewall chord, θ ∈ [−θf,face, θf,face].
    - `n_mu`: grid points of the failure-plane angle µ before the local refinement.
    - `n_refine`: parabolic polishing steps on finer stencils after the grid search.
    - `slip_speed_eps`: the regularisation ε of the shear direction [-] (a dynamic leaf, not a
      size): (vjt, vjl)/√(vjt² + vjl² + ε²) instead of docs/model.md's (vjt, vjl)/|v|, which is a
      sign function where the slip velocity vanishes (s ≤ 0 with β = 0). It also sets the
      sidewall face switch's band, 0.5°·√(ε/1e-4) (`_wheel.face_switch`). The default 1e-4
      keeps the forces within 0.1 % of Fz of the unregularised model wherever s ≥ 0.005 or
      |β| ≥ 0.5° (`experiments/regularisation.py`) and the levelled rover's slip within
      2.6e-5 of the reference's (`experiments/levelled.py`); the equilibrium solver reaches it
      by continuation from 1e-2 (`SLIP_SPEED_CONTINUATION`).

    The defaults were chosen by the convergence study in `experiments/convergence.py`
    (results in docs/validation.md): every force component agrees with a converged reference
    to within 0.06 % of Fz over the acceptance domain (0.058 % at worst, the regolith
    simulant's Fx).
    """

    n_y: int = eqx.field(static=True, default=5)
    n_theta: int = eqx.field(static=True, default=7)
    n_skid: int = eqx.field(static=True, default=4)
    n_wall: int = eqx.field(static=True, default=6)
    n_mu: int = eqx.field(static=True, default=12)
    n_refine: int = eqx.field(static=True, default=3)
    slip_speed_eps: float = 1e-4

    def __check_init__(self):
        for name in ("n_y", "n_theta", "n_skid", "n_wall", "n_mu"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 2:
                raise InputError(f"Quadrature.{name} must be an integer >= 2, got {value!r}.")
        if not isinstance(self.n_refine, int) or self.n_refine < 0:
            raise InputError(f"Quadrature.n_refine must be an integer >= 0, got {self.n_refine!r}.")
        eps = self.slip_speed_eps
        if isinstance(eps, (int, float)) and not (math.isfinite(eps) and 0 < eps <= 0.1):
            raise InputError("Quadrature.slip_speed_eps must be a number in (0, 0.1] (a slip "
                             f"speed as a fraction of r*omega), got {eps!r}.")

    def with_slip_speed_eps(self, eps: ArrayLike) -> Quadrature:
        """The same rule with the shear-direction regularisation ε = `eps` (may be traced)."""
        return eqx.tree_at(lambda q: q.slip_speed_eps, self, eps)

    @classmethod
    def reference(cls) -> Quadrature:
        """A converged rule (used as the reference of the convergence study)."""
        return cls(n_y=48, n_theta=48, n_skid=48, n_wall=48, n_mu=64, n_refine=4)


@functools.cache
def _gauss_legendre_np(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


def gauss_legendre(n: int):
    """Nodes and weights of the n-point Gauss–Legendre rule on [−1, 1] (NumPy, float64)."""
    return _gauss_legendre_np(n)


def map_nodes(n: int, lower, upper):
    """Gauss–Legendre nodes and weights mapped to [lower, upper].

    `lower`, `upper` are arrays of a common shape S; returns `(nodes, weights)` of shape S + (n,).
    """
    x, w = gauss_legendre(n)
    lower = jnp.asarray(lower)[..., None]
    upper = jnp.asarray(upper)[..., None]
    half = 0.5 * (upper - lower)
    nodes = lower + half * (jnp.asarray(x, dtype=half.dtype) + 1.0)
    weights = half * jnp.asarray(w, dtype=half.dtype)
    return nodes, weights


def map_nodes_even(n: int, half_width):
    """The n-point Gauss–Legendre rule on [−half_width, half_width] for an even integrand.

    The rule's nodes come in mirrored pairs ±x (and 0 for odd n); an even integrand has the
    same value at both, so it is evaluated at the ⌈n/2⌉ nodes x ≥ 0 with the pair's weights
    summed. Same integral as `map_nodes(n, −half_width, half_width)`, half the evaluations.
    Returns `(nodes, weights)` of shape S + (⌈n/2⌉,) for `half_width` of shape S.
    """
    x, w = gauss_legendre(n)
    upper = x[n // 2:]  # ascending: the nodes x ≥ 0
    paired = w[n // 2:] + w[:(n + 1) // 2][::-1]  # each node's and its mirror's weight
    if n % 2:
        paired[0] = w[n // 2]  # the middle node x = 0 is its own mirror
    half_width = jnp.asarray(half_width)[..., None]
    nodes = half_width * jnp.asarray(upper, dtype=half_width.dtype)
    weights = half_width * jnp.asarray(paired, dtype=half_width.dtype)
    return nodes, weights
