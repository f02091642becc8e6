"""The command line's habits: --version, usage on a bare call, defaults in --help, --quiet,
progress one line per step into a pipe with a compiling line first, `init` templates."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import terrajax as tj
from terrajax.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd=ROOT, env=None):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "TERRAJAX_CACHE_DIR": "", **(env or {})}
    return subprocess.run([sys.executable, "-m", "terrajax.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_version_and_bare_usage(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"terrajax {tj.__version__}"
    assert tj.__version__ != "0+unknown"  # read from the installed package's metadata
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: terrajax") and "init" in err and "fit" in err
    assert main(["optimize"]) == 2
    assert "gains" in capsys.readouterr().err


def test_help_shows_defaults_units_and_the_fittable_fields(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: out/fit)" in text and "(default: k,delta,ca)" in text
    for name in ("kphi", "delta", "lam2", "phi"):
        assert name in text
    assert "(default: False)" not in text
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for flag in ("--mass-kg", "--slope-deg", "--roll-deg", "--quiet", "--verbose"):
        assert flag in text


@pytest.mark.slow
def test_old_flag_names_stay_as_aliases(tmp_path):
    """`--mass` and `--mass-kg` give the same sweep, byte for byte."""
    out_old, out_new = tmp_path / "old", tmp_path / "new"
    for out, flags in ((out_old, ["--mass", "23.8", "--slope", "20", "--roll", "0,10"]),
                       (out_new, ["--mass-kg", "23.8", "--slope-deg", "20",
                                  "--roll-deg", "0,10"])):
        assert main(["sweep", *flags, "--out", str(out), "--quiet"]) == 0
    assert (out_old / "sweep.csv").read_bytes() == (out_new / "sweep.csv").read_bytes()


def test_init_writes_a_template_that_reads_back(tmp_path, capsys):
    rover_file, soil_file = tmp_path / "rover.toml", tmp_path / "soil.toml"
    assert main(["init", "rover", str(rover_file)]) == 0
    assert main(["init", "soil", str(soil_file), "--preset", "cohesive_sand"]) == 0
    text = rover_file.read_text()
    assert text.startswith("# A rover for terrajax") and "mass_kg = 23.8  #" in text
    assert float(tj.Rover.from_toml(rover_file).mass) == 23.8
    assert float(tj.Soil.from_toml(soil_file).c) == float(tj.Soil.cohesive_sand().c)
    capsys.readouterr()
    assert main(["init", "rover", str(rover_file)]) == 2  # never overwritten silently
    assert "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_fit_into_a_pipe_prints_a_compiling_line_and_one_line_per_step(tmp_path):
    """`terrajax fit data/sandbox 2>&1 | cat`: stderr is not a terminal, so no carriage
    returns; the first line says the programs are being compiled; `--quiet` leaves the
    results table alone."""
    done = _cli("fit", "data/sandbox", "--out", str(tmp_path / "fit"))
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stderr.splitlines()
    assert "\r" not in done.stderr
    assert lines[0].startswith("terrajax fit: compiling (first run")
    steps = [line for line in lines if line.startswith("fit: descent iteration")]
    assert len(steps) >= 3 and len(set(steps)) == len(steps)
    assert any(line.startswith("fit: profile intervals") for line in lines)
    quiet = _cli("fit", "data/sandbox", "--out", str(tmp_path / "quiet"), "--quiet")
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert quiet.stdout == done.stdout  # the same results table


@pytest.mark.slow
def test_fit_result_summary_and_short_repr():
    from terrajax._fit_summary import summary_text

    campaign = tj.read_campaign(ROOT / "data" / "sandbox")
    result = tj.fit(campaign, tj.Soil.toyoura(), ("k",), profile=False)
    text = result.summary()
    assert text == summary_text(result)
    assert "k [m]" in text and result.verdict["k"] in text
    assert len(repr(result)) < 200 and repr(result).startswith("FitResult(converged, k=")
