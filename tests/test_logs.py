"""Sandbox logs: reading, slip measurement, and one clear line for every malformed file."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import terrajax as tj

GOOD_META = ["# mass_kg: 23.8", "# slope_deg: 20", "# roll_deg: 5", "# wheel_radius_m: 0.1",
             "# run_id: test"]
HEADER = "time_s,x_m,y_m,omega_fl_rad_s,omega_fr_rad_s,omega_rl_rad_s,omega_rr_rad_s"


def rows(n=200, slip=0.1, beta=-0.05, omega=0.2, dt=0.1):
    out = []
    for i in range(n):
        t = i * dt
        vx = 0.1 * omega * (1 - slip)
        out.append(f"{t:.3f},{vx * t:.10f},{vx * math.tan(beta) * t:.10f},"
                   f"{omega},{omega},{omega},{omega}")
    return out


def write(tmp_path, name, lines):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_reads_slip_exactly_from_a_clean_log(tmp_path):
    path = write(tmp_path, "clean.csv", GOOD_META + [HEADER] + rows())
    run = tj.read_log(path)
    assert run.slip == pytest.approx(0.1, abs=1e-9)
    assert run.slip_angle == pytest.approx(-0.05, abs=1e-9)
    assert run.mass == 23.8 and run.slope == pytest.approx(math.radians(20))


def test_reordered_extra_columns_units_and_comments(tmp_path):
    lines = GOOD_META + ["# a free comment", HEADER.replace("x_m", "x_mm")
                         .replace("time_s", "time_ms") + ",battery_V"]
    for r in rows():
        cells = r.split(",")
        cells[0] = f"{float(cells[0]) * 1000:.1f}"
        cells[1] = f"{float(cells[1]) * 1000:.10f}"
        lines.append(",".join(cells) + ",24.1")
    lines.insert(len(GOOD_META) + 3, "# pause")
    run = tj.read_log(write(tmp_path, "units.csv", lines))
    assert run.slip == pytest.approx(0.1, abs=1e-9)


def test_blank_and_comment_lines_read_as_the_plain_log_does(tmp_path):
    """A log with blank and `#` lines among its rows (read line by line) gives the rows of the
    same log without them (read in one pass), each with its own line number."""
    from terrajax._logs import parse_log

    plain = GOOD_META + [HEADER] + rows()
    spaced = plain[:len(GOOD_META) + 1] + ["", "# pause"] + plain[len(GOOD_META) + 1:] + [""]
    *_, data, numbers = parse_log(write(tmp_path, "plain.csv", plain))
    *_, spaced_data, spaced_numbers = parse_log(write(tmp_path, "spaced.csv", spaced))
    np.testing.assert_array_equal(data, spaced_data)
    first = len(GOOD_META) + 2  # the line after the header
    np.testing.assert_array_equal(numbers, np.arange(first, first + len(rows())))
    np.testing.assert_array_equal(spaced_numbers, numbers + 2)


def test_shipped_campaign_reads():
    campaign = tj.read_campaign(Path(__file__).parents[1] / "data" / "sandbox")
    assert len(campaign.runs) == 60
    assert all(0 < se < 0.01 for se in campaign.slip_se)


BAD = {
    "missing_metadata": (["# mass_kg: 23.8", "# slope_deg: 20", "# wheel_radius_m: 0.1",
                          HEADER] + rows(), "missing the metadata line '# roll_deg"),
    "unknown_unit": (GOOD_META + [HEADER.replace("x_m", "x_furlong")] + rows(),
                     "unknown unit 'furlong'"),
    "nan_row": (GOOD_META + [HEADER] + rows()[:50] + ["5.1,nan,0,0.2,0.2,0.2,0.2"]
                + rows()[52:], "NaN"),
    "empty_cell": (GOOD_META + [HEADER] + rows()[:50] + ["5.1,,0,0.2,0.2,0.2,0.2"],
                   "empty, NaN or infinite"),
    "time_not_increasing": (GOOD_META + [HEADER] + rows()[:30] + rows()[29:40],
                            "time does not increase"),
    "too_few_samples": (GOOD_META + [HEADER] + rows(10), "only 10 samples"),
    "wheels_not_turning": (GOOD_META + [HEADER] + rows(omega=0.0), "wheels are not turning"),
    "header_only": (GOOD_META + [HEADER], "header but no data rows"),
    "wrong_delimiter": (GOOD_META + [HEADER.replace(",", ";")]
                        + [r.replace(",", ";") for r in rows()], "found ';' instead"),
}


@pytest.mark.parametrize("case", sorted(BAD) + ["binary_junk"])
def test_malformed_log_gives_one_line_exit_2_and_writes_nothing(tmp_path, case):
    folder = tmp_path / "logs"
    folder.mkdir()
    if case == "binary_junk":
        (folder / "junk.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" * 20)
        expected = "binary file"
    else:
        lines, expected = BAD[case]
        write(folder, f"{case}.csv", lines)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "terrajax.cli", "fit", str(folder), "--out",
                           str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert expected in lines[0]
    assert str(folder) in lines[0]
    if case not in ("binary_junk", "missing_metadata", "wheels_not_turning"):
        assert ".csv:" in lines[0]  # names the line
    assert not out.exists()


def test_read_log_reports_line_numbers(tmp_path):
    lines = GOOD_META + [HEADER] + rows()[:20] + ["2.0,abc,0,1,1,1,1"]
    with pytest.raises(tj.LogError) as err:
        tj.read_log(write(tmp_path, "bad.csv", lines))
    assert err.value.line == len(GOOD_META) + 1 + 21
    assert "'abc' is not a number" in str(err.value)
