"""Hostile input: logs that cannot be measurements and command-line values that cannot be
used each end in one line naming the file or flag, exit code 2, nothing written.
The commands run in this process (`terrajax.cli.main`), so no case compiles anything."""

import os
import sys

import pytest

import terrajax as tj
from terrajax.cli import main

from .test_logs import GOOD_META, HEADER, rows, write


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("TERRAJAX_CACHE_DIR", "")


def good_lines():
    return GOOD_META + [HEADER] + rows()


def reversed_encoder():
    lines = good_lines()
    body = [",".join(c if i != 4 else f"-{c}" for i, c in enumerate(r.split(",")))
            for r in rows()]
    return lines[:len(GOOD_META) + 1] + body


LOGS = {
    "infinite_mass": ([l.replace("23.8", "inf") if l.startswith("# mass") else l
                       for l in good_lines()], "mass_kg = inf is outside the plausible range"),
    "huge_radius": ([l.replace("0.1", "1000") if l.startswith("# wheel_radius") else l
                     for l in good_lines()], "wheel_radius_m = 1000 is outside"),
    "cell_1e308": (good_lines()[:60] + [good_lines()[60].split(",")[0] + ",1e308,0,0.2,0.2,"
                                        "0.2,0.2"] + good_lines()[61:], "beyond 1e12"),
    "metadata_twice": (GOOD_META + ["# mass_kg: 33.8", HEADER] + rows(),
                       "metadata 'mass_kg' is given twice"),
    "column_twice": (GOOD_META + [HEADER + ",x_m"] + [r + ",0" for r in rows()],
                     "column 'x_m' appears twice"),
    "two_x_columns": (GOOD_META + [HEADER + ",x_mm"] + [r + ",0" for r in rows()],
                      "two 'x_<unit>' columns"),
    "reversed_encoder": (reversed_encoder(), "wheel fr turns at -0.2 rad/s"),
    "time_unit_wrong": ([l.replace("time_s", "time_ms") for l in good_lines()],
                        "check the units of time"),
    "never_moves": (GOOD_META + [HEADER] + rows(slip=0.9999), "outside what a driving rover "
                                                                  "shows"),
    "standing_still": (GOOD_META + [HEADER] + rows(slip=1.0), "does not move forward"),
}


@pytest.mark.parametrize("name", LOGS)
def test_logs_that_cannot_be_measurements_are_refused(name, tmp_path, capsys):
    lines, words = LOGS[name]
    folder = tmp_path / "logs"
    folder.mkdir()
    path = write(folder, f"{name}.csv", lines)
    with pytest.raises(tj.LogError, match=str(path)) as info:
        tj.read_log(path)
    assert words in str(info.value)
    out = tmp_path / "out"
    assert main(["fit", str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and words in err[0], err
    assert not out.exists()


def test_a_byte_order_mark_is_accepted(tmp_path):
    plain = tj.read_log(write(tmp_path, "plain.csv", good_lines()))
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + ("\n".join(good_lines()) + "\n").encode())
    assert tj.read_log(path).slip == plain.slip


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_named_csv_is_refused_without_blocking(tmp_path, capsys):
    os.mkfifo(tmp_path / "pipe.csv")
    write(tmp_path, "good.csv", good_lines())
    campaign = tj.read_campaign(tmp_path, skip_bad=True)  # the FIFO left out, listed
    assert len(campaign.runs) == 1 and "is not a regular file" in campaign.skipped[0][1]
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "pipe.csv: is not a regular file" in capsys.readouterr().err


def test_a_wheel_radius_that_is_not_the_rovers_is_refused(tmp_path, capsys):
    lines = [l.replace("0.1", "0.5") if l.startswith("# wheel_radius") else l
             for l in good_lines()]
    path = write(tmp_path, "r05.csv", lines)
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "wheel_radius_m = 0.5 m" in err and "0.1 m wheels" in err


FLAGS = [
    (["sweep", "--roll", "0:1e9:1"], "more than 10,000 values"),
    (["sweep", "--roll", "0:20:1e-300"], "more than 10,000 values"),
    (["sweep", "--roll", "0:1e308:1e-308"], "more than 10,000 values"),
    (["forces", "--slips", "0:0.5:1e-320"], "more than 10,000 values"),
    (["sweep", "--roll", "20:0:1"], "does not lead from 20 to 0"),
    (["sweep", "--roll", "nan"], "expected finite numbers"),
    (["sweep", "--chunk", "0"], "must be at least 1"),
    (["sweep", "--chunk", "-1"], "must be at least 1"),
    (["forces", "--load", "nan"], "must be finite"),
    (["forces", "--sinkage-mm", "500"], "sinkage must lie in [0, 2r]"),
    (["forces", "--load", "1e9"], "the wheel cannot carry it"),
    (["optimize", "gains", "--learning-rate", "nan"], "must be finite"),
    (["optimize", "gains", "--goal", "-1"], "must be positive"),
    (["sweep", "--out", ""], "--out: name a folder"),
    (["sweep", "--out", os.devnull], "exists and is not a folder"),
]


@pytest.mark.parametrize("argv, words", FLAGS, ids=[" ".join(a) for a, _ in FLAGS])
def test_unusable_flags_end_in_one_line_and_exit_2(argv, words, capsys, tmp_path):
    argv = argv if "--out" in argv else argv + ["--out", str(tmp_path / "out")]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "out").exists()


