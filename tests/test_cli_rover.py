"""Every command takes its masses, rolls and loads from the rover it was given (or from
flags), says which, and names the rover in its plots: never El-Dorado-II-A's silently."""

import csv
import math
from pathlib import Path

import pytest

import terrajax as tj
from terrajax.cli import main

ROVER = Path(__file__).parents[1] / "data" / "second_rover" / "rover.toml"
NAME = "second rover"  # the start of rover.toml's `name`


def _rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture
def titles(monkeypatch):
    """The titles of every figure drawn (the plot functions wrapped)."""
    from terrajax import plots

    drawn = []
    for name in ("fig11_forces", "fig16_slip", "fig10_lateral_load", "optimal_roll_figure"):
        original = getattr(plots, name)

        def wrapped(*args, _original=original, **kwargs):
            drawn.append(kwargs.get("title", ""))
            return _original(*args, **kwargs)

        monkeypatch.setattr(plots, name, wrapped)
    return drawn


@pytest.mark.slow
def test_forces_loads_the_wheel_with_a_quarter_of_the_rovers_mass(tmp_path, capsys, titles):
    out = tmp_path / "forces"
    assert main(["forces", "--rover", str(ROVER), "--slips", "0,0.2",
                 "--slip-angles-deg", "0", "--out", str(out)]) == 0
    rows = _rows(out / "forces.csv")
    assert [float(r["fz_N"]) for r in rows] == pytest.approx([42.0 * 9.81 / 4] * 2, rel=1e-4)
    printed = capsys.readouterr().out
    assert NAME in printed and "42 kg" in printed and "Toyoura sand" in printed
    assert NAME in titles[0]
    # --mass and --load override it, and not both at once
    assert main(["forces", "--rover", str(ROVER), "--mass", "60", "--slips", "0",
                 "--slip-angles-deg", "0", "--out", str(out)]) == 0
    assert float(_rows(out / "forces.csv")[0]["fz_N"]) == pytest.approx(60 * 9.81 / 4, rel=1e-4)
    assert main(["forces", "--rover", str(ROVER), "--mass", "60", "--load", "100",
                 "--out", str(out)]) == 2


def test_sweep_runs_the_rovers_mass_and_roll_range(tmp_path, capsys, titles):
    out = tmp_path / "sweep"
    assert main(["sweep", "--rover", str(ROVER), "--out", str(out)]) == 0
    rows = _rows(out / "sweep.csv")
    assert sorted({float(r["mass_kg"]) for r in rows}) == [42.0, 52.0]
    rolls = sorted({float(r["roll_deg"]) for r in rows})
    assert rolls[0] == 0.0 and rolls[-1] == pytest.approx(20.0) and len(rolls) == 21
    printed = capsys.readouterr().out
    assert NAME in printed and "42, 52 kg" in printed
    assert len(titles) == 2 and all(NAME in t and "Toyoura sand" in t for t in titles)


def test_the_default_grids_follow_the_rover():
    """El-Dorado-II-A's defaults are Table 2's and the assumed rig's; another rover's are its
    own mass, payload and roll range; design's flags must stay within the rover's range."""
    from terrajax._design import RIG_LIMITS

    eldorado, other = tj.Rover.el_dorado_2a(), tj.Rover.el_dorado_2b()
    assert tj.sweep_panels(eldorado) == [(23.8, 10.0), (23.8, 15.0), (23.8, 20.0),
                                         (33.8, 20.0)]
    assert tj.roll_grid(eldorado) == [float(r) for r in range(21)]
    assert tj.candidate_grid(eldorado) == RIG_LIMITS
    assert tj.roll_grid(other)[0] == pytest.approx(-31.0) and len(tj.roll_grid(other)) == 63
    grid = tj.candidate_grid(other)
    assert grid["masses"] == (35.0, 40.0, 45.0, 50.0, 55.0)
    assert grid["rolls_deg"] == pytest.approx((-31.0, -15.5, 0.0, 15.5, 31.0))
    with pytest.raises(ValueError, match="roll range"):
        tj.candidate_grid(eldorado, rolls_deg=(0.0, 25.0))
    with pytest.raises(ValueError, match="positive"):
        tj.candidate_grid(eldorado, masses=(0.0,))


def test_design_refuses_rolls_the_rover_cannot_reach(tmp_path, capsys):
    folder = Path(__file__).parents[1] / "data" / "second_rover"
    assert main(["design", str(folder), "--rolls", "0,30", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "roll range [0, 20]" in err
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_optimize_roll_takes_the_rovers_mass(tmp_path, capsys, titles):
    out = tmp_path / "opt"
    assert main(["optimize", "roll", "--rover", str(ROVER), "--slope", "15",
                 "--out", str(out)]) == 0
    rows = _rows(out / "optimize_roll.csv")
    assert sorted(float(r["mass_kg"]) for r in rows) == [42.0, 52.0]
    assert all(0.0 <= float(r["optimal_roll_deg"]) <= math.degrees(0.3490658503988659) + 1e-6
               for r in rows)
    assert NAME in capsys.readouterr().out and NAME in titles[0]
