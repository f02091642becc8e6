"""Sandbox logs: read, validate, and measure slip from trajectories (Eq. 1–2).

The format (documented in `data/README.md`): one CSV file per run, `#` metadata lines
`# key: value` at the top, then a header row and numeric rows. Units are part of the column
names (`time_s`, `x_m`, `y_mm`, `omega_fl_rad_s`, `omega_fl_rpm`, ...). Columns may come in any
order and extra columns are ignored; blank lines and further `#` comment lines are skipped.

Every problem raises `LogError` with the file, the line and a sentence saying what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._errors import InputError
from ._typing import PathLike

__all__ = ["LogError", "RunSlip", "read_log", "read_campaign", "Campaign"]

OPTIONAL_METADATA = ("rover", "soil", "run_id", "date", "generator")
WHEELS = ("fl", "fr", "rl", "rr")
MIN_SAMPLES = 20
#: A log's header with more columns than this is refused (a log has about ten).
MAX_COLUMNS = 1000
#: A log file larger than this is refused before it is read.
MAX_LOG_BYTES = 512 * 2**20
#: The required metadata: (lowest excluded, highest allowed) value of each.
PLAUSIBLE_METADATA = {"mass_kg": (0.0, 1000.0), "slope_deg": (-60.0, 60.0),
                      "roll_deg": (-60.0, 60.0), "wheel_radius_m": (0.0, 2.0)}
#: The slip ratio and slip angle [rad] a driving rover can show; outside, a log is refused.
SLIP_RANGE = (-0.5, 0.95)
SLIP_ANGLE_MAX = math.radians(60.0)

LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
TIME_UNITS = {"s": 1.0, "ms": 0.001}
ANGLE_UNITS = {"deg": math.pi / 180, "rad": 1.0}
ANGULAR_SPEED_UNITS = {"rad_s": 1.0, "deg_s": math.pi / 180, "rpm": 2 * math.pi / 60}


class LogError(InputError):
    """A malformed sandbox log: `path`, `line` (1-based, or None) and `reason`."""

    def __init__(self, path, line, reason):
        self.path, self.line, self.reason = str(path), line, reason
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class RunSlip:
    """Slip measured from one run (steady part), with standard errors.

    Fields: `path`, `run_id`, `mass` [kg], `slope` [rad], `roll` [rad], `wheel_radius` [m],
    `slip` [-] and `slip_se`, `slip_angle` [rad] and `slip_angle_se`, `vx`, `vy` [m/s] with
    `vx_se`, `vy_se`, `wheel_speed` rω [m/s] with `wheel_speed_se`, `window` (t0, t1) [s] of
    the steady part, `samples` used, and the metadata dict.
    """

    path: str
    run_id: str
    mass: float
    slope: float
    roll: float
    wheel_radius: float
    slip: float
    slip_se: float
    slip_angle: float
    slip_angle_se: float
    vx: float
    vy: float
    vx_se: float
    vy_se: float
    wheel_speed: float
    wheel_speed_se: float
    window: tuple
    samples: int
    metadata: dict = field(default_factory=dict)
    #: degrees of freedom of a field's standard error where it was estimated from replicates
    #: (a table's SD column); a field not named has a known SE
    se_dof: dict = field(default_factory=dict)


def _unit_of(name, prefix, table, path, line):
    unit = name[len(prefix):]
    if unit not in table:
        raise LogError(path, line, f"column '{name}' has unknown unit '{unit}' (expected one "
                                   f"of {', '.join(table)}).")
    return table[unit]


def parse_log(path) -> tuple[Path, dict, list, int, np.ndarray, np.ndarray]:
    """(path, metadata, header, the header's line number, the rows (n, columns), each row's
    line number (n,)) of a CSV log, or `LogError` with the file, the line and what is wrong."""
    path = Path(path)
    if not path.is_file():  # a FIFO or device would block or never end
        raise LogError(path, None, "is not a regular file.")
    size = path.stat().st_size
    if size > MAX_LOG_BYTES:
        raise LogError(path, None, f"is {size / 2**20:.0f} MB, more than a log can be "
                                   f"({MAX_LOG_BYTES // 2**20} MB: a day at 1 kHz); not read.")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise LogError(path, None, f"cannot be read ({exc.strerror}).") from None
    if b"\x00" in raw:
        raise LogError(path, None, "is a binary file, not a CSV sandbox log.")
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark is accepted
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise LogError(path, line, "is not UTF-8 text (binary junk?).") from None
    lines = text.splitlines()
    metadata: dict = {}
    seen: dict = {}
    header: list | None = None
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped[1:].strip()
            if ":" in body:
                key, value = body.split(":", 1)
                key = key.strip().lower()
                if key in seen:
                    raise LogError(path, number, f"metadata '{key}' is given twice (lines "
                                                 f"{seen[key]} and {number}).")
                seen[key] = number
                metadata[key] = value.strip()
            continue
        header, header_line = _header(path, number, stripped), number
        break
    if header is None:
        raise LogError(path, None, "has no header row (an empty file or metadata only).")
    found = _plain_rows(lines[header_line:], len(header))
    data, numbers = found if found is not None else _checked_rows(path, lines, header_line,
                                                                  len(header))
    if not len(data):
        raise LogError(path, header_line, "has a header but no data rows.")
    return path, metadata, header, header_line, data, numbers + header_line + 1


def _header(path, number, stripped):
    """The column names of header line `number`, checked."""
    if "," not in stripped:
        delim = ";" if ";" in stripped else ("\t" if "\t" in stripped else None)
        hint = f" (found '{delim}' instead)" if delim else ""
        raise LogError(path, number, f"the header must be comma-separated{hint}.")
    if stripped.count(",") >= MAX_COLUMNS:
        raise LogError(path, number, f"the header has more than {MAX_COLUMNS} "
                                     "columns: not a log.")
    header = [c.strip() for c in stripped.split(",")]
    seen_columns: set = set()
    repeated: set = set()
    for c in header:  # one pass: a header of millions of commas stays linear
        (repeated if c in seen_columns else seen_columns).add(c)
    if repeated:
        raise LogError(path, number, f"column '{sorted(repeated)[0]}' appears twice.")
    return header


def _plain_rows(body, columns):
    """The rows after the header as one array (n, columns) and their offsets (n,) where every
    line is a row of `columns` finite numbers (a log as written by a logger), in one pass of
    NumPy; None for anything else (blank or comment lines, a broken row), which
    `_checked_rows` then reads line by line and names."""
    while body and not body[-1].strip():
        body = body[:-1]  # blank lines at the end
    if not body:
        return None
    block = "\n".join(body)
    if "#" in block:
        return None
    code = np.frombuffer(block.encode("utf-8"), np.uint8)
    commas = np.flatnonzero(code == ord(","))
    before_end = np.searchsorted(commas, np.flatnonzero(code == ord("\n")))
    per_line = np.diff(before_end, prepend=0, append=len(commas))  # commas on each line
    if np.any(per_line != columns - 1):
        return None
    try:
        values = np.array(block.replace("\n", ",").split(","), dtype=float)
    except ValueError:
        return None
    if not np.all(np.isfinite(values)):
        return None
    return values.reshape(len(body), columns), np.arange(len(body))


def _checked_rows(path, lines, header_line, columns):
    """The rows after the header line (1-based `header_line`), each checked; blank and `#`
    lines skipped. Returns (rows (n, columns), their offsets after the header (n,))."""
    rows, numbers = [], []
    for number in range(header_line + 1, len(lines) + 1):
        stripped = lines[number - 1].strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.count(",") + 1  # counted before splitting: a huge row stays cheap
        if fields != columns:
            raise LogError(path, number, f"has {fields} fields, the header has "
                                         f"{columns} (wrong delimiter or a broken row?).")
        cells = stripped.split(",")
        try:
            values = [float(c) for c in cells]  # float() ignores surrounding blanks
        except ValueError:
            cells = [c.strip() for c in cells]
            bad = next((c for c in cells if c and not _is_float(c)), None)
            if bad is not None:
                raise LogError(path, number, f"value '{bad[:20]}' is not a number.") from None
            raise LogError(path, number, "has an empty, NaN or infinite value.") from None
        # one sum tells the finite rows (all of them, in a log) from the rest
        if not math.isfinite(sum(values)) and not all(math.isfinite(v) for v in values):
            raise LogError(path, number, "has an empty, NaN or infinite value.")
        rows.append(values)
        numbers.append(number - header_line - 1)
    return np.array(rows, dtype=float).reshape(len(rows), columns), np.array(numbers, int)


def _is_float(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def find_column(header, prefix, table, path, line, required=True):
    matches = [i for i, name in enumerate(header) if name.startswith(prefix)]
    if not matches:
        if required:
            raise LogError(path, line, f"is missing a '{prefix}<unit>' column.")
        return None, None
    if len(matches) > 1:
        raise LogError(path, line, f"has two '{prefix}<unit>' columns ("
                                   f"{', '.join(header[i] for i in matches)}).")
    i = matches[0]
    return i, _unit_of(header[i], prefix, table, path, line)


def read_log(path: PathLike) -> RunSlip:
    """Read one sandbox log and measure its slip ratio and slip angle (Eq. 1–2).

    Steady part (the documented rule): the samples where the mean wheel speed is at least
    90 % of its median, with the first 20 % of that span dropped as the start-up transient (the
    rover's sideslip settles after the wheels reach speed) and the last 5 % as the stop.
    Velocities vx, vy are least-squares slopes of x(t), y(t) over that window with their
    standard errors; rω is the least-squares slope of r times the integrated encoder angle;
    s = 1 − vx/(rω), β = atan(vy/vx), with standard errors by the delta method.
    """
    path, metadata, header, header_line, data, lines = parse_log(path)
    meta_values = metadata_values(path, metadata, PLAUSIBLE_METADATA)
    t, x, y, omega = _series(path, header, header_line, data, lines)
    mean_speed = np.mean(omega, axis=1)
    window, (t0, t1) = steady_part(path, t, mean_speed)
    tw = t[window]
    vx, vx_se = least_squares_slope(tw, x[window])
    vy, vy_se = least_squares_slope(tw, y[window])
    r = meta_values["wheel_radius_m"]
    # rω from the slope of the integrated encoder angle: quantised counts telescope, so this is
    # far more precise than the scatter of the per-sample speeds suggests.
    travelled = r * np.concatenate([[0.0], np.cumsum(0.5 * (mean_speed[1:] + mean_speed[:-1])
                                                     * np.diff(t))])
    wheel_speed, wheel_speed_se = least_squares_slope(tw, travelled[window])
    if vx <= 0:
        raise LogError(path, None, "the rover does not move forward in the steady part "
                                   f"(vx = {vx:.3g} m/s).")
    _check_wheels(path, omega[window])
    slip = 1.0 - vx / wheel_speed
    slip_se = math.hypot(vx_se / wheel_speed, vx * wheel_speed_se / wheel_speed**2)
    slip_angle = math.atan2(vy, vx)
    if not (SLIP_RANGE[0] <= slip <= SLIP_RANGE[1]) or abs(slip_angle) > SLIP_ANGLE_MAX:
        raise LogError(path, None, f"the measured slip ratio {slip:.3g} and slip angle "
                                   f"{math.degrees(slip_angle):.3g}° are outside what a driving "
                                   f"rover shows (s in [{SLIP_RANGE[0]:g}, {SLIP_RANGE[1]:g}], "
                                   f"|beta| <= {math.degrees(SLIP_ANGLE_MAX):g}°): check the "
                                   "units of time, positions and wheel speeds, or the rover "
                                   "did not move.")
    denom = vx**2 + vy**2
    slip_angle_se = math.hypot(vx * vy_se, vy * vx_se) / denom
    return RunSlip(
        path=str(path), run_id=metadata.get("run_id", path.stem),
        mass=meta_values["mass_kg"], slope=math.radians(meta_values["slope_deg"]),
        roll=math.radians(meta_values["roll_deg"]), wheel_radius=r, slip=slip, slip_se=slip_se,
        slip_angle=slip_angle, slip_angle_se=slip_angle_se, vx=vx, vy=vy, vx_se=vx_se,
        vy_se=vy_se, wheel_speed=wheel_speed, wheel_speed_se=wheel_speed_se,
        window=(float(t0), float(t1)), samples=int(np.count_nonzero(window)),
        metadata=dict(metadata))


def metadata_values(path, metadata, plausible):
    """The metadata named by `plausible` (key → (lowest excluded, highest allowed)), all
    required, as numbers within their ranges; a `LogError` for the first missing, then the
    first not a number, then the first out of range."""
    for key in plausible:
        if key not in metadata:
            raise LogError(path, None, f"is missing the metadata line '# {key}: <value>'.")
    values = {}
    for key in plausible:
        try:
            values[key] = float(metadata[key])
        except ValueError:
            raise LogError(path, None, f"metadata '{key}' = '{metadata[key]}' is not a "
                                       "number.") from None
    for key, (low, high) in plausible.items():
        value = values[key]
        if not (math.isfinite(value) and low < value <= high):
            raise LogError(path, None,
                           f"metadata {key} = {metadata[key]} is outside the plausible range "
                           f"({low:g}, {high:g}].")
    return values


def _series(path, header, header_line, data, lines):
    """(t [s], x [m], y [m], the four wheels' ω [rad/s] (n, 4)) in SI units, with enough
    samples, increasing time and no absurd values."""
    t_i, t_scale = find_column(header, "time_", TIME_UNITS, path, header_line)
    x_i, x_scale = find_column(header, "x_", LENGTH_UNITS, path, header_line)
    y_i, y_scale = find_column(header, "y_", LENGTH_UNITS, path, header_line)
    find_column(header, "heading_", ANGLE_UNITS, path, header_line, required=False)
    wheel_cols = [find_column(header, f"omega_{wheel}_", ANGULAR_SPEED_UNITS, path, header_line)
                  for wheel in WHEELS]
    if len(data) < MIN_SAMPLES:
        raise LogError(path, header_line, f"has only {len(data)} samples; at least "
                                          f"{MIN_SAMPLES} are needed.")
    t = data[:, t_i] * t_scale
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise LogError(path, int(lines[k]), f"time does not increase ({t[k - 1]:g} s, then "
                                            f"{t[k]:g} s).")
    x, y = data[:, x_i] * x_scale, data[:, y_i] * y_scale
    omega = np.stack([data[:, i] * s for i, s in wheel_cols], axis=1)
    if np.any(np.abs(data) > 1e12):
        k = int(np.argmax(np.any(np.abs(data) > 1e12, axis=1)))
        raise LogError(path, int(lines[k]), "has a value beyond 1e12: not a measurement.")
    return t, x, y, omega


def steady_part(path, t, mean_speed):
    """The steady part's mask and (t0, t1) [s] (the rule in `read_log`'s docstring)."""
    median = float(np.median(mean_speed))
    if not median > 0:
        raise LogError(path, None, "the wheels are not turning (median encoder speed is not "
                                   "positive).")
    on = np.flatnonzero(mean_speed >= 0.9 * median)
    first, last = int(on[0]), int(on[-1])
    span = t[last] - t[first]
    t0, t1 = t[first] + 0.2 * span, t[last] - 0.05 * span
    window = (t >= t0) & (t <= t1)
    if np.count_nonzero(window) < MIN_SAMPLES:
        raise LogError(path, None, f"the steady part has only {np.count_nonzero(window)} "
                                   f"samples; at least {MIN_SAMPLES} are needed.")
    return window, (t0, t1)


def _check_wheels(path, omega):
    """Refuse a log whose wheels disagree (a reversed or stalled encoder): ω (n, 4)."""
    per_wheel = np.mean(omega, axis=0)
    typical = float(np.median(per_wheel))
    odd = np.abs(per_wheel - typical) > 0.5 * abs(typical)
    if np.any(odd):
        w = int(np.argmax(odd))
        raise LogError(path, None, f"wheel {WHEELS[w]} turns at {per_wheel[w]:.3g} rad/s, the "
                                   f"others at about {typical:.3g} rad/s: a reversed or stalled "
                                   "encoder?")


def least_squares_slope(t, v):
    """Least-squares slope of v(t) and its standard error (white residuals)."""
    tc = t - t.mean()
    sxx = float(np.sum(tc**2))
    slope = float(np.sum(tc * (v - v.mean())) / sxx)
    resid = v - v.mean() - slope * tc
    dof = max(len(t) - 2, 1)
    se = math.sqrt(float(np.sum(resid**2)) / dof / sxx)
    return slope, se


@dataclass(frozen=True)
class Campaign:
    """A set of runs: arrays (one entry per run) and the runs themselves.

    `mass` [kg], `slope`, `roll` [rad], `slip`, `slip_se` [-], `slip_angle`, `slip_angle_se`
    [rad]: NumPy arrays of shape (n_runs,). `skipped`: (path, reason) of logs left out.
    """

    runs: tuple
    skipped: tuple = ()

    def array(self, name: str | None):
        return np.array([getattr(r, name) for r in self.runs], dtype=float)

    @property
    def mass(self):
        return self.array("mass")

    @property
    def slope(self):
        return self.array("slope")

    @property
    def roll(self):
        return self.array("roll")

    @property
    def slip(self):
        return self.array("slip")

    @property
    def slip_se(self):
        return self.array("slip_se")

    @property
    def slip_angle(self):
        return self.array("slip_angle")

    @property
    def slip_angle_se(self):
        return self.array("slip_angle_se")


def read_campaign(folder: PathLike, *, skip_bad: bool = False) -> Campaign:
    """Read every `*.csv` log in `folder` (sorted by name). With `skip_bad`, malformed logs are
    left out and listed in `Campaign.skipped`; otherwise the first one raises `LogError`."""
    runs, skipped = read_folder(folder, read_log, "sandbox", skip_bad)
    return Campaign(runs=runs, skipped=skipped)


def read_folder(folder, reader, kind, skip_bad):
    """(runs, skipped (path, reason)) of every `*.csv` in `folder` (sorted by name), each
    read by `reader`; `kind` names the logs in the errors ("sandbox", "test-bed")."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LogError(folder, None, f"is not a folder of {kind} logs.")
    files = sorted(folder.glob("*.csv"))
    if not files:
        raise LogError(folder, None, f"holds no *.csv {kind} logs.")
    runs, skipped = [], []
    for f in files:
        try:
            runs.append(reader(f))
        except LogError as exc:
            if not skip_bad:
                raise
            skipped.append((str(f), str(exc)))
    if not runs:
        raise LogError(folder, None, f"holds no readable {kind} log.")
    return tuple(runs), tuple(skipped)
