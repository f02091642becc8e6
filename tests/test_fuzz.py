"""Fuzzing: valid logs corrupted at random, and command-line values drawn at
random. Each must end in a clean refusal (a `LogError` naming the file, or the command's
`UsageError` naming the flag) or a result that is one: finite, within the stated ranges.
Nothing here compiles (the reader and the flag parsers are NumPy and Python)."""

import argparse
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import terrajax as tj
from terrajax._logs import PLAUSIBLE_METADATA, SLIP_ANGLE_MAX, SLIP_RANGE
from terrajax.cli._common import (
    MAX_POINTS,
    UsageError,
    finite_float,
    parse_list,
    positive_int,
)

from .test_logs import GOOD_META, HEADER, rows

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

NASTY_TEXT = st.sampled_from(["", "nan", "inf", "-inf", "1e308", "-1e308", "1e-320", "0",
                              "-0", "abc", "1,2", "\u00a0", "１２", "0x10", "1_0", "--",
                              "\x00", "1e12", "-5", "99999999999999999999"])
CELL = st.one_of(NASTY_TEXT, st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.text(max_size=8))


def good_lines():
    return GOOD_META + [HEADER] + rows()


@st.composite
def corrupted_log(draw):
    """A valid log's bytes after a few random corruptions of its cells, metadata, lines,
    encoding or length."""
    lines = good_lines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        kind = draw(st.sampled_from(["cell", "metadata", "drop_line", "duplicate_line",
                                     "swap_lines", "truncate", "column_name", "junk_line"]))
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "cell" and not lines[i].startswith("#") and i > len(GOOD_META):
            cells = lines[i].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(CELL)
            lines[i] = ",".join(cells)
        elif kind == "metadata":
            j = draw(st.integers(0, len(GOOD_META) - 1))
            key = lines[j].split(":")[0]
            lines[j] = f"{key}: {draw(CELL)}"
        elif kind == "drop_line":
            del lines[i]
        elif kind == "duplicate_line":
            lines.insert(i, lines[i])
        elif kind == "swap_lines":
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        elif kind == "truncate":
            lines = lines[:i]
        elif kind == "column_name":
            header = len(GOOD_META)
            names = lines[header].split(",") if header < len(lines) else []
            if names:
                names[draw(st.integers(0, len(names) - 1))] = draw(st.text(max_size=10))
                lines[header] = ",".join(names)
        elif kind == "junk_line":
            lines.insert(i, draw(st.text(max_size=30)))
    text = "\n".join(lines) + "\n"
    encoding = draw(st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1"]))
    data = text.encode(encoding, errors="replace")
    if draw(st.booleans()):
        data = data[:draw(st.integers(0, len(data)))]
    return data


@SETTINGS
@given(corrupted_log())
def test_a_corrupted_log_is_refused_cleanly_or_read_as_a_measurement(tmp_path, data):
    path = tmp_path / "fuzzed.csv"
    path.write_bytes(data)
    try:
        run = tj.read_log(path)
    except tj.LogError as exc:
        message = str(exc)
        assert "fuzzed.csv" in message and "\n" not in message.strip()
        return
    # accepted: then it is a measurement
    for value in (run.mass, run.slope, run.roll, run.wheel_radius, run.slip, run.slip_se,
                  run.slip_angle, run.slip_angle_se, run.vx, run.wheel_speed):
        assert math.isfinite(value)
    low, high = PLAUSIBLE_METADATA["mass_kg"]
    assert low < run.mass <= high
    assert SLIP_RANGE[0] <= run.slip <= SLIP_RANGE[1]
    assert abs(run.slip_angle) <= SLIP_ANGLE_MAX
    assert run.slip_se >= 0 and run.slip_angle_se >= 0 and run.samples > 0


RANGE_TEXT = st.one_of(
    NASTY_TEXT,
    st.tuples(CELL, CELL, CELL).map(":".join),
    st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e3, 1e3)).map(
        lambda t: f"{t[0]!r}:{t[1]!r}:{t[2]!r}"),
    st.lists(CELL, max_size=6).map(",".join),
    st.text(max_size=20))


@SETTINGS
@given(RANGE_TEXT)
def test_a_list_or_range_flag_is_refused_cleanly_or_bounded_and_finite(text):
    try:
        values = parse_list(text, "roll")
    except UsageError as exc:
        assert str(exc).startswith("--roll") and "\n" not in str(exc)
        return
    assert 1 <= len(values) <= MAX_POINTS
    assert all(math.isfinite(v) for v in values)
    assert len(set(values)) == len(values) or ":" not in text


@SETTINGS
@given(st.one_of(NASTY_TEXT, st.text(max_size=12), st.integers().map(str)))
def test_count_and_number_flags_are_refused_cleanly_or_valid(text):
    try:
        count = positive_int(text)
    except argparse.ArgumentTypeError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(count, int) and count >= 1
    try:
        number = finite_float(text)
    except argparse.ArgumentTypeError as exc:
        assert "\n" not in str(exc)
    else:
        assert math.isfinite(number)
