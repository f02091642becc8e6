"""Terrain: a height map and a soil map on a regular horizontal grid, and a procedural dune.

Coordinates are horizontal: X [m] along the intended traverse, Y [m] across it (uphill is +Y
on the dune), Z [m] up. A `Terrain` holds

- the height Z(X, Y) [m] and its gradient (∂Z/∂X, ∂Z/∂Y) [-] on the grid, interpolated
  bilinearly (the gradient is interpolated from central differences, so the slope the rover
  feels is continuous);
- a soil map: a looseness weight w(X, Y) ∈ [0, 1] that blends two `Soil`s field by field,
  `soil = (1 − w)·firm + w·loose` (w = 0 firm, w = 1 loose). Blending keeps the soil
  differentiable in space and in both soils' parameters.

`dune(seed)` builds the default terrain, modelled on the paper's field site (§5.2–5.3): the
inclination rises along X from 10–15° at the start to 25–35° at the far end, with waviness, and
the soil is soft and slightly cohesive with firmer patches. Users pass their own maps to
`Terrain.from_maps`.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import InputError
from ._params import Soil, as_float_array
from ._typing import ArrayLike

__all__ = ["Terrain", "TerrainSample", "dune", "dunes", "dune_soils"]


class TerrainSample(eqx.Module):
    """The terrain at a point: `height` [m], `gradient` (∂Z/∂X, ∂Z/∂Y) [-] shape (2,),
    `looseness` w [-], `soil` (the blended `Soil`), `inside` (bool: within the map)."""

    height: jax.Array
    gradient: jax.Array
    looseness: jax.Array
    soil: Soil
    inside: jax.Array


class Terrain(eqx.Module):
    """A height map and a soil map on a regular grid (see the module docstring).

    - `origin`: (X0, Y0) of the grid node (0, 0) [m], shape (2,).
    - `spacing`: grid spacing (ΔX, ΔY) [m], shape (2,).
    - `height`: Z at the nodes [m], shape (nY, nX) (row i is Y0 + i·ΔY).
    - `gradient_x`, `gradient_y`: ∂Z/∂X, ∂Z/∂Y at the nodes [-], shape (nY, nX).
    - `looseness`: soil weight w at the nodes [-] in [0, 1], shape (nY, nX).
    - `soil_firm`, `soil_loose`: the soils blended by w (same structure, e.g. same λ length).

    A batch of terrains (for `jax.vmap`) is a `Terrain` whose array leaves carry a leading
    axis, as `dune` returns for an array of seeds.
    """

    origin: jax.Array
    spacing: jax.Array
    height: jax.Array
    gradient_x: jax.Array
    gradient_y: jax.Array
    looseness: jax.Array
    soil_firm: Soil
    soil_loose: Soil

    @classmethod
    def from_maps(cls, height: ArrayLike, looseness: ArrayLike | None = None, *,
                  origin: tuple[float, float] = (0.0, 0.0),
                  spacing: tuple[float, float] = (0.1, 0.1),
                  soil_firm: Soil | None = None, soil_loose: Soil | None = None) -> Terrain:
        """A terrain from a user's maps.

        Args:
            height: Z [m] on the grid, shape (nY, nX), nY, nX ≥ 3.
            looseness: w [-] in [0, 1], shape (nY, nX); default 0 (all `soil_firm`).
            origin: (X0, Y0) [m] of node [0, 0].
            spacing: (ΔX, ΔY) [m], both > 0.
            soil_firm, soil_loose: the two soils (default `dune_soils()`); pass the same soil
                twice for a uniform soil.
        """
        height = np.asarray(height, dtype=float)
        if height.ndim != 2 or min(height.shape) < 3:
            raise InputError(f"Terrain height must be a 2-D array (nY, nX) with at least 3 "
                             f"nodes each way, got shape {height.shape}.")
        if not np.all(np.isfinite(height)):
            raise InputError("Terrain height contains NaN or infinite values.")
        step = np.asarray(spacing, dtype=float)
        corner = np.asarray(origin, dtype=float)
        if step.shape != (2,) or not np.all(step > 0):
            raise InputError(f"Terrain spacing must be two positive lengths (ΔX, ΔY) in m, "
                             f"got {step.tolist()}.")
        if corner.shape != (2,) or not np.all(np.isfinite(corner)):
            raise InputError(f"Terrain origin must be two finite coordinates (X0, Y0) in m, "
                             f"got {corner.tolist()}.")
        if looseness is None:
            looseness = np.zeros_like(height)
        looseness = np.asarray(looseness, dtype=float)
        if looseness.shape != height.shape:
            raise InputError(f"Terrain looseness has shape {looseness.shape} but height has "
                             f"{height.shape}; they must match.")
        if not np.all((looseness >= 0) & (looseness <= 1)):
            raise InputError("Terrain looseness must lie in [0, 1] (0 firm, 1 loose).")
        default_firm, default_loose = dune_soils()
        soil_firm = default_firm if soil_firm is None else soil_firm
        soil_loose = default_loose if soil_loose is None else soil_loose
        _check_soils(soil_firm, soil_loose)
        return _assemble(jnp.asarray(corner), jnp.asarray(step), jnp.asarray(height),
                         jnp.asarray(looseness), soil_firm, soil_loose)

    @property
    def extent(self):
        """((X_min, X_max), (Y_min, Y_max)) [m] of the map (for one terrain, not a batch)."""
        ny, nx = self.height.shape[-2:]
        x0, y0 = (float(v) for v in np.asarray(self.origin).reshape(-1, 2)[0])
        dx, dy = (float(v) for v in np.asarray(self.spacing).reshape(-1, 2)[0])
        return (x0, x0 + (nx - 1) * dx), (y0, y0 + (ny - 1) * dy)

    def sample(self, point: ArrayLike) -> TerrainSample:
        """The terrain at a horizontal point (X, Y) [m], shape (2,): bilinear interpolation,
        clamped at the edges (`inside` says whether the point is on the map)."""
        point = as_float_array(point)
        ny, nx = self.height.shape
        u = (point - self.origin) / self.spacing  # grid coordinates (column, row)
        inside = (u[0] >= 0) & (u[0] <= nx - 1) & (u[1] >= 0) & (u[1] <= ny - 1)
        col = jnp.clip(u[0], 0.0, nx - 1.0)
        row = jnp.clip(u[1], 0.0, ny - 1.0)
        c0 = jnp.clip(jnp.floor(col), 0, nx - 2).astype(int)
        r0 = jnp.clip(jnp.floor(row), 0, ny - 2).astype(int)
        fc, fr = col - c0, row - r0

        def interp(field):
            f00, f01 = field[r0, c0], field[r0, c0 + 1]
            f10, f11 = field[r0 + 1, c0], field[r0 + 1, c0 + 1]
            return (1 - fr) * ((1 - fc) * f00 + fc * f01) + fr * ((1 - fc) * f10 + fc * f11)

        weight = interp(self.looseness)
        soil = jax.tree_util.tree_map(lambda a, b: (1.0 - weight) * a + weight * b,
                                      self.soil_firm, self.soil_loose)
        return TerrainSample(height=interp(self.height),
                             gradient=jnp.stack([interp(self.gradient_x),
                                                 interp(self.gradient_y)]),
                             looseness=weight, soil=soil, inside=inside)


def _check_soils(firm, loose):
    if not isinstance(firm, Soil) or not isinstance(loose, Soil):
        raise InputError("Terrain soils must be terrajax.Soil objects.")
    if np.shape(firm.lam) != np.shape(loose.lam):
        raise InputError(f"The firm and loose soils must have λ(s) polynomials of the same "
                         f"length to be blended, got {np.shape(firm.lam)} and "
                         f"{np.shape(loose.lam)}.")


def _assemble(origin, spacing, height, looseness, soil_firm, soil_loose):
    # Central differences inside, one-sided at the edges (jnp.gradient).
    grad_y, grad_x = jnp.gradient(height, spacing[1], spacing[0])
    return Terrain(origin=origin, spacing=spacing, height=height, gradient_x=grad_x,
                   gradient_y=grad_y, looseness=looseness, soil_firm=soil_firm,
                   soil_loose=soil_loose)


def dune_soils() -> tuple[Soil, Soil]:
    """(firm, loose) soils of the default dune: a slightly cohesive beach sand and its looser
    patches, on the Toyoura model of Table 3 (illustrative values, not measured at the site).

    - firm: c = 500 Pa, φ = 38°, kφ = 250, k = 20 mm, c_a = 200 Pa, δ = 15°.
    - loose: c = 100 Pa, φ = 35°, kφ = 90, k = 35 mm, c_a = 50 Pa, δ = 10°.
    """
    firm = Soil.toyoura(c=500.0, kphi=250.0, k=0.020, ca=200.0, delta=math.radians(15.0))
    loose = Soil.toyoura(c=100.0, phi=math.radians(35.0), kphi=90.0, k=0.035, ca=50.0,
                         delta=math.radians(10.0))
    return firm, loose


def _smooth_noise(key, xs, ys, n_modes, wavelength_min, wavelength_max):
    """A sum of random plane waves with unit RMS on the grid (ys, xs)."""
    k_dir, k_len, k_phase = jax.random.split(key, 3)
    angle = jax.random.uniform(k_dir, (n_modes,), minval=0.0, maxval=2 * math.pi)
    wavelength = jax.random.uniform(k_len, (n_modes,), minval=wavelength_min,
                                    maxval=wavelength_max)
    phase = jax.random.uniform(k_phase, (n_modes,), minval=0.0, maxval=2 * math.pi)
    kx = 2 * math.pi / wavelength * jnp.cos(angle)
    ky = 2 * math.pi / wavelength * jnp.sin(angle)
    waves = jnp.cos(kx[:, None, None] * xs[None, None, :] + ky[:, None, None] * ys[None, :, None]
                    + phase[:, None, None])
    return jnp.sum(waves, axis=0) * math.sqrt(2.0 / n_modes)


def dune(seed: int = 0, *, slope_start_deg: tuple[float, float] = (10.0, 15.0),
         slope_end_deg: tuple[float, float] = (25.0, 32.0), length: float = 10.0,
         x_start: float = -1.0, y_range: tuple[float, float] = (-7.0, 3.0), spacing: float = 0.1,
         waviness: float = 0.03, loose_fraction: float = 0.35, patch_size: float = 1.5,
         soils: tuple[Soil, Soil] | None = None) -> Terrain:
    """A seeded procedural dune like the paper's site (§5.3). Pure JAX: `seed` may be an int or,
    under `jax.vmap`, a traced int (see `dunes` for a batch).

    The inclination along Y is α(X) = α0 + (α1 − α0)·smoothstep(X / length), with α0 drawn
    uniformly from `slope_start_deg` and α1 from `slope_end_deg`; the height is
    Z = (Y − Y_pivot)·tan α(X) + waviness, with Y_pivot = −1.5 m (contours fan out as α
    grows, which adds a grade (Y − Y_pivot)·d tanα/dX, within ±5° over Y ∈ [−4, 0] m), and
    the waviness a sum of random plane waves (wavelengths 1.5–4 m) of RMS `waviness` [m].
    The looseness is a smooth random field (wavelengths `patch_size`–3·`patch_size` [m])
    passed through a steep logistic, so about `loose_fraction` of the area is loose (w → 1)
    and the rest firm, with transitions of a few decimetres.

    The map spans X ∈ [x_start, x_start + length + 1] and Y ∈ `y_range` [m] at `spacing` [m].
    `soils` = (firm, loose) replaces `dune_soils()`.
    """
    if not 0.0 < loose_fraction < 1.0:
        raise InputError(f"dune: loose_fraction must lie strictly between 0 and 1, got "
                         f"{loose_fraction!r}.")
    key = jax.random.key(seed)
    k_start, k_end, k_wave, k_soil = jax.random.split(key, 4)
    nx = int(round((length + 1.0) / spacing)) + 1
    ny = int(round((y_range[1] - y_range[0]) / spacing)) + 1
    xs = x_start + spacing * jnp.arange(nx)
    ys = y_range[0] + spacing * jnp.arange(ny)
    alpha0 = jnp.radians(jax.random.uniform(k_start, (), minval=slope_start_deg[0],
                                            maxval=slope_start_deg[1]))
    alpha1 = jnp.radians(jax.random.uniform(k_end, (), minval=slope_end_deg[0],
                                            maxval=slope_end_deg[1]))
    t = jnp.clip(xs / length, 0.0, 1.0)
    alpha = alpha0 + (alpha1 - alpha0) * t * t * (3.0 - 2.0 * t)
    height = (ys[:, None] + 1.5) * jnp.tan(alpha)[None, :]
    height = height + waviness * _smooth_noise(k_wave, xs, ys, 12, 1.5, 4.0)
    field = _smooth_noise(k_soil, xs, ys, 12, patch_size, 3.0 * patch_size)
    # Shift the unit-RMS field so that about `loose_fraction` lies above the threshold (its
    # Gaussian quantile).
    threshold = NormalDist().inv_cdf(1.0 - loose_fraction)
    looseness = jax.nn.sigmoid(6.0 * (field - threshold))
    firm, loose = dune_soils() if soils is None else soils
    origin = jnp.stack([xs[0], ys[0]])
    step = jnp.asarray([spacing, spacing])
    return _assemble(origin, step, height, looseness, firm, loose)


def dunes(seeds: ArrayLike, **kwargs: Any) -> Terrain:
    """A batch of `dune`s, one per seed (array leaves with a leading axis of len(seeds))."""
    seeds = jnp.asarray(seeds)
    if seeds.ndim != 1 or not jnp.issubdtype(seeds.dtype, jnp.integer):
        raise InputError(f"seeds must be a 1-D array of integers, got {seeds!r}.")
    return jax.vmap(lambda s: dune(s, **kwargs))(seeds)

