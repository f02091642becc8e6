"""Programs kept across processes (`terrajax._export`): exported once, loaded after, the same
results; keyed by shapes and static arguments; a read-only or corrupt cache still runs."""

import os

import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax import _export


def program(soil, x, power):
    return (soil.k * x**power, jnp.sum(x) * soil.phi)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setattr(_export, "_LOADED", {})
    monkeypatch.setattr(_export, "_PREFETCHING", {})
    monkeypatch.setattr(_export, "_USED", {})
    _export.set_cache_dir(tmp_path)
    yield tmp_path / "exports"
    _export.set_cache_dir(None)


def test_exported_program_is_stored_reloaded_and_gives_the_same_results(cache):
    soil = tj.Soil.toyoura()
    x = jnp.linspace(0.0, 1.0, 5)
    expected = program(soil, x, 2)
    first = _export.exported("toy", program, (soil, x, 2))
    files = sorted(cache.iterdir())
    assert len(files) == 1 and files[0].name.startswith("toy-")
    _export._LOADED.clear()  # as a new process: from the file
    second = _export.exported("toy", program, (soil, x, 2))
    for a, b, c in zip(first, second, expected, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
        np.testing.assert_array_equal(np.asarray(b), np.asarray(c))
    # another static argument or shape is another program
    _export.exported("toy", program, (soil, x, 3))
    _export.exported("toy", program, (soil, jnp.ones(7), 2))
    assert len(list(cache.iterdir())) == 3
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]  # no temporary left


def test_a_callback_waits_for_the_next_program_to_compile_or_load(cache, monkeypatch):
    """`before_next_call`: run once, after the tracing and before the first call of a program
    not yet loaded (stored anew, or loaded from the file), not by a program already loaded."""
    monkeypatch.setattr(_export, "_BEFORE_NEXT_CALL", [])
    soil, x = tj.Soil.toyoura(), jnp.arange(3.0)
    calls, trace = [], []

    def traced(soil, x, power):
        trace.append(len(calls))  # how many callbacks had run when this was traced
        return program(soil, x, power)

    _export.before_next_call(lambda: calls.append("stored"))
    _export.exported("toy", traced, (soil, x, 2))
    assert calls == ["stored"] and trace and trace[0] == 0  # after the tracing
    _export.before_next_call(lambda: calls.append("loaded"))
    _export.exported("toy", traced, (soil, x, 2))  # already loaded: nothing compiles
    assert calls == ["stored"]
    _export._LOADED.clear()  # as a new process: from the file
    _export.exported("toy", traced, (soil, x, 2))
    assert calls == ["stored", "loaded"]
    _export.before_next_call(lambda: calls.append("never"))
    _export.clear_before_next_call()
    _export._LOADED.clear()
    _export.exported("toy", traced, (soil, x, 2))
    assert calls == ["stored", "loaded"]


def test_a_corrupt_entry_is_exported_anew(cache):
    soil = tj.Soil.toyoura()
    x = jnp.arange(3.0)
    _export.exported("toy", program, (soil, x, 2))
    (entry,) = cache.iterdir()
    entry.write_bytes(b"not a program")
    _export._LOADED.clear()
    out = _export.exported("toy", program, (soil, x, 2))
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(program(soil, x, 2)[0]))
    assert entry.read_bytes() != b"not a program"


@pytest.mark.parametrize("kept", [True, False])
def test_compiler_options_reach_the_compilation(kept, tmp_path, monkeypatch):
    # XLA refuses an option it does not know: reaching it proves that the options are passed
    # on, from a stored program, a loaded one and without a cache folder alike.
    monkeypatch.setattr(_export, "_LOADED", {})
    _export.set_cache_dir(tmp_path if kept else None)
    try:
        soil, x = tj.Soil.toyoura(), jnp.arange(4.0)
        known = {"xla_cpu_use_fusion_emitters": False}
        out = _export.exported("toy", program, (soil, x, 2), compiler_options=known)
        np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(program(soil, x, 2)[0]))
        for clear in (False, True):
            if clear:
                _export._LOADED.clear()  # as a new process: from the file
            with pytest.raises(Exception, match="xla_no_such_option"):
                _export.exported("toy", program, (soil, x, 2),
                                 compiler_options={"xla_no_such_option": True})
    finally:
        _export.set_cache_dir(None)


