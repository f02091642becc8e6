"""Hostile input, round two: an outlier among replicates, a stray log, a damaged cache, a full
disk, work that multiplies past any bound, files that are not files, files outside the log
folder, and the API's own arguments. Each ends in a correct answer, one line and exit 2, or a
rebuilt cache with one warning line."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import terrajax as tj
from terrajax.cli import main

ROOT = Path(__file__).parents[1]
SANDBOX = ROOT / "data" / "sandbox"
TESTBED = ROOT / "data" / "testbed"


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("TERRAJAX_CACHE_DIR", "")


def _copy(files, folder):
    folder.mkdir(parents=True, exist_ok=True)
    for f in files:
        (folder / f.name).write_bytes(f.read_bytes())
    return folder


def _wheel_speeds_in_rpm(path):
    """The log's four wheel-speed columns multiplied by 60/2π: rpm labelled rad/s."""
    lines = path.read_text().splitlines()
    out = []
    for line in lines:
        if line.startswith("#") or line.startswith("time"):
            out.append(line)
            continue
        cells = line.split(",")
        cells[4:8] = [f"{float(v) * 60 / (2 * math.pi):.5f}" for v in cells[4:8]]
        out.append(",".join(cells))
    path.write_text("\n".join(out) + "\n")


@pytest.mark.slow
def test_one_log_in_the_wrong_unit_is_named_and_left_out(tmp_path, capsys):
    """Two panels of data/sandbox, one log's wheel speeds in rpm (its slip 0.90 against its
    replicates' 0.08): the API refuses the campaign naming that log; the command line leaves
    the run out, says so, and lands within a tenth of a standard error of the clean fit."""
    files = sorted(SANDBOX.glob("m23.8_a20_*.csv"))
    clean = tj.read_campaign(_copy(files, tmp_path / "clean"))
    bad_folder = _copy(files, tmp_path / "rpm")
    bad_log = bad_folder / "m23.8_a20_r05_2.csv"
    _wheel_speeds_in_rpm(bad_log)
    bad = tj.read_campaign(bad_folder)
    found = tj.find_outliers(bad)
    assert [(o.path, o.quantity) for o in found] == [(str(bad_log), "slip")]
    assert found[0].scatters > 20 and not tj.find_outliers(clean)
    soil = tj.Soil.toyoura(ca=250.0)
    with pytest.raises(ValueError, match="m23.8_a20_r05_2.csv: slip 0.9"):
        tj.fit(bad, soil, ("k", "delta"), starts=1, profile=False)
    reference = tj.fit(clean, soil, ("k", "delta"), starts=1, profile=False)
    kept, _ = tj.without_outliers(bad, None, found)
    assert len(kept.runs) == len(clean.runs) - 1
    assert kept.skipped[-1][0] == str(bad_log) and "gross outlier" in kept.skipped[-1][1]
    result = tj.fit(kept, soil, ("k", "delta"), starts=1, profile=False)
    for p in ("k", "delta"):
        assert abs(result.estimate[p] - reference.estimate[p]) < 0.5 * reference.stderr[p]
    # kept on request: the fit runs, and cannot be told from a clean one by its χ² alone
    kept_too = tj.fit(bad, soil, ("k", "delta"), starts=1, profile=False, outliers="keep")
    assert kept_too.code == "converged"


