"""Rovers and soils as TOML files (`Rover.from_toml`, `Soil.to_toml`, ...).

Every key carries its unit, as the log columns do: `mass_kg`, `tread_m` or `tread_mm`,
`phi_deg` or `phi_rad`, `c_pa`. A rover file:

    mass_kg = 23.8          # the rover's mass (a log's `mass_kg` replaces it per run)
    lu_m = 0.275            # COG from the uphill wheels, along the slope's y axis
    ld_m = 0.275            # COG from the downhill wheels
    lh_m = 0.187            # COG height along the slope normal
    tread_m = 0.55          # lateral distance between left and right wheels
    wheelbase_m = 0.6       # distance between the axles
    roll_min_deg = 0.0      # the reachable roll range
    roll_max_deg = 20.0

    [wheel]
    radius_m = 0.1
    width_m = 0.1

A soil file: `c_pa`, `phi_deg`, `rho_kg_m3`, `kc`, `kphi`, `n`, `a0`, `a1`, `k_m`, `ca_pa`,
`delta_deg`, `lam` (the λ(s) coefficients, a list) and optionally `gravity_m_s2` (9.81).
Every key is required except `gravity_m_s2`; an unknown key, a key in a unit not listed, a
value that is not a number or a value the constructor refuses stops the reading with one
sentence naming the file and the key. `name` and `description` (strings) are allowed and
ignored. `to_toml` writes angles in radians (with degrees in a comment), so that reading the
file back gives exactly the same values.

Interface: `rover_from_toml`, `soil_from_toml`, `rover_to_toml`, `soil_to_toml`, `load_rover`,
`load_soil` (a preset name or a file), `ROVER_PRESETS`, `SOIL_PRESETS`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._errors import InputError
from ._params import Rover, Soil, Wheel

__all__ = ["rover_from_toml", "soil_from_toml", "rover_to_toml", "soil_to_toml", "load_rover",
           "load_soil", "ROVER_PRESETS", "SOIL_PRESETS"]

ROVER_PRESETS = {"el_dorado_2a": Rover.el_dorado_2a, "el_dorado_2b": Rover.el_dorado_2b}
SOIL_PRESETS = {"toyoura": Soil.toyoura, "cohesive_sand": Soil.cohesive_sand,
                "regolith_simulant": Soil.regolith_simulant}

_LENGTH = {"m": 1.0, "mm": 1e-3}
_ANGLE = {"rad": 1.0, "deg": math.pi / 180}
#: field → (units with their factor to SI, what it is); "" is a dimensionless key.
_ROVER_KEYS = {
    "mass": ({"kg": 1.0}, "the rover's mass"),
    "lu": (_LENGTH, "the COG's distance from the uphill wheels"),
    "ld": (_LENGTH, "the COG's distance from the downhill wheels"),
    "lh": (_LENGTH, "the COG's height"),
    "tread": (_LENGTH, "the tread"),
    "wheelbase": (_LENGTH, "the wheelbase"),
    "roll_min": (_ANGLE, "the lowest reachable roll"),
    "roll_max": (_ANGLE, "the highest reachable roll"),
}
_WHEEL_KEYS = {"radius": (_LENGTH, "the wheel radius"), "width": (_LENGTH, "the wheel width")}
_SOIL_KEYS = {
    "c": ({"pa": 1.0, "kpa": 1e3}, "the cohesion"),
    "phi": (_ANGLE, "the internal friction angle"),
    "rho": ({"kg_m3": 1.0}, "the bulk density"),
    "kc": ({"": 1.0}, "the cohesive Reece modulus"),
    "kphi": ({"": 1.0}, "the frictional Reece modulus"),
    "n": ({"": 1.0}, "the sinkage exponent"),
    "a0": ({"": 1.0}, "the maximum-stress angle's a0"),
    "a1": ({"": 1.0}, "the maximum-stress angle's a1"),
    "k": (_LENGTH, "the shear deformation modulus"),
    "ca": ({"pa": 1.0, "kpa": 1e3}, "the wall-soil adhesion"),
    "delta": (_ANGLE, "the wall-soil friction angle"),
    "gravity": ({"m_s2": 1.0}, "the gravitational acceleration"),
}
_IGNORED = ("name", "description")
#: A rover or soil file larger than this is not one (they are a few hundred bytes).
MAX_TOML_BYTES = 1024 * 1024


def _read(path):
    """The TOML table in `path` (an InputError naming the file where it cannot be read)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        raise InputError(f"{path}: reading TOML files needs Python 3.11 or later (tomllib)."
                         ) from None
    path = Path(path)
    if not path.is_file():
        what = ("is a folder, not a TOML file" if path.is_dir() else
                "is not a regular file (a pipe or a device?)" if path.exists() else
                "no such file")
        raise InputError(f"{path}: {what}.")
    if path.stat().st_size > MAX_TOML_BYTES:
        raise InputError(f"{path}: is larger than {MAX_TOML_BYTES // 1024} kB: not a rover or "
                         "soil file.")
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc}).") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot be read ({exc}).") from None