def other_program(soil, x, power):
    return (jnp.cumsum(x) ** power * soil.c,)


def _no_programs_yet(monkeypatch, folder):
    """As a new process with `folder` as its cache folder (None: none): nothing loaded or
    compiled yet."""
    monkeypatch.setattr(_export, "_LOADED", {})
    monkeypatch.setattr(_export, "_COMPILED", {})
    _export.set_cache_dir(folder)


def _toy_requests(power):
    """(soil, x, the requests of `program` and `other_program` at them and `power`)."""
    soil, x = tj.Soil.regolith_simulant(), jnp.arange(1.0, 6.0)
    return soil, x, [("toy", program, (soil, x, power), tuple, None),
                     ("other", other_program, (soil, x, power), tuple, None)]


@pytest.fixture
def compile_threads():
    """The names of the threads on which XLA compiled something, as it happens (JAX's
    compile log); the cache folder is unset afterwards."""
    import logging

    import jax

    names = []

    class Threads(logging.Handler):
        def emit(self, record):
            if "Finished XLA compilation of" in record.getMessage():
                names.append(record.threadName)

    handler, logger = Threads(), logging.getLogger("jax")
    logger.addHandler(handler)
    jax.config.update("jax_log_compiles", True)
    try:
        yield names
    finally:
        jax.config.update("jax_log_compiles", False)
        logger.removeHandler(handler)
        _export.set_cache_dir(None)


