"""Tables of steady-state results: one row per run, or per condition with its replicates'
count and standard deviations, for the test bed or the rover.

The format (documented in `data/README.md`): a CSV file whose first line is
`# terrajax table v1`, then `# key: value` metadata, a header row and one row per run or
condition. `# kind: testbed` or `# kind: rover` says what it holds.

- Test bed columns: `slip`, `load_<N|kN>` (the vertical load), and the measured
  `drawbar_pull_<N|kN>`, `side_force_<N|kN>`, `sinkage_<m|cm|mm>`, `torque_<Nm|kNm>` (any
  subset, at least one); `slip_angle_deg`, `contact_angle_deg`, `slope_deg`,
  `wheel_radius_m`, `wheel_width_m` per row or as metadata for every row.
- Rover columns: `mass_kg`, `slope_deg`, `roll_deg`, `slip`, `slip_angle_deg`; `rover:` and
  `soil:` metadata as in the logs.
- Either kind: `run_id` and `condition` (text; rows of one condition are replicates), `n`
  (the replicates a row averages, default 1).
- Each measured value's uncertainty: a column `<name>_se` (the value's standard error) or
  `<name>_sd` (the standard deviation of the `n` replicates: SE = SD/√n, estimated with
  n − 1 degrees of freedom), else a metadata line `# <name>_sd: value` (an instrument's
  standard deviation of one measurement). A measured value without any is refused. The
  inputs (`slip`, `load`) may have `_se`/`_sd` too (default 0).
- An empty cell (or `nan`) leaves out that row's value only; a row without the model's
  inputs is refused.

Every problem raises `LogError` (the logs' error) with the file, the line and a sentence.
"""

from __future__ import annotations

import math
from pathlib import Path

from ._logs import (
    ANGLE_UNITS,
    LENGTH_UNITS,
    MAX_COLUMNS,
    MAX_LOG_BYTES,
    Campaign,
    LogError,
    RunSlip,
)
from ._testbed import TestbedCampaign, TestbedRun
from ._typing import PathLike

__all__ = ["read_table", "is_table", "TABLE_SIGNATURE"]

TABLE_SIGNATURE = "# terrajax table v1"
_FORCE = {"N": 1.0, "kN": 1000.0}
_TORQUE = {"Nm": 1.0, "kNm": 1000.0}
_ANGLE = {"deg": ANGLE_UNITS["deg"]}
_NONE = {"": 1.0}
#: Each kind's columns: field → (column prefix, unit table or None for unitless,
#: 'input' | 'measured' | 'setup', plausible range in SI or None).
_COLUMNS = {
    "testbed": {
        "slip": ("slip", None, "input", (-0.5, 0.95)),
        "load": ("load_", _FORCE, "input", (0.0, 1e6)),
        "drawbar_pull": ("drawbar_pull_", _FORCE, "measured", (-1e6, 1e6)),
        "side_force": ("side_force_", _FORCE, "measured", (-1e6, 1e6)),
        "sinkage": ("sinkage_", LENGTH_UNITS, "measured", (0.0, 2.0)),
        "torque": ("torque_", _TORQUE, "measured", (-1e6, 1e6)),
        "slip_angle": ("slip_angle_", _ANGLE, "setup", (-math.radians(60), math.radians(60))),
        "contact_angle": ("contact_angle_", _ANGLE, "setup",
                          (-math.radians(45), math.radians(45))),
        "slope": ("slope_", _ANGLE, "setup", (-math.radians(45), math.radians(45))),
        "wheel_radius": ("wheel_radius_", {"m": 1.0}, "setup", (0.0, 2.0)),
        "wheel_width": ("wheel_width_", {"m": 1.0}, "setup", (0.0, 2.0)),
    },
    "rover": {
        "mass": ("mass_", {"kg": 1.0}, "setup", (0.0, 1000.0)),
        "slope": ("slope_", _ANGLE, "setup", (-math.radians(60), math.radians(60))),
        "roll": ("roll_", _ANGLE, "setup", (-math.radians(60), math.radians(60))),
        "slip": ("slip", None, "measured", (-0.5, 0.95)),
        "slip_angle": ("slip_angle_", _ANGLE, "measured", (-math.radians(60), math.radians(60))),
    },
}
_TEXT = ("run_id", "condition")


