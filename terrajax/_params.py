"""Parameters as frozen pytrees: soil, wheel and rover.

Every field is in SI units and angles are in radians. Fields are JAX array leaves, so a
`Soil` can be differentiated (`jax.grad` with respect to a `Soil`) and batched (`jax.vmap`
over a `Soil` whose leaves carry a leading batch axis).

Validation happens when a parameter object is built from concrete numbers: impossible values
raise `ValueError` with a sentence naming the field, its value and the allowed range, before
anything is traced. Values that are tracers (inside `jit`, `vmap` or `grad`) are not checked.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _toml
from ._errors import InputError
from ._typing import ArrayLike, PathLike

__all__ = ["Soil", "Wheel", "Rover", "as_float_array", "check_range", "SoilField", "SOIL_FIELDS",
           "FITTABLE", "field_value", "with_fields"]


def as_float_array(value) -> jax.Array:
    """Convert a number or array to a floating JAX array (tracers pass through)."""
    if isinstance(value, jax.core.Tracer):
        return value
    return jnp.asarray(value, dtype=jnp.result_type(float))


def _number(owner, name):
    """A field converter like `as_float_array` whose error names the field."""
    def convert(value):
        try:
            return as_float_array(value)
        except (TypeError, ValueError):
            raise InputError(f"{owner}.{name} must be a number or an array of numbers, got "
                             f"{value!r}.") from None
    return convert


def concrete_or_none(value) -> np.ndarray | None:
    """The value as a NumPy array, or None when it is a tracer."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError, jax.errors.TracerArrayConversionError):
        return None


def check_range(owner, name, value, low=None, high=None, *, low_open=False, high_open=False,
                unit=""):
    """Raise `ValueError` if a concrete `value` lies outside [low, high] (open ends optional).

    `owner` and `name` name the field in the message; `unit` is appended to the numbers.
    """
    arr = concrete_or_none(value)
    if arr is None:
        return
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{owner}.{name} must be a finite number, got {_fmt(arr)}.")
    bad = np.zeros(arr.shape, dtype=bool)
    if low is not None:
        bad |= (arr <= low) if low_open else (arr < low)
    if high is not None:
        bad |= (arr >= high) if high_open else (arr > high)
    if np.any(bad):
        lo = "-inf" if low is None else f"{low:g}{unit}"
        hi = "inf" if high is None else f"{high:g}{unit}"
        bracket = ("(" if low_open or low is None else "[") + f"{lo}, {hi}" + (
            ")" if high_open or high is None else "]")
        raise InputError(
            f"{owner}.{name} = {_fmt(arr[bad])}{unit} is outside the allowed range {bracket}."
        )


def _fmt(arr):
    flat = np.ravel(arr)
    if flat.size == 1:
        return f"{flat[0]:g}"
    return "[" + ", ".join(f"{v:g}" for v in flat[:4]) + (", ...]" if flat.size > 4 else "]")


class SoilField(NamedTuple):
    """How the library names, shows, reads, checks and fits one `Soil` field."""

    symbol: str  # as the docs write it
    what: str  # a phrase for messages: "the wall-soil friction angle"
    unit: str  # the unit tables and plots show ("" for a dimensionless field)
    per_si: float  # a shown value is the SI value times this
    si_unit: str  # the SI unit range errors name
    toml_units: dict | None  # TOML key suffix → factor to SI ("" a bare key); None: not a key
    domain: tuple | None  # (low, high, low_open, high_open) in SI, None for an open end;
    #                       None: checked apart (λ) or not at all
    fit: str | None  # the fit's bound transform (`_fit_problem`), None: not fittable
    scale: float  # a typical magnitude in SI: the fit's verdicts and the design's scaling


_DEG = 180 / math.pi
_PASCAL = {"pa": 1.0, "kpa": 1e3}
_LENGTH = {"m": 1.0, "mm": 1e-3}
_ANGLE = {"rad": 1.0, "deg": math.pi / 180}
_BARE = {"": 1.0}
_POSITIVE = (0.0, None, True, False)
_NONNEGATIVE = (0.0, None, False, False)
_ANY = (None, None, False, False)