@pytest.mark.parametrize("kept", [True, False])
def test_programs_asked_for_together_compile_on_threads_and_give_their_own_results(
        kept, tmp_path, monkeypatch, compile_threads):
    """`exported_together`: each program's results are its own alone, in order; those not
    compiled yet in the process compile on threads of their own (stored anew, loaded from
    the files, and without a cache folder alike), and once compiled, nothing compiles again."""
    _no_programs_yet(monkeypatch, tmp_path if kept else None)
    compiled_on = compile_threads
    power = 5 if kept else 6  # a static argument no other test compiles with
    soil, x, requests = _toy_requests(power)
    expected = [program(soil, x, power), other_program(soil, x, power)]
    compiled_on.clear()
    for as_new_process in (False, True) if kept else (False,):
        if as_new_process:
            _export._LOADED.clear()  # from the files
        compiled_on.clear()
        outs = _export.exported_together(requests)
        for out, want in zip(outs, expected, strict=True):
            assert len(out) == len(want)
            for a, b in zip(out, want, strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert sorted(compiled_on) == ["terrajax-compile-other", "terrajax-compile-toy"]
    compiled_on.clear()
    _export.exported_together(requests)  # both compiled already
    assert compiled_on == []


@pytest.mark.parametrize("kept", [True, False])
def test_a_program_fed_by_another_compiles_beside_it_and_runs_on_its_outputs(
        kept, tmp_path, monkeypatch, compile_threads):
    """`exported_programs`: a program whose input is another's output compiles beside it, on
    a thread of its own, from an input of that shape; each then runs on the actual inputs
    with its own results and nothing compiles again; an input of another shape compiles a
    program of its own."""
    _no_programs_yet(monkeypatch, tmp_path if kept else None)
    compiled_on = compile_threads
    soil, x = tj.Soil.regolith_simulant(), jnp.arange(1.0, 6.0)
    power = 7 if kept else 8  # a static argument no other test compiles with
    placeholder, shorter = jnp.zeros(5), jnp.arange(1.0, 4.0)
    fed_expected, = other_program(soil, x, power)
    expected = program(soil, fed_expected, power)
    expected_shorter = program(soil, shorter, power)
    compiled_on.clear()
    first, second = _export.exported_programs([
        ("first", other_program, (soil, x, power), tuple, None),
        ("second", program, (soil, placeholder, power), tuple, None)])
    assert sorted(compiled_on) == ["terrajax-compile-first", "terrajax-compile-second"]
    compiled_on.clear()
    fed, = first(soil, x, power)
    fed = np.asarray(fed)
    out = second(soil, fed, power)
    assert compiled_on == []
    np.testing.assert_array_equal(fed, np.asarray(fed_expected))
    for a, b in zip(out, expected, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    out = second(soil, shorter, power)
    assert len(compiled_on) == 1
    for a, b in zip(out, expected_shorter, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("kept", [True, False])
def test_a_started_program_runs_its_executable_on_a_thread_with_its_own_results(
        kept, tmp_path, monkeypatch, compile_threads):
    """`Program.start`: two programs started at once each give their own results, as when
    called; the thread runs the executable compiled for the request's arguments, tracing and
    compiling nothing (JAX's configuration is per thread), and a program's error is raised
    on the thread that waits for it."""
    _no_programs_yet(monkeypatch, tmp_path if kept else None)
    compiled_on = compile_threads
    _soil, _x, requests = _toy_requests(9 if kept else 10)  # a power no other test uses
    programs = _export.exported_programs(requests)
    expected = [p(*r[2]) for p, r in zip(programs, requests, strict=True)]
    compiled_on.clear()

    def refuse(*args, **kwargs):
        raise AssertionError("traced on the program's thread")

    monkeypatch.setattr(_export, "jitted", refuse)
    monkeypatch.setattr(_export, "exported_programs", refuse)
    waits = [p.start() for p in programs]
    for wait, want in zip(waits, expected, strict=True):
        out = wait()
        assert len(out) == len(want)
        for a, b in zip(out, want, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert compiled_on == []

    def failing_executable():
        def run():
            raise RuntimeError("the program failed")
        return run

    wait = _export.Program(requests[0], failing_executable).start()
    with pytest.raises(RuntimeError, match="the program failed"):
        wait()


def test_without_a_cache_folder_it_is_a_plain_jit():
    soil = tj.Soil.toyoura()
    out = _export.exported("toy", program, (soil, jnp.arange(3.0), 2))
    np.testing.assert_allclose(np.asarray(out[1]), 3.0 * float(soil.phi))


LAPACK_PROBE = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
import os

import jax.numpy as jnp
import numpy as np
from terrajax import _export
_export.set_cache_dir(sys.argv[1])
a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 1.0], [0.5, 1.0, 2.0]])
b = np.array([1.0, -2.0, 3.0])
solved, eigenvalues = _export.exported(
    "lapack", lambda a, b: (jnp.linalg.solve(a, b), jnp.linalg.eigh(a)[0]), (a, b))
print("scipy.linalg imported:", "scipy.linalg" in sys.modules)
print("left in sys.modules:", [m for m in sys.modules if m.startswith("scipy.linalg")])
np.testing.assert_allclose(np.asarray(solved), np.linalg.solve(a, b), rtol=1e-14)
np.testing.assert_allclose(np.asarray(eigenvalues), np.linalg.eigvalsh(a), rtol=1e-14)
import scipy.linalg
import scipy.linalg.cython_lapack  # SciPy's own import still works after the shortcut
np.testing.assert_allclose(scipy.linalg.lu_solve(scipy.linalg.lu_factor(a), b), solved,
                           rtol=1e-14)
print("ok")
"""


def test_lapack_kernels_load_without_importing_scipy_linalg(tmp_path):
    """An exported program's LAPACK calls (solve, eigh) give NumPy's values in a fresh process
    that never imported `scipy.linalg` (the start-up shortcut of `_load_lapack_kernels`), and
    SciPy's own import works afterwards."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", LAPACK_PROBE, str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "scipy.linalg imported: False" in done.stdout
    assert "left in sys.modules: []" in done.stdout
    assert done.stdout.strip().endswith("ok")


def test_a_program_remembered_by_one_run_is_loaded_ahead_by_the_next(cache, monkeypatch):
    """`remember` then `prefetch` (as the next process): the program is loaded on a thread
    before it is asked for, `exported` then neither loads nor exports it, the results are
    the same, and a callback waiting for the next program still runs."""
    import threading

    soil, x = tj.Soil.toyoura(), jnp.arange(1.0, 4.0)
    expected = program(soil, x, 3)
    _export.prefetch("one-run")
    _export.exported("toy", program, (soil, x, 3))
    _export.remember("one-run")
    assert (cache / "prefetch-one-run.json").is_file()
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]  # no temporary left

    _export._LOADED.clear()  # as a new process
    _export.prefetch("one-run")
    (thread,) = _export._PREFETCHING.values()
    assert isinstance(thread, threading.Thread)
    thread.join()
    assert len(_export._LOADED) == 1
    _export._PREFETCHING.clear()

    def refuse(*args, **kwargs):
        raise AssertionError("loaded again although loaded ahead")

    monkeypatch.setattr(_export, "_compile_together", refuse)
    monkeypatch.setattr(_export, "_BEFORE_NEXT_CALL", [])
    calls = []
    _export.before_next_call(lambda: calls.append("ran"))
    _export.prefetch("one-run")  # loaded already: nothing started
    assert not _export._PREFETCHING
    _export._LOADED.clear()
    _export.prefetch("one-run")
    out = _export.exported("toy", program, (soil, x, 3))
    assert calls == ["ran"] and not _export._PREFETCHING
    for a, b in zip(out, expected, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_program_changed_since_it_was_remembered_is_not_loaded_ahead(cache):
    """A program file that differs from the one recorded (damaged, or replaced) is left to
    `exported`, which rebuilds it; a recorded list that is not one, a FIFO in its place, or
    none, starts nothing."""
    soil, x = tj.Soil.toyoura(), jnp.arange(1.0, 5.0)
    _export.prefetch("changed")
    _export.exported("toy", program, (soil, x, 2))
    _export.remember("changed")
    (entry,) = [p for p in cache.iterdir() if p.suffix == ".bin"]
    entry.write_bytes(b"not a program")
    _export._LOADED.clear()
    _export.prefetch("changed")
    for thread in _export._PREFETCHING.values():
        thread.join()
    assert not _export._LOADED
    _export._PREFETCHING.clear()
    out = _export.exported("toy", program, (soil, x, 2))
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(program(soil, x, 2)[0]))
    assert entry.read_bytes() != b"not a program"
    for text in ("", "[{]", '[{"name": "../../x", "key": "k", "options": [], "sha256": ""}]',
                 '{"name": 1}'):
        (cache / "prefetch-bad.json").write_text(text)
        _export._LOADED.clear()
        _export.prefetch("bad")
        assert not _export._PREFETCHING
    _export.prefetch("never-recorded")
    assert not _export._PREFETCHING
    os.mkfifo(cache / "prefetch-fifo.json")  # would block a reader
    _export.prefetch("fifo")
    assert not _export._PREFETCHING


def test_the_signature_of_a_run_follows_its_arguments_and_files_not_its_output(tmp_path):
    """`run_signature`: the same for another --out or --quiet; another for another parameter
    or a log that changed."""
    import os
    from argparse import Namespace

    from terrajax.cli._common import run_signature

    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "run1.csv").write_text("slip,slip_angle\n0.1,0.2\n")

    def signature(**changed):
        fields = dict(folders=[str(logs)], params="k,delta", out="a", quiet=False)
        return run_signature(Namespace(**{**fields, **changed}))

    first = signature()
    assert signature(out="b", quiet=True) == first
    assert signature(params="k") != first
    (logs / "run1.csv").write_text("slip,slip_angle\n0.1,0.25\n")
    os.utime(logs / "run1.csv", ns=(1, 1))
    assert signature() != first
    (logs / "run2.csv").write_text("slip,slip_angle\n0.1,0.2\n")
    assert signature() != signature(folders=[str(logs / "run1.csv")])