def is_table(path) -> bool:
    """Whether the file at `path` is a terrajax table (its first line is
    `TABLE_SIGNATURE`). Never raises."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as handle:
            return handle.readline(200).strip().lower() == TABLE_SIGNATURE
    except OSError:
        return False


def _lines(path):
    """(metadata {key: (value, line)}, header [names], header line, rows [(line, cells)])."""
    path = Path(path)
    if path.stat().st_size > MAX_LOG_BYTES:
        raise LogError(path, None, f"is larger than {MAX_LOG_BYTES // 2**20} MB: not a table.")
    try:
        raw = path.read_bytes()
        text = raw.decode("utf-8-sig")
    except OSError as exc:
        raise LogError(path, None, f"cannot be read ({exc.strerror}).") from None
    except UnicodeDecodeError:
        raise LogError(path, None, "is not UTF-8 text.") from None
    metadata, header, header_line, rows = {}, None, None, []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped[1:].strip()
            if header is None and ":" in body:
                key, value = (p.strip() for p in body.split(":", 1))
                if key.lower() in metadata:
                    raise LogError(path, number, f"metadata '{key}' is given twice.")
                metadata[key.lower()] = (value, number)
            continue
        if stripped.count(",") >= MAX_COLUMNS:
            raise LogError(path, number, f"has more than {MAX_COLUMNS} columns: not a table.")
        cells = [c.strip() for c in stripped.split(",")]
        if header is None:
            if len(cells) < 2:
                raise LogError(path, number, "the header must be comma-separated.")
            header, header_line = cells, number
            counts = {}
            for c in header:
                counts[c] = counts.get(c, 0) + 1
            twice = sorted(c for c, k in counts.items() if k > 1)
            if twice:
                raise LogError(path, number, f"column '{twice[0]}' appears twice.")
            continue
        if len(cells) != len(header):
            raise LogError(path, number, f"has {len(cells)} fields, the header has "
                                         f"{len(header)}.")
        rows.append((number, cells))
    if header is None:
        raise LogError(path, None, "has no header row.")
    if not rows:
        raise LogError(path, header_line, "has a header but no rows.")
    return metadata, header, header_line, rows


def _number(path, line, text, what):
    """A cell or metadata value as a float (NaN for an empty cell or 'nan')."""
    if text == "" or text.lower() == "nan":
        return math.nan
    try:
        value = float(text)
    except ValueError:
        raise LogError(path, line, f"{what}: '{text[:20]}' is not a number.") from None
    if not math.isfinite(value):
        raise LogError(path, line, f"{what}: '{text[:20]}' is not a finite number.")
    return value


def _column(header, prefix, units, path, line):
    """(index, factor to SI, name) of the column for `prefix`, or (None, None, None)."""
    for i, name in enumerate(header):
        if units is None:
            if name == prefix:
                return i, 1.0, name
        elif name.startswith(prefix) and name[len(prefix):] in units:
            return i, units[name[len(prefix):]], name
        elif name.startswith(prefix) and not name.endswith(("_se", "_sd")) and \
                name[len(prefix):] not in units:
            raise LogError(path, line, f"column '{name}': unknown unit "
                                       f"'{name[len(prefix):]}' (use one of "
                                       f"{', '.join(units)}).")
    return None, None, None


def read_table(path: PathLike):
    """Read a table of steady-state results: a `TestbedCampaign` (kind testbed) or a
    `Campaign` (kind rover), one run per row (a row of `n` replicates is one run whose value
    is their mean and whose SE is SD/√n). Each run's `path` is 'file:line'."""
    path = Path(path)
    if not path.is_file():
        raise LogError(path, None, "is not a regular file.")
    if not is_table(path):
        raise LogError(path, 1, f"is not a terrajax table (its first line must be "
                                f"'{TABLE_SIGNATURE}').")
    metadata, header, header_line, rows = _lines(path)
    kind = metadata.get("kind", ("", None))[0].lower()
    if kind not in _COLUMNS:
        raise LogError(path, metadata.get("kind", (None, None))[1],
                       "needs '# kind: testbed' or '# kind: rover'.")
    spec = _COLUMNS[kind]
    columns = {f: _column(header, prefix, units, path, header_line)
               for f, (prefix, units, _, _) in spec.items()}
    known = {c for i, _, c in columns.values() if i is not None} | set(_TEXT) | {"n"}
    known |= {f"{c}_{s}" for c in list(known) for s in ("se", "sd")}
    unknown = [c for c in header if c not in known]
    if unknown:
        raise LogError(path, header_line, f"column '{unknown[0]}' is not one this table kind "
                                          f"({kind}) knows.")
    measured = [f for f, (_, _, role, _) in spec.items() if role == "measured"]
    if not any(columns[f][0] is not None for f in measured):
        raise LogError(path, header_line, f"has none of the measured columns "
                                          f"({', '.join(spec[f][0] for f in measured)}...).")
    runs = []
    index = {name: i for i, name in enumerate(header)}
    for line, cells in rows:
        runs.append(_row(path, line, cells, index, columns, spec, metadata, kind))
    if kind == "testbed":
        return TestbedCampaign(runs=tuple(runs))
    return Campaign(runs=tuple(runs))


