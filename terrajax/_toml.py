"""The TOML file format of rovers and soils (`Rover.from_toml`, `Soil.to_toml`, ...).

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

This module reads and writes the format; which keys a rover or a soil has, and in which units,
is in the field tables of `_params.py`, the classes' `from_toml` and `to_toml` use them, and
`_presets.py` resolves a preset name or a file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._errors import InputError

__all__ = ["read_table", "number", "read_fields", "construct", "scalar", "line", "write_text",
           "MAX_TOML_BYTES"]

#: Keys every file may carry (strings, ignored).
_IGNORED = ("name", "description")
#: A rover or soil file larger than this is not one (they are a few hundred bytes).
MAX_TOML_BYTES = 1024 * 1024


def read_table(path):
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


def number(path, key, value):
    """`value` as a float (an InputError naming the file and the key where it is not a finite
    number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{path}: key '{key}' must be a number, got {value!r}.")
    if not math.isfinite(value):
        raise InputError(f"{path}: key '{key}' must be a finite number, got {value!r}.")
    return float(value)


def read_fields(path, table, spec, where, optional=()):
    """SI values of the fields in `spec` (field → ({unit suffix: factor to SI}, what it is))
    from the unit-suffixed keys of `table`; `where` prefixes the keys in messages."""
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
        values[field] = number(path, where + key, value) * spec[field][0][unit]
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


def construct(path, cls, values):
    """`cls(**values)`, its refusal prefixed with the file."""
    try:
        return cls(**values)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def scalar(value, owner):
    """A one-object value as a float (an InputError for a batch)."""
    arr = np.asarray(value)
    if arr.ndim != 0:
        raise InputError(f"to_toml writes one {owner}, not a batch of shape {arr.shape}.")
    return float(arr)


def line(key, value, comment):
    """One `key = value  # comment` line (repr keeps every digit)."""
    return f"{key} = {value!r}  # {comment}"


def write_text(text, path):
    """`text`, written atomically to `path` first where a path is given."""
    if path is not None:
        from ._io import atomic_write_text

        atomic_write_text(path, text)
    return text
