"""Single-wheel test-bed logs: read, validate, and measure each run's steady forces.

The format (documented in `data/README.md`, beside the rover logs, with the same rules): one
CSV file per run, `# key: value` metadata at the top, then a header row and numeric rows, the
units part of the column names, columns in any order. A test-bed log says so with
`# rig: single-wheel`. Metadata: `wheel_radius_m`, `wheel_width_m`, `slip_angle_deg` (the
commanded slip angle), `contact_angle_deg` (the wheel's tilt, 0 for a vertical wheel) and
`slope_deg` (the bin's inclination, 0 if level); optional `soil`, `run_id`, `date`,
`generator`, `condition`. Columns: `time_<s|ms>`, `carriage_speed_<m_s|mm_s>`,
`omega_<rad_s|deg_s|rpm>`, `fz_<N|kN>` (vertical load), `fx_<N|kN>` (drawbar pull), `fy_<N|kN>`
(side force), `sinkage_<m|cm|mm>` (of the wheel's centre plane) and, where present,
`torque_<Nm|kNm>`.

Every problem raises `LogError` (the rover reader's) with the file and a sentence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._logs import (
    ANGULAR_SPEED_UNITS,
    LENGTH_UNITS,
    MIN_SAMPLES,
    TIME_UNITS,
    LogError,
    find_column,
    least_squares_slope,
    metadata_values,
    parse_log,
    read_folder,
    steady_part,
)
from ._typing import PathLike

__all__ = ["TestbedRun", "TestbedCampaign", "read_testbed_log", "read_testbed", "is_testbed"]

RIG = "single-wheel"
#: The required metadata: (lowest excluded, highest allowed) value of each.
PLAUSIBLE_METADATA = {"wheel_radius_m": (0.0, 2.0), "wheel_width_m": (0.0, 2.0),
                      "slip_angle_deg": (-60.0, 60.0), "contact_angle_deg": (-45.0, 45.0),
                      "slope_deg": (-45.0, 45.0)}
_FORCE = {"N": 1.0, "kN": 1000.0}
_TORQUE = {"Nm": 1.0, "kNm": 1000.0}
_SPEED = {"m_s": 1.0, "mm_s": 0.001}
#: Batches of the steady part for the standard errors of its means (batch means: honest
#: where the samples are correlated, as a force sensor's are).
BATCHES = 10
SLIP_RANGE = (-0.5, 0.95)


@dataclass(frozen=True)
class TestbedRun:
    """One test-bed run's steady-state means and their standard errors.

    Fields: `path`, `run_id`, `wheel_radius`, `wheel_width` [m], `slip_angle`,
    `contact_angle`, `slope` [rad] (metadata); `slip` [-] = 1 − v/(rω) from the carriage
    speed v and the wheel's ω; `load` = mean Fz, `drawbar_pull` = mean Fx, `side_force` =
    mean Fy [N]; `sinkage` [m]; `torque` [N·m] (NaN where not logged); each with `<name>_se`;
    `condition`: the metadata's label of the run's commanded condition ('' if none; see
    `replicate_groups`); `window` (t0, t1) [s]; `samples`; `metadata`.
    """

    __test__ = False  # not a pytest class

    path: str
    run_id: str
    wheel_radius: float
    wheel_width: float
    slip_angle: float
    contact_angle: float
    slope: float
    slip: float
    slip_se: float
    load: float
    load_se: float
    drawbar_pull: float
    drawbar_pull_se: float
    side_force: float
    side_force_se: float
    sinkage: float
    sinkage_se: float
    torque: float
    torque_se: float
    condition: str
    window: tuple
    samples: int
    metadata: dict = field(default_factory=dict)
    #: degrees of freedom of a field's standard error where it was estimated from replicates
    #: (a table's SD column); a field not named has a known SE
    se_dof: dict = field(default_factory=dict)


def is_testbed(path) -> bool:
    """Whether the log at `path` declares itself a test-bed log (`# rig: single-wheel` among
    its leading `#` lines). Never raises: an unreadable or malformed file is not one (its
    reader reports it)."""
    if not Path(path).is_file():  # a FIFO or device would block (its reader reports it)
        return False
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            for _, line in zip(range(200), f, strict=False):
                text = line.strip()
                if text and not text.startswith("#"):
                    return False
                key, _, value = text[1:].partition(":")
                if key.strip().lower() == "rig":
                    return value.strip().lower() == RIG
    except OSError:
        return False
    return False


def _batch_means(samples):
    """(means (k,), standard errors (k,) by `BATCHES` contiguous batch means) of the rows of
    `samples` (k, n), n ≥ `BATCHES`: the batches are `np.array_split`'s (the first n mod
    `BATCHES` one sample longer), all rows at once."""
    n = samples.shape[1]
    sizes = np.full(BATCHES, n // BATCHES)
    sizes[:n % BATCHES] += 1
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    batches = np.add.reduceat(samples, starts, axis=1) / sizes
    return samples.mean(axis=1), batches.std(axis=1, ddof=1) / math.sqrt(BATCHES)


def read_testbed_log(path: PathLike) -> TestbedRun:
    """Read one test-bed log and measure its steady means.

    Steady part: the rover logs' rule on the wheel's ω (the samples where ω is at least 90 % of
    its median, the first 20 % of that span dropped as the start-up transient and the last 5 %
    as the stop). Each quantity's mean over it, with the standard error from `BATCHES`
    contiguous batch means (the sensor's samples are correlated); the slip
    s = 1 − v̄/(r·ω̄), ω̄ the least-squares slope of the integrated encoder angle (the rover
    logs' rule for rω), its standard error by the delta method.
    """
    path, metadata, header, header_line, data, lines = parse_log(path)
    if metadata.get("rig", "").strip().lower() != RIG:
        raise LogError(path, None, f"is not a test-bed log (no '# rig: {RIG}' line).")
    meta = metadata_values(path, metadata, PLAUSIBLE_METADATA)
    columns = {"time": ("time_", TIME_UNITS), "speed": ("carriage_speed_", _SPEED),
               "omega": ("omega_", ANGULAR_SPEED_UNITS), "fz": ("fz_", _FORCE),
               "fx": ("fx_", _FORCE), "fy": ("fy_", _FORCE), "sinkage": ("sinkage_", LENGTH_UNITS)}
    found = {k: find_column(header, prefix, table, path, header_line)
             for k, (prefix, table) in columns.items()}
    found["torque"] = find_column(header, "torque_", _TORQUE, path, header_line, required=False)
    if len(data) < MIN_SAMPLES:
        raise LogError(path, header_line, f"has only {len(data)} samples; at least "
                                          f"{MIN_SAMPLES} are needed.")
    if np.any(np.abs(data) > 1e12):
        k = int(np.argmax(np.any(np.abs(data) > 1e12, axis=1)))
        raise LogError(path, int(lines[k]), "has a value beyond 1e12: not a measurement.")
    series = {k: data[:, i] * scale for k, (i, scale) in found.items() if i is not None}
    t = series["time"]
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise LogError(path, int(lines[k]), f"time does not increase ({t[k - 1]:g} s, then "
                                            f"{t[k]:g} s).")
    window, (t0, t1) = steady_part(path, t, series["omega"])
    names = [k for k in series if k not in ("time", "omega")]
    mean, se = _batch_means(np.stack([series[k][window] for k in names]))
    means = {k: (float(m), float(e)) for k, m, e in zip(names, mean, se, strict=True)}
    r = meta["wheel_radius_m"]
    # ω from the slope of the integrated encoder angle, as the rover logs' rω: quantised
    # counts telescope there, where the mean of per-sample speeds keeps a bias of its own
    # (0.03 % of ω with 2048 counts per revolution at 0.2 rad/s: 0.0003 in slip).
    omega = series["omega"]
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))])
    (v, v_se), (w, w_se) = means["speed"], least_squares_slope(t[window], angle[window])
    slip = 1.0 - v / (r * w)
    slip_se = math.hypot(v_se / (r * w), v * w_se / (r * w * w))
    if not SLIP_RANGE[0] <= slip <= SLIP_RANGE[1]:
        raise LogError(path, None, f"the measured slip ratio {slip:.3g} is outside "
                                   f"[{SLIP_RANGE[0]:g}, {SLIP_RANGE[1]:g}]: check the units of "
                                   "the carriage speed and the wheel's ω.")
    load, load_se = means["fz"]
    if not load > 0:
        raise LogError(path, None, f"the mean vertical load Fz is {load:.3g} N: the wheel "
                                   "must press on the soil (Fz > 0, upward on the wheel).")
    sinkage, sinkage_se = means["sinkage"]
    if not 0 <= sinkage < r:
        raise LogError(path, None, f"the mean sinkage {1000 * sinkage:.3g} mm is outside "
                                   f"[0, the wheel radius {1000 * r:.3g} mm).")
    torque = means.get("torque", (math.nan, math.nan))
    condition = metadata.get("condition", "").strip()
    return TestbedRun(
        path=str(path), run_id=metadata.get("run_id", path.stem), wheel_radius=r,
        wheel_width=meta["wheel_width_m"], slip_angle=math.radians(meta["slip_angle_deg"]),
        contact_angle=math.radians(meta["contact_angle_deg"]),
        slope=math.radians(meta["slope_deg"]), slip=slip, slip_se=slip_se, load=load,
        load_se=load_se, drawbar_pull=means["fx"][0], drawbar_pull_se=means["fx"][1],
        side_force=means["fy"][0], side_force_se=means["fy"][1], sinkage=sinkage,
        sinkage_se=sinkage_se, torque=torque[0], torque_se=torque[1], condition=condition,
        window=(float(t0), float(t1)), samples=int(np.count_nonzero(window)),
        metadata=dict(metadata))


#: Runs without a `condition` label are replicates when their wheel, slip angle, tilt and
#: slope are equal and their measured slip and load lie within these of each other.
SLIP_TOLERANCE, LOAD_TOLERANCE = 0.01, 0.03


def replicate_groups(runs):
    """Each run's replicate group (an int, shape (n_runs,)): runs with the same `condition`
    label; unlabelled runs with equal wheel, slip angle, tilt and slope, linked when their
    slips differ by less than `SLIP_TOLERANCE` and their loads by less than
    `LOAD_TOLERANCE` (relative), transitively."""
    group = [-1] * len(runs)
    labels = {}
    for i, run in enumerate(runs):
        if run.condition:
            group[i] = labels.setdefault(run.condition, len(labels))
    count = len(labels)
    for i in range(len(runs)):
        if group[i] >= 0:
            continue
        group[i], stack = count, [i]
        while stack:  # single-link: everything within tolerance of a member joins
            a = runs[stack.pop()]
            for j, other in enumerate(runs):
                if group[j] < 0 and not other.condition and _same_setup(a, other):
                    group[j] = count
                    stack.append(j)
        count += 1
    return group


def _same_setup(a, b):
    keys = ("wheel_radius", "wheel_width", "slip_angle", "contact_angle", "slope")
    return (all(abs(getattr(a, k) - getattr(b, k)) < 1e-9 for k in keys)
            and abs(a.slip - b.slip) < SLIP_TOLERANCE
            and abs(a.load - b.load) < LOAD_TOLERANCE * max(a.load, b.load))


@dataclass(frozen=True)
class TestbedCampaign:
    """A set of test-bed runs; `array(name)` gives a field of every run, shape (n_runs,).
    `skipped`: (path, reason) of logs left out."""

    __test__ = False

    runs: tuple
    skipped: tuple = ()

    def array(self, name: str | None):
        return np.array([getattr(r, name) for r in self.runs], dtype=float)


def read_testbed(folder: PathLike, *, skip_bad: bool = False) -> TestbedCampaign:
    """Read every `*.csv` test-bed log in `folder` (sorted by name). With `skip_bad`,
    malformed logs are left out and listed in `skipped`; otherwise the first raises
    `LogError`."""
    runs, skipped = read_folder(folder, read_testbed_log, "test-bed", skip_bad)
    return TestbedCampaign(runs=runs, skipped=skipped)