def _row(path, line, cells, index, columns, spec, metadata, kind):
    """One row as a `TestbedRun` or `RunSlip`."""
    n_text = cells[index["n"]] if "n" in index else ""
    n = 1 if n_text == "" else _number(path, line, n_text, "n")
    if not (n >= 1 and float(n).is_integer()):
        raise LogError(path, line, f"n must be a whole number ≥ 1, got {n_text!r}.")
    n = int(n)
    values, errors, dofs = {}, {}, {}
    for field, (prefix, _, role, plausible) in spec.items():
        i, factor, name = columns[field]
        if i is None:  # a setup value may come from the metadata
            unit = next(iter(spec[field][1]))
            meta_key = f"{prefix}{unit}".lower()
            if role == "setup" and meta_key in metadata:
                text, meta_line = metadata[meta_key]
                value = _number(path, meta_line, text, meta_key) * spec[field][1][unit]
            else:
                value = math.nan
        else:
            value = _number(path, line, cells[i], name) * factor
        if math.isfinite(value) and plausible is not None and \
                not plausible[0] <= value <= plausible[1]:
            raise LogError(path, line, f"{name or field} = {value:g} (SI) is outside the "
                                       f"plausible range [{plausible[0]:g}, {plausible[1]:g}].")
        if role in ("input", "setup") and not math.isfinite(value):
            hint = "; give a column or a metadata line" if role == "setup" else ""
            raise LogError(path, line, f"has no {field.replace('_', ' ')} (the model needs "
                                       f"it{hint}).")
        values[field] = value
        if role == "setup":
            continue
        errors[field], dof = _uncertainty(path, line, cells, index, name, factor, metadata,
                                          n, role, math.isfinite(value))
        if math.isfinite(dof):  # an SE from the replicates' SD; the others are known
            dofs[field] = dof
    label = cells[index["condition"]] if "condition" in index else ""
    run_id = cells[index["run_id"]] if "run_id" in index and cells[index["run_id"]] else \
        f"row {line}"
    where = f"{path}:{line}"
    meta = {k: v for k, (v, _) in metadata.items()}
    if kind == "testbed":
        return TestbedRun(
            path=where, run_id=run_id, wheel_radius=values["wheel_radius"],
            wheel_width=values["wheel_width"], slip_angle=values["slip_angle"],
            contact_angle=values["contact_angle"], slope=values["slope"],
            slip=values["slip"], slip_se=errors["slip"], load=values["load"],
            load_se=errors["load"], drawbar_pull=values["drawbar_pull"],
            drawbar_pull_se=errors["drawbar_pull"], side_force=values["side_force"],
            side_force_se=errors["side_force"], sinkage=values["sinkage"],
            sinkage_se=errors["sinkage"], torque=values["torque"], torque_se=errors["torque"],
            condition=label, window=(math.nan, math.nan), samples=n, metadata=meta,
            se_dof=dofs)
    radius = metadata.get("wheel_radius_m", (None, None))[0]
    return RunSlip(
        path=where, run_id=run_id, mass=values["mass"], slope=values["slope"],
        roll=values["roll"],
        wheel_radius=math.nan if radius is None else _number(path, None, radius,
                                                             "wheel_radius_m"),
        slip=values["slip"], slip_se=errors["slip"], slip_angle=values["slip_angle"],
        slip_angle_se=errors["slip_angle"], vx=math.nan, vy=math.nan, vx_se=math.nan,
        vy_se=math.nan, wheel_speed=math.nan, wheel_speed_se=math.nan,
        window=(math.nan, math.nan), samples=n, metadata=meta, se_dof=dofs)


def _uncertainty(path, line, cells, index, name, factor, metadata, n, role, present):
    """(standard error in SI, its degrees of freedom (inf: known)) of a row's value `name`."""
    if name is None or not present:
        return math.nan, math.inf
    for suffix in ("se", "sd"):
        column = f"{name}_{suffix}"
        if column in index and cells[index[column]] not in ("", "nan"):
            value = _number(path, line, cells[index[column]], column) * factor
            if value < 0:
                raise LogError(path, line, f"{column} must not be negative.")
            if suffix == "se":
                return value, math.inf
            return value / math.sqrt(n), (n - 1 if n > 1 else math.inf)
    key = f"{name}_sd".lower()
    if key in metadata:
        text, meta_line = metadata[key]
        value = _number(path, meta_line, text, key) * factor
        if not value >= 0:
            raise LogError(path, meta_line, f"{key} must be a non-negative number.")
        return value / math.sqrt(n), math.inf
    if role == "input":
        return 0.0, math.inf
    raise LogError(path, line, f"{name} has no uncertainty: add a column {name}_se or "
                               f"{name}_sd, or a line '# {name}_sd: value' (an instrument's "
                               "standard deviation).")

