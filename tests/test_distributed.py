"""Several processes through `jax.distributed` on localhost (one CPU device each, the
coordinator on 127.0.0.1): each solves its share, process 0 writes, and the outputs equal a
single process's to the last digit."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_processes(arguments, out, processes=2):
    """`terrajax ARGUMENTS --out OUT` in `processes` processes at once: their results."""
    port = _free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    running = [subprocess.Popen(
        [sys.executable, "-m", "terrajax.cli", *arguments, "--out", str(out),
         "--coordinator", f"127.0.0.1:{port}", "--processes", str(processes),
         "--process-id", str(i)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True) for i in range(processes)]
    outputs = [p.communicate(timeout=600) for p in running]
    return [(p.returncode, *o) for p, o in zip(running, outputs, strict=True)]


def _run_alone(arguments, out):
    return subprocess.run([sys.executable, "-m", "terrajax.cli", *arguments, "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)


def _check(results):
    for rank, (code, _, err) in enumerate(results):
        assert code == 0, (rank, err)


def test_a_sweep_in_two_processes_equals_one_process(tmp_path):
    arguments = ["sweep", "--roll", "0:20:2", "--mass", "23.8,33.8", "--slope", "10,20",
                 "--chunk", "8"]
    # alone first: the two processes then load its compiled chunk (the same program) from
    # the cache instead of both compiling it at once
    alone = _run_alone(arguments, tmp_path / "one")
    assert alone.returncode == 0, alone.stderr
    results = _run_processes(arguments, tmp_path / "two")
    _check(results)
    # process 0 prints the table; the other says it solved its share and writes nothing
    assert "44 conditions" in results[0][1]
    assert "process 1 of 2: solved its share" in results[1][2] and results[1][1].count("\n") <= 1
    assert (tmp_path / "two" / "sweep.csv").read_bytes() == \
        (tmp_path / "one" / "sweep.csv").read_bytes()


def test_a_traverse_in_two_processes_equals_one_process(tmp_path):
    """Three dunes over two processes: one process runs two, the other one (and a padding
    copy for the exchange). The single process runs with --quiet, which writes the same."""
    arguments = ["traverse", "--seeds", "3", "--steps", "12", "--controller", "roll"]
    results = _run_processes(arguments, tmp_path / "two")
    alone = _run_alone(arguments + ["--quiet"], tmp_path / "one")
    assert alone.returncode == 0, alone.stderr
    _check(results)
    for name in ("traverse_runs.csv", "traverse_seed0.csv"):
        assert (tmp_path / "two" / name).read_bytes() == (tmp_path / "one" / name).read_bytes()
    two, one = (json.loads((tmp_path / d / "traverse.json").read_text()) for d in ("two", "one"))
    assert two["controllers"] == one["controllers"]


def test_process_flags_are_checked_before_any_work(tmp_path):
    for flags, message in ((["--processes", "2"], "go together"),
                           (["--coordinator", "127.0.0.1:1", "--processes", "2",
                             "--process-id", "2"], "must lie in 0..1")):
        done = _run_alone(["sweep", "--roll", "0", *flags], tmp_path / "x")
        assert done.returncode == 2 and message in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