def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("mine")
    assert main(["sweep", "--roll", "0", "--out", str(target)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert target.read_text() == "mine"


@pytest.mark.parametrize("build, words", [
    (lambda: tj.Soil.toyoura(c="abc"), "Soil.c must be a number"),
    (lambda: tj.Wheel(radius="x", width=0.1), "Wheel.radius must be a number"),
    (lambda: tj.Soil.toyoura(lam=()), "Soil.lam needs at least one coefficient"),
    (lambda: tj.Soil.toyoura(lam=(5.0,)), "must lie in (0, 1] for every slip ratio"),
    (lambda: tj.Soil.toyoura(a0=-5.0), "Soil.a0 = -5 is outside the allowed range"),
    (lambda: tj.wheel_forces(tj.Soil.toyoura(), tj.Wheel.el_dorado_2a(), 0.5, 0.1, 0.0),
     "sinkage must lie in [0, 2r]"),
    (lambda: tj.wheel_forces(tj.Soil.toyoura(), tj.Wheel.el_dorado_2a(), 0.02, 1.5, 0.0),
     "slip must lie in (-1, 1)"),
    (lambda: tj.wheel_forces(tj.Soil.toyoura(), tj.Wheel.el_dorado_2a(), 0.02, 0.1, 0.0,
                             3.5), "contact_angle must lie in (-pi/2, pi/2)"),
    (lambda: tj.solve_equilibrium(tj.Rover.el_dorado_2a(), tj.Soil.toyoura(), 0.2, 0.1,
                                  tol=-1.0), "tol must be a positive number"),
    (lambda: tj.solve_equilibrium(tj.Rover.el_dorado_2a(), tj.Soil.toyoura(), 0.2, 0.1,
                                  tol=float("nan")), "tol must be a positive number"),
], ids=["text_c", "text_radius", "empty_lam", "lam_5", "negative_a0", "deep_sinkage",
        "slip_1.5", "contact_200deg", "tol_negative", "tol_nan"])
def test_the_api_refuses_values_outside_the_models_domain(build, words):
    """Before any tracing: an InputError (a ValueError) naming the argument and its range."""
    with pytest.raises(tj.InputError) as info:
        build()
    assert words in str(info.value)


class _Figure:
    """A stand-in for a matplotlib figure: `savefig` writes `payload`, or is interrupted."""

    def __init__(self, payload, interrupt=False):
        self.payload, self.interrupt = payload, interrupt

    def savefig(self, buffer, **_):
        if self.interrupt:
            raise KeyboardInterrupt
        buffer.write(self.payload)


def _old_set(folder):
    folder.mkdir()
    (folder / "fit.json").write_text("old json")
    (folder / "fit.png").write_bytes(b"old png")
    (folder / "notes.txt").write_text("the user's own")


def test_outputs_interrupted_before_the_move_leave_the_old_set(tmp_path):
    from terrajax.cli._common import InterruptedOutput, write_outputs

    out = tmp_path / "out"
    _old_set(out)
    with pytest.raises(InterruptedOutput) as caught:
        write_outputs(out, {"fit.json": "new json", "fit.png": _Figure(b"new", interrupt=True)})
    assert not caught.value.committed
    assert (out / "fit.json").read_text() == "old json"
    assert (out / "fit.png").read_bytes() == b"old png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "fit.png", "notes.txt"]


def test_a_signal_during_the_move_waits_until_the_new_set_is_in_place(tmp_path, monkeypatch):
    """SIGINT and SIGTERM arriving while the files move into place are held until the last
    rename: the new set is complete, and the interrupt says so."""
    import signal

    from terrajax.cli import _terminate
    from terrajax.cli._common import InterruptedOutput, write_outputs

    for signum in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / f"out{signum}"
        _old_set(out)
        real_replace, calls = os.replace, []

        def replace_and_signal(src, dst, signum=signum, real=real_replace, calls=calls):
            if not calls:
                # to this thread, so that its handler runs before the rename, not later in
                # some other test (os.kill may wake another thread first, and the signal
                # then arrives after write_outputs has put the default handler back)
                signal.raise_signal(signum)  # held: the renames go on
            calls.append(dst)
            real(src, dst)

        previous = signal.signal(signal.SIGTERM, _terminate)
        monkeypatch.setattr(os, "replace", replace_and_signal)
        try:
            with pytest.raises(InterruptedOutput) as caught:
                write_outputs(out, {"fit.json": "new json", "fit.png": _Figure(b"new png")})
        finally:
            monkeypatch.setattr(os, "replace", real_replace)
            signal.signal(signal.SIGTERM, previous)
        assert caught.value.committed and len(calls) == 2
        assert (out / "fit.json").read_text() == "new json"
        assert (out / "fit.png").read_bytes() == b"new png"
        assert (out / "notes.txt").read_text() == "the user's own"
    assert all(not p.name.startswith(".") for p in tmp_path.iterdir())


def test_figures_drawn_ahead_come_back_rendered_or_raise_what_drawing_raised():
    """`FiguresAhead`: drawn on a thread from `start`'s arguments, the PNG bytes come back
    from `finish`, which raises whatever drawing raised (an interrupt too) and draws from
    its own arguments when nothing was started; Python's switch interval is put back."""
    import threading

    from terrajax.cli._common import FiguresAhead

    interval = sys.getswitchinterval()
    drawn_on = []

    def draw(payload):
        drawn_on.append(threading.current_thread())
        return {"a.png": _Figure(payload)}

    ahead = FiguresAhead(draw)
    ahead.start(b"early")
    ahead.start(b"twice")  # a second start changes nothing
    assert ahead.finish(b"late") == {"a.png": b"early"}
    assert drawn_on[0] is not threading.main_thread() and len(drawn_on) == 1
    assert FiguresAhead(draw).finish(b"late") == {"a.png": b"late"}
    assert drawn_on[-1] is threading.main_thread()
    assert sys.getswitchinterval() == interval
    for failing, raised in ((lambda: {"a.png": _Figure(b"", interrupt=True)},
                             KeyboardInterrupt), (lambda: 1 / 0, ZeroDivisionError)):
        ahead = FiguresAhead(failing)
        ahead.start()
        with pytest.raises(raised):
            ahead.finish()
        assert sys.getswitchinterval() == interval


def test_outputs_honour_the_umask(tmp_path):
    from terrajax.cli._common import write_outputs

    previous = os.umask(0o027)
    try:
        write_outputs(tmp_path / "new", {"a.csv": "x\n", "b.png": _Figure(b"png")})
        _old_set(tmp_path / "old")
        write_outputs(tmp_path / "old", {"fit.json": "{}"})
    finally:
        os.umask(previous)
    for path in (tmp_path / "new" / "a.csv", tmp_path / "new" / "b.png",
                 tmp_path / "old" / "fit.json"):
        assert path.stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o750


def test_states_outside_the_domain_are_flagged_under_jit():
    """What raises for concrete arguments (sinkage above 2r, |s| ≥ 1, angles of 90°) is NaN
    with `wall_valid` False inside `jit`; a state inside stays finite."""
    import jax
    import numpy as np

    soil, wheel = tj.Soil.toyoura(), tj.Rover.el_dorado_2a().wheel

    @jax.jit
    def forces(h, s, b, g):
        return tj.contact_forces(soil, wheel, h, s, b, g)

    inside = forces(0.02, 0.2, -0.1, 0.1)
    assert np.all(np.isfinite(np.asarray(inside.total)))
    for state in ((0.5, 0.2, 0.0, 0.0), (-0.01, 0.2, 0.0, 0.0), (0.02, 1.5, 0.0, 0.0),
                  (0.02, 0.2, 1.6, 0.0), (0.02, 0.2, 0.0, 1.6)):
        out = forces(*state)
        assert np.all(np.isnan(np.asarray(out.total))) and not bool(out.wall_valid), state
        with pytest.raises(ValueError):
            tj.contact_forces(soil, wheel, *state)