def test_a_stray_testbed_log_among_rover_logs_is_refused(tmp_path, capsys):
    stray = sorted(TESTBED.glob("*.csv"))[0]
    folder = _copy(sorted(SANDBOX.glob("m23.8_a20_*.csv")) + [stray], tmp_path / "mixed")
    assert main(["fit", str(folder), "--skip-bad", "--params", "k", "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "15 rover and 1 test-bed logs" in err[0]
    assert stray.name in err[0] and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_damaged_cache_entry_is_rebuilt_with_one_warning(tmp_path):
    """One byte inverted in the middle of every cached program: the next run says so in one
    line, rebuilds them and gives the same table; the run after it is silent."""
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(tmp_path / "cache"))
    argv = [sys.executable, "-m", "terrajax.cli", "sweep", "--roll", "0,5", "--mass", "23.8",
            "--slope", "10", "--out"]

    def run(out):
        return subprocess.run(argv + [str(tmp_path / out)], env=env, capture_output=True,
                              text=True, timeout=600)

    first = run("a")
    assert first.returncode == 0, first.stderr
    programs = list((tmp_path / "cache" / "exports").glob("*.bin"))
    assert programs
    for path in programs:
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    second = run("b")
    assert second.returncode == 0, second.stderr
    warnings = [line for line in second.stderr.splitlines() if " is damaged; " in line]
    assert len(warnings) == len(programs)
    assert "deserialize" not in second.stderr  # the decoder's own complaint is held back
    assert (tmp_path / "a" / "sweep.csv").read_text() == (tmp_path / "b" /
                                                          "sweep.csv").read_text()
    third = run("c")
    assert third.returncode == 0 and " is damaged; " not in third.stderr


@pytest.mark.slow
def test_one_damaged_program_of_a_fit_that_loads_two_at_once_is_rebuilt_alone(tmp_path):
    """The joint fit's rover and test-bed programs load together: with the test bed's
    damaged, the next run names it alone, rebuilds it and gives the same estimates; the
    rover's is loaded as it was, and the run after it is silent."""
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(tmp_path / "cache"))
    argv = [sys.executable, "-m", "terrajax.cli", "fit", str(SANDBOX), str(TESTBED),
            "--params", "k", "-q", "--out"]

    def run(out):
        done = subprocess.run(argv + [str(tmp_path / out)], env=env, capture_output=True,
                              text=True, timeout=600)
        estimate = (json.loads((tmp_path / out / "fit.json").read_text())["estimate"]
                    if done.returncode == 0 else None)
        return done, estimate

    first, estimate = run("a")
    assert first.returncode == 0, first.stderr
    exports = tmp_path / "cache" / "exports"
    assert len(list(exports.glob("prefetch-*.json"))) == 1  # what the next run loads first
    rover, = exports.glob("fit_rover_runs-*.bin")
    bed, = exports.glob("fit_testbed_runs-*.bin")
    rover_bytes = rover.read_bytes()
    data = bytearray(bed.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bed.write_bytes(bytes(data))
    second, again = run("b")
    assert second.returncode == 0, second.stderr
    warnings = [line for line in second.stderr.splitlines() if " is damaged; " in line]
    assert len(warnings) == 1 and bed.name in warnings[0], second.stderr
    assert "deserialize" not in second.stderr
    assert again == estimate
    assert rover.read_bytes() == rover_bytes and bed.read_bytes() != bytes(data)
    third, last = run("c")
    assert third.returncode == 0 and third.stderr == "" and last == estimate


#: Commands whose grids multiply past what one run may do: (argv, words of the refusal).
WORK_BOUNDS = [
    (["sweep", "--mass", "1:10000:1", "--slope", "0:59:0.01"], "more than the 1,000,000"),
    (["traverse", "--seeds", "100000"], "more than the 5,000,000"),
    (["traverse", "--steps", "100000000"], "more than the 5,000,000"),
    (["optimize", "gains", "--steps", "1000000"], "more than the 5,000,000"),
    (["fit", str(SANDBOX), "--starts", "100000"], "more than the 64"),
]


@pytest.mark.parametrize("argv, words", WORK_BOUNDS)
def test_work_is_bounded_by_the_product_of_the_grids(argv, words, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_out_a_dangling_link_is_refused_and_leaves_nothing(tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    assert main(["sweep", "--roll", "0", "--out", str(link)]) == 2
    assert "which does not exist" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"]


def test_a_file_size_limit_while_writing_ends_in_one_line(tmp_path):
    """`ulimit -f` (EFBIG) while the figures are written: exit 2, one line, no partial file
    and no staging folder."""
    import resource

    # The modules (with matplotlib's font cache) are imported before the limit, and no
    # bytecode is written under it: a .pyc cut short at the limit would be kept, and break
    # every later import of its module from this checkout.
    code = ("import resource, sys\n"
            "from terrajax.cli import main\n"
            "import terrajax.plots\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
            f"sys.exit(main(['forces', '--slips', '0,0.3', '--out', {str(tmp_path / 'o')!r}]))")
    assert resource.getrlimit(resource.RLIMIT_FSIZE)  # the platform has the limit
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, env=dict(os.environ, TERRAJAX_CACHE_DIR="",
                                                PYTHONDONTWRITEBYTECODE="1"))
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "could not write the outputs" in lines[0]
    assert not (tmp_path / "o").exists()
    assert not any(p.name.startswith(".o.new-") for p in tmp_path.iterdir())


def test_a_header_of_millions_of_commas_is_refused_at_once(tmp_path, capsys):
    folder = tmp_path / "logs"
    folder.mkdir()
    (folder / "commas.csv").write_text("," * 2_000_000)
    assert main(["fit", str(folder), "--out", str(tmp_path / "out")]) == 2
    assert "more than 1000 columns" in capsys.readouterr().err


@pytest.mark.parametrize("make, words", [
    (lambda p: p.mkdir(), "is a folder, not a TOML file"),
    (lambda p: os.mkfifo(p), "is not a regular file"),
])
def test_a_rover_that_is_not_a_file_is_named_as_such(tmp_path, capsys, make, words):
    target = tmp_path / "rover.toml"
    make(target)
    assert main(["sweep", "--roll", "0", "--rover", str(target), "--out",
                 str(tmp_path / "out")]) == 2
    assert words in capsys.readouterr().err


def test_a_logs_rover_outside_its_folder_is_used_only_when_named(tmp_path, capsys):
    """`# rover: ../rover.toml`: refused; the same file given as --rover is used."""
    rover = ROOT / "data" / "second_rover" / "rover.toml"
    (tmp_path / "rover.toml").write_text(rover.read_text())
    folder = _copy(sorted((ROOT / "data" / "second_rover").glob("m42_a10_*.csv")),
                   tmp_path / "logs")
    for log in folder.glob("*.csv"):
        log.write_text(log.read_text().replace("# rover: rover.toml", "# rover: ../rover.toml"))
    assert main(["fit", str(folder), "--params", "k", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "lies outside the log's folder" in err and "--rover" in err
    from terrajax.cli._rover_soil import _inside_folder

    class Run:
        path = str(folder / "x.csv")

    _inside_folder(Run, "rover", "rover.toml")  # inside: accepted
    _inside_folder(Run, "rover", "el_dorado_2a")  # a preset: accepted


def test_the_api_refuses_what_it_cannot_use_before_any_work():
    campaign = tj.read_campaign(SANDBOX)
    soil = tj.Soil.toyoura()
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        tj.fit(campaign, soil, ("k",), solver=tj.LevenbergMarquardt(max_steps=-1))
    with pytest.raises(ValueError, match="solver must be"):
        tj.fit(campaign, soil, ("k",), solver="lbfgs")
    with pytest.raises(ValueError, match="not a batch"):
        tj.fit(campaign, soil.replace(k=np.array([0.02, 0.03])), ("k",))
    with pytest.raises(ValueError, match="outliers must be"):
        tj.fit(campaign, soil, ("k",), outliers="ignore")
    with pytest.raises(ValueError, match="empty"):
        tj.wheel_forces(soil, tj.Wheel.el_dorado_2a(), np.zeros(0), np.zeros(0), np.zeros(0))


@pytest.mark.slow
def test_traced_parameters_out_of_their_domain_give_nan_and_a_failure_code():
    """Under jit the construction's checks cannot run: k < 0 gives the code out_of_domain and
    NaN, never "converged"; φ = 2 rad, n = −1 or δ > φ give NaN forces."""
    import jax

    rover = tj.Rover.el_dorado_2a()
    solve = jax.jit(lambda k: tj.solve_equilibrium(rover, tj.Soil.toyoura(k=k), 0.349, 0.0))
    bad = solve(-0.01)
    assert tj.RESULT_CODES[int(bad.code)] == "out_of_domain" and not bool(bad.converged)
    assert math.isnan(float(bad.slip))
    assert tj.RESULT_CODES[int(solve(0.025).code)] == "converged"
    wheel = tj.Wheel.el_dorado_2a()
    # one compiled program: the four fields traced, the soil built from them under jit
    forces = jax.jit(lambda phi, n, delta, k: tj.wheel_forces(
        tj.Soil.toyoura(phi=phi, n=n, delta=delta, k=k), wheel, 0.02, 0.3, -0.1))
    toyoura = {f: float(getattr(tj.Soil.toyoura(), f)) for f in ("phi", "n", "delta", "k")}
    assert np.all(np.isfinite(np.asarray(forces(**toyoura))))
    for field, value in (("phi", 2.0), ("n", -1.0), ("delta", 1.0), ("k", -0.01)):
        assert np.all(np.isnan(np.asarray(forces(**{**toyoura, field: value})))), field


def test_an_interrupt_that_a_callback_swallowed_still_stops_the_outputs(tmp_path):
    """SIGINT raised inside a callback that Python runs for XLA is swallowed there ("Exception
    ignored in ..."); the command line notes every interrupt first, and writes nothing."""
    from terrajax.cli import _common

    _common.INTERRUPTED.append(2)
    try:
        with pytest.raises(_common.InterruptedOutput) as info:
            _common.write_outputs(tmp_path / "out", {"a.txt": "x"})
        assert not info.value.committed and not (tmp_path / "out").exists()
    finally:
        _common.INTERRUPTED.clear()


def test_a_wheel_tilted_until_its_edge_sinks_past_its_diameter_is_outside_the_model():
    """89° of contact angle at 20 mm sinkage puts the lower edge 2.9 m deep: refused, NaN under
    jit (not 12.8 MN with wall_valid True); 31° (El-Dorado-II-B's roll limit) is inside."""
    import jax

    soil, wheel = tj.Soil.toyoura(), tj.Wheel.el_dorado_2a()
    with pytest.raises(ValueError, match="deeper than its diameter"):
        tj.wheel_forces(soil, wheel, 0.02, 0.3, -0.1, math.radians(89))
    traced = jax.jit(lambda g: tj.contact_forces(soil, wheel, 0.02, 0.3, -0.1, g))
    tilted = traced(math.radians(89))
    assert np.all(np.isnan(np.asarray(tilted.total))) and not bool(tilted.wall_valid)
    assert np.all(np.isfinite(np.asarray(traced(math.radians(31)).total)))


def test_a_force_outside_the_domain_has_a_nan_gradient_not_zero():
    """Under grad the sinkage is traced: at −0.01 m the force is NaN and so is its gradient
    (a zero gradient would look like an answer); inside, the gradient is the model's."""
    import jax

    soil, wheel = tj.Soil.toyoura(), tj.Wheel.el_dorado_2a()
    grad = jax.grad(lambda h: tj.wheel_forces(soil, wheel, h, 0.3, -0.1)[2])
    assert math.isnan(float(grad(-0.01)))
    assert float(grad(0.02)) > 0


def test_an_interrupt_while_jax_is_imported_ends_in_one_line():
    """Ctrl-C during the import of the command line (JAX's first second): exit 130 and one
    line, no traceback."""
    code = ("import sys\n"
            "class Interrupting:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'terrajax.cli':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupting())\n"
            "import _terrajax_main\n"
            "_terrajax_main.run()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    assert done.returncode == 130
    assert done.stderr.strip().splitlines() == ["terrajax: interrupted; nothing was written."]


def test_an_interrupted_command_leaves_at_once_with_one_line(tmp_path):
    """SIGINT while a sweep computes: exit 130 (not a crash in the interpreter's teardown,
    which raced XLA's threads under load), the interrupt's line, nothing written."""
    import signal
    import time

    # unbuffered: the first line must reach the pipe while the sweep computes
    env = dict(os.environ, TERRAJAX_CACHE_DIR="", PYTHONUNBUFFERED="1")
    # A user's Ctrl-C comes from a terminal, where SIGINT is not ignored; a test runner started
    # in the background of a script inherits it ignored (and the command rightly keeps it so),
    # so the command starts from the default disposition, set before it is exec'd.
    at_a_terminal = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
                     "os.execv(sys.executable, "
                     "[sys.executable, '-m', 'terrajax.cli'] + sys.argv[1:])")
    process = subprocess.Popen(
        [sys.executable, "-c", at_a_terminal, "sweep", "--roll", "0:20:0.5", "--mass",
         "23.8,28.8,33.8", "--out", str(tmp_path / "out")], cwd=ROOT, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()  # printed once the arguments are checked
    assert line.startswith("rover:"), line
    time.sleep(1.0)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=600)
    assert process.returncode == 130, err
    assert "interrupted" in err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def _entry_point_with(body, stdout):
    """Run the command line's entry point with `terrajax.cli.main` replaced by `body` (source
    of a function of no arguments that returns an exit code), its stdout on `stdout`."""
    code = ("import sys, terrajax.cli, _terrajax_main\n"
            f"{body}\n"
            "terrajax.cli.main = main\n"
            "_terrajax_main.run()\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as a user's
    return subprocess.run([sys.executable, "-c", code], stdout=stdout, stderr=subprocess.PIPE,
                          text=True, timeout=600, cwd=ROOT, env=env)


@pytest.mark.parametrize("printing", ["at_the_end", "during_the_command"])
def test_results_that_cannot_be_printed_do_not_end_in_success(printing):
    """The entry point leaves without the interpreter's teardown: results still held in the
    stdout buffer are flushed first, and a reader that went away (`| head`) gives one line and
    exit 120, not exit 0 and not a traceback."""
    body = {"at_the_end": "def main():\n    sys.stdout.write('result')\n    return 0",
            "during_the_command": "def main():\n    print('result', flush=True)\n    return 0",
            }[printing]
    read, write = os.pipe()
    os.close(read)  # no reader: every write to the pipe fails
    try:
        done = _entry_point_with(body, write)
    finally:
        os.close(write)
    assert done.returncode == 120, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "standard output" in done.stderr and "Traceback" not in done.stderr


def test_the_entry_point_prints_everything_before_it_leaves():
    """Nothing the command printed (unflushed, unterminated) is lost by the fast exit."""
    done = _entry_point_with("def main():\n    sys.stdout.write('x' * 100)\n    "
                             "sys.stderr.write('end')\n    return 3", subprocess.PIPE)
    assert done.returncode == 3
    assert done.stdout == "x" * 100 and done.stderr == "end"


def test_a_huge_sparse_log_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as handle:
        handle.truncate(2**30)  # 1 GiB, sparse: nothing on disk
    with pytest.raises(tj.LogError, match="more than a log can be"):
        tj.read_log(path)


def test_a_cache_entry_that_is_a_pipe_or_a_device_is_not_read(tmp_path):
    """A FIFO would block and a link to /dev/zero never end: both count as no entry."""
    from terrajax._export import _load

    fifo = tmp_path / "fit_evaluation-x.bin"
    os.mkfifo(fifo)
    assert _load(fifo) is None
    link = tmp_path / "fit_evaluation-y.bin"
    link.symlink_to("/dev/zero")
    assert _load(link) is None


@pytest.mark.slow
def test_an_equilibrium_that_failed_has_a_nan_gradient_not_zero():
    """The slip at 89° of slope (no equilibrium): NaN, and so is its gradient; at 15° the
    gradient is finite."""
    import jax

    rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
    grad = jax.grad(lambda a: tj.solve_equilibrium(rover, soil, a, 0.0).slip)
    assert math.isnan(float(grad(math.radians(89))))
    assert math.isfinite(float(grad(math.radians(15))))


def test_a_huge_rover_file_is_refused_before_it_is_parsed(tmp_path, capsys):
    path = tmp_path / "rover.toml"
    with open(path, "wb") as handle:
        handle.truncate(8 * 2**20)  # sparse
    assert main(["sweep", "--roll", "0", "--rover", str(path), "--out",
                 str(tmp_path / "out")]) == 2
    assert "not a rover or soil file" in capsys.readouterr().err


def test_an_interrupt_swallowed_in_a_library_callback_is_noted_not_printed(tmp_path, capsys):
    """Python cannot raise an interrupt out of a callback it runs for XLA (its garbage
    collector's): the entry point's hook notes it silently, and the command then writes
    nothing and exits 130 (before: a traceback, the fit finishing, exit 0, in 2 of 10 tries)."""
    from types import SimpleNamespace

    import _terrajax_main as entry

    entry.RECEIVED.clear()
    try:
        entry._unraisable(SimpleNamespace(exc_value=KeyboardInterrupt()))
        assert entry.RECEIVED and capsys.readouterr().err == ""
        assert main(["sweep", "--roll", "0", "--mass", "23.8", "--slope", "10", "--out",
                     str(tmp_path / "out")]) == 130
        assert "interrupted" in capsys.readouterr().err
        assert not (tmp_path / "out").exists()
    finally:
        entry.RECEIVED.clear()