#: Every `Soil` field, in the order of the class (`lamK` is λ's K-th coefficient, fittable
#: alone; δ's upper bound φ is checked apart).
SOIL_FIELDS = {
    "c": SoilField("c", "the cohesion", "Pa", 1.0, "Pa", _PASCAL, _NONNEGATIVE, "nonnegative",
                   100.0),
    "phi": SoilField("φ", "the internal friction angle", "deg", _DEG, "rad", _ANGLE,
                     (0.0, math.pi / 2, True, True), "angle", 0.1),
    "rho": SoilField("ρ", "the bulk density", "kg/m^3", 1.0, "kg/m^3", {"kg_m3": 1.0},
                     _POSITIVE, "positive", 500.0),
    "kc": SoilField("k'c", "the cohesive Reece modulus", "", 1.0, "", _BARE, _ANY, "free",
                    10.0),
    "kphi": SoilField("k'φ", "the frictional Reece modulus", "", 1.0, "", _BARE, _NONNEGATIVE,
                      "positive", 50.0),
    "n": SoilField("n", "the sinkage exponent", "", 1.0, "", _BARE, _POSITIVE, "positive", 0.5),
    "a0": SoilField("a0", "the maximum-stress angle's a0", "", 1.0, "", _BARE, _POSITIVE,
                    "free", 0.1),
    "a1": SoilField("a1", "the maximum-stress angle's a1", "", 1.0, "", _BARE, _ANY, "free",
                    0.1),
    "k": SoilField("k", "the shear deformation modulus", "m", 1.0, "m", _LENGTH, _POSITIVE,
                   "positive", 0.01),
    "ca": SoilField("c_a", "the wall-soil adhesion", "Pa", 1.0, "Pa", _PASCAL, _NONNEGATIVE,
                    "nonnegative", 100.0),
    "delta": SoilField("δ", "the wall-soil friction angle", "deg", _DEG, "rad", _ANGLE,
                       _NONNEGATIVE, "delta", 0.1),
    "gravity": SoilField("g", "the gravitational acceleration", "m/s^2", 1.0, "m/s^2",
                         {"m_s2": 1.0}, _POSITIVE, None, 9.81),
    **{f"lam{i}": SoilField(f"λ{i}", f"the exit-angle polynomial's coefficient of s^{i}", "",
                            1.0, "", None, None, "free", 0.5) for i in range(3)},
}
#: The fields `fit` can fit: name → (bound transform, typical scale).
FITTABLE = {name: (f.fit, f.scale) for name, f in SOIL_FIELDS.items() if f.fit is not None}
_SOIL_TOML = {name: (f.toml_units, f.what) for name, f in SOIL_FIELDS.items()
              if f.toml_units is not None}


def field_value(soil: Soil, name):
    """A fittable field's value: a `Soil` field, or `lamK` the K-th λ coefficient."""
    if name.startswith("lam"):
        return soil.lam[int(name[3:])]
    return getattr(soil, name)


def with_fields(soil: Soil, names, values):
    """`soil` with the fittable fields `names` set to `values` (traceable)."""
    scalar = [(n, v) for n, v in zip(names, values, strict=True) if not n.startswith("lam")]
    if scalar:
        soil = eqx.tree_at(lambda s: tuple(getattr(s, n) for n, _ in scalar), soil,
                           tuple(v for _, v in scalar))
    lam = soil.lam
    for n, v in zip(names, values, strict=True):
        if n.startswith("lam"):
            lam = lam.at[int(n[3:])].set(v)
    return soil if lam is soil.lam else eqx.tree_at(lambda s: s.lam, soil, lam)