def _number(path, key, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{path}: key '{key}' must be a number, got {value!r}.")
    if not math.isfinite(value):
        raise InputError(f"{path}: key '{key}' must be a finite number, got {value!r}.")
    return float(value)


def _fields(path, table, spec, where, optional=()):
    """SI values of the fields in `spec` from the unit-suffixed keys of `table`."""
    values, seen = {}, set()
    for key, value in table.items():
        if key in _IGNORED and where == "":
            continue
        field, unit = _split(key, spec)
        if field is None:
            known = ", ".join(_keys_of(spec))
            base = next((f for f in spec if key == f or key.startswith(f + "_")), None)
            hint = (f" (wrong unit for {spec[base][1]}: use one of "
                    f"{', '.join(_keys_of({base: spec[base]}))})") if base else ""
            raise InputError(f"{path}: unknown key '{where}{key}'{hint}; the keys are "
                             f"{known}.")
        if field in seen:
            raise InputError(f"{path}: {spec[field][1]} is given twice (key '{where}{key}').")
        seen.add(field)
        values[field] = _number(path, where + key, value) * spec[field][0][unit]
    for field, (_, what) in spec.items():
        if field not in values and field not in optional:
            key = _keys_of({field: spec[field]})[0]
            raise InputError(f"{path}: missing key '{where}{key}' ({what}).")
    return values


def _split(key, spec):
    """(field, unit) of a unit-suffixed key, or (None, None)."""
    for field, (units, _) in spec.items():
        for unit in units:
            if key == (f"{field}_{unit}" if unit else field):
                return field, unit
    return None, None


def _keys_of(spec):
    return [f"{f}_{u}" if u else f for f, (units, _) in spec.items() for u in units]


def _construct(path, cls, values):
    try:
        return cls(**values)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def rover_from_toml(path) -> Rover:
    """The `Rover` in the TOML file `path` (format in this module's docstring)."""
    table = _read(path)
    wheel_table = table.get("wheel")
    if not isinstance(wheel_table, dict):
        raise InputError(f"{path}: missing table [wheel] (radius_m, width_m).")
    rest = {k: v for k, v in table.items() if k != "wheel"}
    wheel = _construct(path, Wheel, _fields(path, wheel_table, _WHEEL_KEYS, "wheel."))
    return _construct(path, Rover, dict(wheel=wheel, **_fields(path, rest, _ROVER_KEYS, "")))


def soil_from_toml(path) -> Soil:
    """The `Soil` in the TOML file `path` (format in this module's docstring)."""
    table = _read(path)
    lam = table.get("lam")
    if lam is None:
        raise InputError(f"{path}: missing key 'lam' (the exit-angle coefficients λ(s) = "
                         "lam[0] + lam[1]·s + ..., a list such as [0.8151, -1.9494, 2.1033]).")
    if not isinstance(lam, list) or not lam:
        raise InputError(f"{path}: key 'lam' must be a list of numbers, got {lam!r}.")
    lam = tuple(_number(path, "lam", v) for v in lam)
    rest = {k: v for k, v in table.items() if k != "lam"}
    values = _fields(path, rest, _SOIL_KEYS, "", optional=("gravity",))
    return _construct(path, Soil, dict(lam=lam, **values))


def _scalar(value, owner):
    arr = np.asarray(value)
    if arr.ndim != 0:
        raise InputError(f"to_toml writes one {owner}, not a batch of shape {arr.shape}.")
    return float(arr)


def _line(key, value, comment):
    return f"{key} = {value!r}  # {comment}"


def rover_to_toml(rover: Rover, name=None) -> str:
    """The TOML text of `rover` (SI units, angles in radians with degrees in a comment)."""
    lines = [] if name is None else [f'name = "{name}"']
    for field, (units, what) in _ROVER_KEYS.items():
        value = _scalar(getattr(rover, field), "rover")
        unit = "kg" if field == "mass" else ("rad" if units is _ANGLE else "m")
        extra = f", {math.degrees(value):.6g} deg" if unit == "rad" else ""
        lines.append(_line(f"{field}_{unit}", value, what + extra))
    lines += ["", "[wheel]"]
    for field, (_, what) in _WHEEL_KEYS.items():
        lines.append(_line(f"{field}_m", _scalar(getattr(rover.wheel, field), "rover"), what))
    return "\n".join(lines) + "\n"


def soil_to_toml(soil: Soil, name=None) -> str:
    """The TOML text of `soil` (SI units, angles in radians with degrees in a comment)."""
    lines = [] if name is None else [f'name = "{name}"']
    for field, (units, what) in _SOIL_KEYS.items():
        value = _scalar(getattr(soil, field), "soil")
        unit = next(iter(units))
        extra = f", {math.degrees(value):.6g} deg" if unit == "rad" else ""
        key = f"{field}_{unit}" if unit else field
        lines.append(_line(key, value, what + extra))
    lam = [float(v) for v in np.asarray(soil.lam).reshape(-1)]
    lines.append(f"lam = {lam!r}  # exit-angle coefficients: lambda(s) = lam[0] + lam[1] s + ...")
    return "\n".join(lines) + "\n"


def file_name_of(spec, base=None):
    """The `name` a rover or soil TOML file gives itself (its file name where it gives none),
    or None for a preset."""
    if spec in ROVER_PRESETS or spec in SOIL_PRESETS:
        return None
    path = _resolve(spec, base, "rover or soil", {**ROVER_PRESETS, **SOIL_PRESETS})
    name = _read(path).get("name")
    return name.strip() if isinstance(name, str) and name.strip() else path.name


def load_rover(spec, base=None) -> Rover:
    """A rover from a preset name (`ROVER_PRESETS`) or a TOML file (relative to `base`)."""
    if spec in ROVER_PRESETS:
        return ROVER_PRESETS[spec]()
    return rover_from_toml(_resolve(spec, base, "rover", ROVER_PRESETS))


def load_soil(spec, base=None) -> Soil:
    """A soil from a preset name (`SOIL_PRESETS`) or a TOML file (relative to `base`)."""
    if spec in SOIL_PRESETS:
        return SOIL_PRESETS[spec]()
    return soil_from_toml(_resolve(spec, base, "soil", SOIL_PRESETS))


def _resolve(spec, base, what, presets):
    path = Path(spec)
    if base is not None and not path.is_absolute():
        path = Path(base) / path
    if not path.suffix and not path.exists():
        raise InputError(f"unknown {what} '{spec}': name a preset ({', '.join(presets)}) or a "
                         f"TOML file.")
    return path