class _Params(eqx.Module):
    """Common behaviour: `replace` returns a validated copy with some fields changed."""

    def replace(self, **changes):
        """A copy with the given fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)


class Soil(_Params):
    """Soil and wheel–soil interface parameters (docs/model.md, Table 3).

    Fields (all scalars, or arrays of one common batch shape when vmapping over soils):

    - `c`: soil cohesion [Pa], ≥ 0.
    - `phi`: internal friction angle φ [rad], in (0, π/2).
    - `rho`: soil bulk density ρ [kg/m³], > 0.
    - `kc`: cohesive Reece modulus [-] (dimensionless).
    - `kphi`: frictional Reece modulus [-] (dimensionless), ≥ 0.
    - `n`: sinkage exponent [-], > 0.
    - `a0`, `a1`: coefficients of the maximum-stress angle θm = (a0 + a1·s)·θf [-].
    - `k`: Janosi shear deformation modulus [m], > 0.
    - `ca`: wall–soil adhesion c_a [Pa], ≥ 0.
    - `delta`: wall–soil (external) friction angle δ [rad], in [0, φ].
    - `lam`: coefficients of the exit-angle polynomial λ(s) = lam[0] + lam[1]·s + lam[2]·s² + …
      [-], shape (m,) (a constant λ is allowed: shape (1,)).
    - `gravity`: gravitational acceleration g [m/s²], > 0.
    """

    c: jax.Array = eqx.field(converter=_number("Soil", "c"))
    phi: jax.Array = eqx.field(converter=_number("Soil", "phi"))
    rho: jax.Array = eqx.field(converter=_number("Soil", "rho"))
    kc: jax.Array = eqx.field(converter=_number("Soil", "kc"))
    kphi: jax.Array = eqx.field(converter=_number("Soil", "kphi"))
    n: jax.Array = eqx.field(converter=_number("Soil", "n"))
    a0: jax.Array = eqx.field(converter=_number("Soil", "a0"))
    a1: jax.Array = eqx.field(converter=_number("Soil", "a1"))
    k: jax.Array = eqx.field(converter=_number("Soil", "k"))
    ca: jax.Array = eqx.field(converter=_number("Soil", "ca"))
    delta: jax.Array = eqx.field(converter=_number("Soil", "delta"))
    lam: jax.Array = eqx.field(converter=_number("Soil", "lam"))
    gravity: jax.Array = eqx.field(converter=_number("Soil", "gravity"), default=9.81)

    def __check_init__(self):
        for name, field in SOIL_FIELDS.items():
            if field.domain is not None and name != "delta":
                low, high, low_open, high_open = field.domain
                check_range("Soil", name, getattr(self, name), low, high, low_open=low_open,
                            high_open=high_open, unit=f" {field.si_unit}" if field.si_unit else "")
        check_range("Soil", "lam", self.lam)
        delta, phi = concrete_or_none(self.delta), concrete_or_none(self.phi)
        if delta is not None and phi is not None:
            check_range("Soil", "delta", delta, 0.0, unit=" rad")
            if np.any(delta > phi + 1e-12):
                raise InputError(
                    f"Soil.delta = {_fmt(delta)} rad is outside the allowed range [0, phi]: "
                    f"the wall-soil friction angle cannot exceed phi = {_fmt(phi)} rad."
                )
        lam = concrete_or_none(self.lam)
        if lam is not None and lam.ndim == 0:
            raise InputError("Soil.lam must be a sequence of polynomial coefficients, "
                             "e.g. (0.8151, -1.9494, 2.1033); got a single number. "
                             "Use (value,) for a constant exit-angle coefficient.")
        if lam is not None and lam.shape[-1] == 0:
            raise InputError("Soil.lam needs at least one coefficient (a constant exit-angle "
                             "coefficient is (value,)).")
        if lam is not None:
            s = np.linspace(0.0, 1.0, 101)
            values = np.sum(lam[..., :, None] * s ** np.arange(lam.shape[-1])[:, None], axis=-2)
            if np.any(values <= 0) or np.any(values > 1):
                worst = np.unravel_index(np.argmax(np.abs(values - 0.5)), values.shape)
                raise InputError(f"Soil.lam gives lambda(s) = {values[worst]:.3g} at s = "
                                 f"{s[worst[-1]]:.2f}; the exit-angle coefficient must lie in "
                                 "(0, 1] for every slip ratio s in [0, 1].")

    def in_domain(self):
        """Whether the fields lie in the model's domain (the checks of construction, as a
        boolean array that also works under `jit`, where those checks cannot run): c, c_a,
        kφ ≥ 0; ρ, n, a0, k, g > 0; 0 < φ < π/2; 0 ≤ δ ≤ φ."""
        inside = self.delta <= self.phi + 1e-12
        for name, field in SOIL_FIELDS.items():
            if field.domain is None:
                continue
            value, (low, high, low_open, high_open) = getattr(self, name), field.domain
            if low is not None:
                inside = inside & ((value > low) if low_open else (value >= low))
            if high is not None:
                inside = inside & ((value < high) if high_open else (value <= high))
        return inside

    @classmethod
    def toyoura(cls, **overrides: Any) -> Soil:
        """Toyoura sand with the El-Dorado-II-A wheel (Table 3), λ(s) of docs/model.md.

        Keyword arguments override fields, e.g. `Soil.toyoura(delta=0.2, ca=200.0)`.
        """
        values = dict(
            c=0.0,
            phi=math.radians(38.0),
            rho=1490.0,
            kc=0.0,
            kphi=122.73,
            n=1.703,
            a0=0.40,
            a1=0.15,
            k=0.0283,
            ca=0.0,
            delta=0.0,
            lam=(0.8151, -1.9494, 2.1033),
            gravity=9.81,
        )
        values.update(overrides)
        return cls(**values)

    @classmethod
    def cohesive_sand(cls, **overrides: Any) -> Soil:
        """An illustrative cohesive, adhesive sand (not from the paper; used in tests).

        c = 800 Pa, φ = 33°, c_a = 400 Pa, δ = 18°, constant λ = 0.6.
        """
        values = dict(c=800.0, phi=math.radians(33.0), rho=1600.0, kc=50.0, kphi=150.0,
                      n=1.2, a0=0.40, a1=0.20, k=0.015, ca=400.0, delta=math.radians(18.0),
                      lam=(0.6,), gravity=9.81)
        values.update(overrides)
        return cls(**values)

    @classmethod
    def regolith_simulant(cls, **overrides: Any) -> Soil:
        """An illustrative lunar-regolith-simulant-like soil (not from the paper; in tests).

        c = 600 Pa, φ = 36°, c_a = 250 Pa, δ = 22°, λ(s) = 0.7 − s + s².
        """
        values = dict(c=600.0, phi=math.radians(36.0), rho=1650.0, kc=30.0, kphi=250.0,
                      n=1.0, a0=0.35, a1=0.25, k=0.012, ca=250.0, delta=math.radians(22.0),
                      lam=(0.7, -1.0, 1.0), gravity=9.81)
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_toml(cls, path: PathLike) -> Soil:
        """The soil in a TOML file (keys: `SOIL_FIELDS`' TOML units, `lam` a list; format:
        `terrajax._toml`; presets in terrajax/presets/)."""
        table = _toml.read_table(path)
        lam = table.get("lam")
        if lam is None:
            raise InputError(f"{path}: missing key 'lam' (the exit-angle coefficients λ(s) = "
                             "lam[0] + lam[1]·s + ..., a list such as [0.8151, -1.9494, "
                             "2.1033]).")
        if not isinstance(lam, list) or not lam:
            raise InputError(f"{path}: key 'lam' must be a list of numbers, got {lam!r}.")
        lam = tuple(_toml.number(path, "lam", v) for v in lam)
        rest = {k: v for k, v in table.items() if k != "lam"}
        values = _toml.read_fields(path, rest, _SOIL_TOML, "", optional=("gravity",))
        return _toml.construct(path, cls, dict(lam=lam, **values))

    def to_toml(self, path: PathLike | None = None, name: str | None = None) -> str:
        """This soil as TOML text (SI units, angles in radians with degrees in a comment);
        written to `path` if given. `Soil.from_toml` reads it back exactly."""
        lines = [] if name is None else [f'name = "{name}"']
        for field, (units, what) in _SOIL_TOML.items():
            value = _toml.scalar(getattr(self, field), "soil")
            unit = next(iter(units))
            extra = f", {math.degrees(value):.6g} deg" if unit == "rad" else ""
            lines.append(_toml.line(f"{field}_{unit}" if unit else field, value, what + extra))
        lam = [float(v) for v in np.asarray(self.lam).reshape(-1)]
        lines.append(f"lam = {lam!r}  # exit-angle coefficients: lambda(s) = lam[0] + lam[1] s "
                     "+ ...")
        return _toml.write_text("\n".join(lines) + "\n", path)

    @classmethod
    def from_bekker(cls, kc: float, kphi: float, n: float, *, width: float, c: float, phi: float,
                    rho: float, base: Soil, gravity: float | None = None) -> Soil:
        """A soil from Bekker's pressure–sinkage parameters, the other fields from `base`.

        Bekker's p = (kc/b + kφ)·zⁿ and Reece's p = (c·k'c + ρ·g·b·k'φ)·(z/b)ⁿ (the form this
        library uses, with b its plate dimension: the wheel's width where the contact patch is
        longer than wide) agree at the plate width `width` = b when each term matches:
        k'c = kc·b^(n−1)/c and k'φ = kφ·b^(n−1)/(ρ·g). Where the soil has no cohesion (c = 0)
        but kc ≠ 0, Bekker's cohesive term is folded into k'φ = (kc/b + kφ)·b^(n−1)/(ρ·g),
        exact at that width only (Bekker's kc/b scales with the width, Reece's form does not).

        Args:
            kc: Bekker's cohesive modulus [N/m^(n+1)] (tables give kN/m^(n+1): multiply by
                1000).
            kphi: Bekker's frictional modulus [N/m^(n+2)] (tables: kN/m^(n+2), × 1000).
            n: the sinkage exponent [-].
            width: the plate width b [m] the parameters are converted at (the wheel's
                width).
            c: cohesion [Pa]; phi: internal friction angle [rad]; rho: bulk density [kg/m³].
            base: the soil whose remaining fields (k, a0, a1, λ, c_a, δ, and g unless
                `gravity` is given) the result keeps; Bekker's parameters do not give them.
            gravity: g [m/s²], default `base.gravity`.
        """
        for name, value in (("kc", kc), ("kphi", kphi), ("n", n), ("width", width), ("c", c),
                            ("rho", rho)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value):
                raise InputError(f"Soil.from_bekker: {name} must be a finite number, got "
                                 f"{value!r}.")
        if not isinstance(base, Soil):
            raise InputError("Soil.from_bekker: base must be a terrajax.Soil (the soil whose "
                             "shear, exit-angle and wall fields to keep).")
        if not (width > 0 and n > 0 and rho > 0 and c >= 0 and kphi >= 0):
            raise InputError("Soil.from_bekker: width, n and rho must be positive, c and kphi "
                             "non-negative.")
        g = float(base.gravity) if gravity is None else float(gravity)
        scale = width ** (n - 1.0)
        if c > 0:
            kc_reece, kphi_reece = kc * scale / c, kphi * scale / (rho * g)
        else:
            kc_reece, kphi_reece = 0.0, (kc / width + kphi) * scale / (rho * g)
        return base.replace(kc=kc_reece, kphi=kphi_reece, n=n, c=c, phi=phi, rho=rho,
                            gravity=g)

    def to_bekker(self, width: float) -> tuple:
        """(kc [N/m^(n+1)], kφ [N/m^(n+2)], n [-]): Bekker's parameters that give this soil's
        pressure at plate width `width` [m] term by term (kc = c·k'c·b^(1−n),
        kφ = ρ·g·k'φ·b^(1−n); `from_bekker` is the inverse)."""
        if not (isinstance(width, (int, float)) and width > 0):
            raise InputError(f"Soil.to_bekker: width must be a positive number, got {width!r}.")
        n = float(self.n)
        scale = width ** (1.0 - n)
        return (float(self.c) * float(self.kc) * scale,
                float(self.rho) * float(self.gravity) * float(self.kphi) * scale, n)

    def exit_angle_coefficient(self, slip: ArrayLike):
        """λ(s), the exit-angle coefficient at slip ratio `slip` [-] (docs/model.md §Bottom)."""
        return jnp.polyval(jnp.flip(self.lam, axis=-1), slip)


class Wheel(_Params):
    """A rigid cylindrical wheel.

    - `radius`: wheel radius r [m], > 0.
    - `width`: wheel width b [m], > 0.
    """

    radius: jax.Array = eqx.field(converter=_number("Wheel", "radius"))
    width: jax.Array = eqx.field(converter=_number("Wheel", "width"))

    def __check_init__(self):
        check_range("Wheel", "radius", self.radius, 0.0, low_open=True, unit=" m")
        check_range("Wheel", "width", self.width, 0.0, low_open=True, unit=" m")

    @classmethod
    def el_dorado_2a(cls) -> Wheel:
        """The El-Dorado-II-A wheel: ϕ200 × 100 mm (Table 1, Table 3)."""
        return cls(radius=0.10, width=0.10)

    @classmethod
    def el_dorado_2b(cls) -> Wheel:
        """The El-Dorado-II-B wheel: ϕ208 × 100 mm (Table 4)."""
        return cls(radius=0.104, width=0.10)


class Rover(_Params):
    """A four-wheel rover on a side slope (§2.3, Fig. 3, Table 1 and 4).

    - `wheel`: the (identical) wheels.
    - `mass`: rover mass m [kg], > 0.
    - `lu`, `ld`: distances of the centre of gravity from the uphill and downhill wheels along
      the slope's y axis [m], ≥ 0 (Eq. 3–4).
    - `lh`: height of the centre of gravity along the slope normal [m], ≥ 0.
    - `tread`: lateral distance between left and right wheels [m], > 0.
    - `wheelbase`: distance between front and rear axles [m], > 0.
    - `roll_min`, `roll_max`: the reachable roll ψh range [rad].

    The paper holds `lu`, `ld`, `lh` fixed as the roll changes; that is the default here.
    """

    wheel: Wheel
    mass: jax.Array = eqx.field(converter=_number("Rover", "mass"))
    lu: jax.Array = eqx.field(converter=_number("Rover", "lu"))
    ld: jax.Array = eqx.field(converter=_number("Rover", "ld"))
    lh: jax.Array = eqx.field(converter=_number("Rover", "lh"))
    tread: jax.Array = eqx.field(converter=_number("Rover", "tread"))
    wheelbase: jax.Array = eqx.field(converter=_number("Rover", "wheelbase"))
    roll_min: jax.Array = eqx.field(converter=_number("Rover", "roll_min"))
    roll_max: jax.Array = eqx.field(converter=_number("Rover", "roll_max"))

    def __check_init__(self):
        if not isinstance(self.wheel, Wheel):
            raise InputError(f"Rover.wheel must be a terrajax.Wheel, got "
                             f"{type(self.wheel).__name__}.")
        check_range("Rover", "mass", self.mass, 0.0, low_open=True, unit=" kg")
        for name in ("lu", "ld", "lh"):
            check_range("Rover", name, getattr(self, name), 0.0, unit=" m")
        check_range("Rover", "tread", self.tread, 0.0, low_open=True, unit=" m")
        check_range("Rover", "wheelbase", self.wheelbase, 0.0, low_open=True, unit=" m")
        lo, hi = concrete_or_none(self.roll_min), concrete_or_none(self.roll_max)
        if lo is not None and hi is not None and np.any(lo > hi):
            raise InputError(f"Rover.roll_min = {_fmt(lo)} rad exceeds Rover.roll_max = "
                             f"{_fmt(hi)} rad.")

    @classmethod
    def el_dorado_2a(cls, mass: float = 23.8) -> Rover:
        """El-Dorado-II-A (Table 1): 23.8 kg (33.8 kg loaded), Lu = Ld = 275 mm, Lh = 187 mm,
        tread 550 mm, wheelbase 600 mm, roll 0–20° as in the sandbox campaign (Table 2)."""
        return cls(wheel=Wheel.el_dorado_2a(), mass=mass, lu=0.275, ld=0.275, lh=0.187,
                   tread=0.55, wheelbase=0.60, roll_min=0.0, roll_max=math.radians(20.0))

    @classmethod
    def el_dorado_2b(cls, mass: float = 35.0) -> Rover:
        """El-Dorado-II-B (Table 4): 35 kg, ϕ208 × 100 mm wheels, tread 550 mm, wheelbase
        600 mm, roll about ±31°. The paper gives no COG for II-B: Lu = Ld = 275 mm (half the
        tread) and Lh = 250 mm (a third of its 750 mm height) are assumptions."""
        return cls(wheel=Wheel.el_dorado_2b(), mass=mass, lu=0.275, ld=0.275, lh=0.25,
                   tread=0.55, wheelbase=0.60, roll_min=-math.radians(31.0),
                   roll_max=math.radians(31.0))

    @classmethod
    def from_toml(cls, path: PathLike) -> Rover:
        """The rover in a TOML file (keys: `_ROVER_TOML`, a [wheel] table of `_WHEEL_TOML`;
        format: `terrajax._toml`; presets in terrajax/presets/)."""
        table = _toml.read_table(path)
        wheel_table = table.get("wheel")
        if not isinstance(wheel_table, dict):
            raise InputError(f"{path}: missing table [wheel] (radius_m, width_m).")
        rest = {k: v for k, v in table.items() if k != "wheel"}
        wheel = _toml.construct(path, Wheel,
                                _toml.read_fields(path, wheel_table, _WHEEL_TOML, "wheel."))
        return _toml.construct(path, cls, dict(
            wheel=wheel, **_toml.read_fields(path, rest, _ROVER_TOML, "")))

    def to_toml(self, path: PathLike | None = None, name: str | None = None) -> str:
        """This rover as TOML text (SI units, angles in radians with degrees in a comment);
        written to `path` if given. `Rover.from_toml` reads it back exactly."""
        lines = [] if name is None else [f'name = "{name}"']
        for field, (units, what) in _ROVER_TOML.items():
            value = _toml.scalar(getattr(self, field), "rover")
            unit = "kg" if field == "mass" else ("rad" if units is _ANGLE else "m")
            extra = f", {math.degrees(value):.6g} deg" if unit == "rad" else ""
            lines.append(_toml.line(f"{field}_{unit}", value, what + extra))
        lines += ["", "[wheel]"]
        for field, (_, what) in _WHEEL_TOML.items():
            lines.append(_toml.line(f"{field}_m", _toml.scalar(getattr(self.wheel, field),
                                                                 "rover"), what))
        return _toml.write_text("\n".join(lines) + "\n", path)

    def wheel_loads(self, slope: ArrayLike, gravity: float = 9.81):
        """(Wu, Wd) [N]: the gravity load on each uphill and each downhill wheel (Eq. 3–4)."""
        weight = self.mass * gravity
        denom = 2.0 * (self.lu + self.ld) * jnp.cos(slope)
        uphill = weight * (self.ld * jnp.cos(slope) - self.lh * jnp.sin(slope)) / denom
        downhill = weight * (self.lu * jnp.cos(slope) + self.lh * jnp.sin(slope)) / denom
        return uphill, downhill


#: The rover's TOML keys: field → ({unit suffix: factor to SI}, what it is).
_ROVER_TOML = {
    "mass": ({"kg": 1.0}, "the rover's mass"),
    "lu": (_LENGTH, "the COG's distance from the uphill wheels"),
    "ld": (_LENGTH, "the COG's distance from the downhill wheels"),
    "lh": (_LENGTH, "the COG's height"),
    "tread": (_LENGTH, "the tread"),
    "wheelbase": (_LENGTH, "the wheelbase"),
    "roll_min": (_ANGLE, "the lowest reachable roll"),
    "roll_max": (_ANGLE, "the highest reachable roll"),
}
_WHEEL_TOML = {"radius": (_LENGTH, "the wheel radius"), "width": (_LENGTH, "the wheel width")}
