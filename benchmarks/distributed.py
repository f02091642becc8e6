"""A sweep across processes (`jax.distributed` on localhost) against one process.

    python benchmarks/distributed.py [--conditions 8192] [--processes 2]

The same random conditions (slope 0–30°, roll −10° to 31°, mass 15–45 kg, Toyoura sand) are
solved by `solve_conditions` in fresh processes, each timed after a first call that compiles:

- one process, one CPU device (the baseline);
- one process with the cores split into devices (`--xla_force_host_platform_device_count`),
  the chunks sharded over them;
- P processes of one device each, the coordinator on 127.0.0.1, each solving its share of
  the chunks; the time is process 0's, including the exchange of the results.

and the same with each process held to one core (`sched_setaffinity`), as each node of a
cluster holds its own cores: one process on one core against P processes on one core each.
It checks that every run returns the baseline's equilibria to the last digit, and prints the
ratio of each time to the baseline's (one process, unpinned) and, for the pinned runs, to
one process on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time

import numpy as np


def conditions(count):
    rng = np.random.default_rng(0)
    return (np.radians(rng.uniform(0, 30, count)), np.radians(rng.uniform(-10, 31, count)),
            rng.uniform(15, 45, count))


def worker(count, chunk, out, coordinator=None, processes=1, process_id=0, pin=False):
    """Solve the conditions (twice: compile, then time) and save process 0's result; with
    `pin`, on one core (the process's index), as one node of a cluster would be."""
    if pin:
        os.sched_setaffinity(0, {process_id % os.cpu_count()})
    import jax

    if coordinator:
        from terrajax import distributed_initialize

        distributed_initialize(coordinator, processes, process_id)
    jax.config.update("jax_enable_x64", True)
    import terrajax as tj

    rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
    slope, roll, mass = conditions(count)
    tj.solve_conditions(rover, soil, slope[:chunk], roll[:chunk], mass[:chunk],
                        chunk_size=chunk)  # compile
    start = time.perf_counter()
    eq = tj.solve_conditions(rover, soil, slope, roll, mass, chunk_size=chunk)
    elapsed = time.perf_counter() - start
    if jax.process_index() == 0:
        np.savez(out, slip=eq.slip, slip_angle=eq.slip_angle, code=eq.code,
                 sinkage_uphill=eq.sinkage_uphill, sinkage_downhill=eq.sinkage_downhill)
        print(json.dumps({"seconds": elapsed, "devices": len(jax.devices())}))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(args, out, processes=1, devices=1, pin=False):
    env = dict(os.environ)
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    base = [sys.executable, __file__, "--worker", "--conditions", str(args.conditions),
            "--chunk", str(args.chunk), "--out", out] + (["--pin"] if pin else [])
    if processes == 1:
        runs = [subprocess.Popen(base, env=env, stdout=subprocess.PIPE, text=True)]
    else:
        coordinator = f"127.0.0.1:{_free_port()}"
        runs = [subprocess.Popen(base + ["--coordinator", coordinator, "--processes",
                                         str(processes), "--process-id", str(i)],
                                 env=env, stdout=subprocess.PIPE, text=True)
                for i in range(processes)]
    outputs = [r.communicate()[0] for r in runs]
    if any(r.returncode for r in runs):
        raise SystemExit(f"a worker failed: {[r.returncode for r in runs]}")
    return json.loads(outputs[0].strip().splitlines()[-1])["seconds"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--conditions", type=int, default=8192)
    parser.add_argument("--chunk", type=int, default=1024)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--pin", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--coordinator", help=argparse.SUPPRESS)
    parser.add_argument("--process-id", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.conditions, args.chunk, args.out, args.coordinator, args.processes,
               args.process_id, args.pin)
        return
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cases = [("1 process, 1 device", 1, 1, False),
                 (f"1 process, {args.processes} devices", 1, args.processes, False),
                 (f"{args.processes} processes, 1 device each", args.processes, 1, False),
                 ("1 process on 1 core", 1, 1, True),
                 (f"{args.processes} processes, 1 core each", args.processes, 1, True)]
        results = {}
        for label, processes, devices, pin in cases:
            out = os.path.join(tmp, f"{processes}-{devices}-{pin}.npz")
            results[label] = (_launch(args, out, processes, devices, pin), np.load(out))
        base_time, base = results[cases[0][0]]
        one_core = results["1 process on 1 core"][0]
        print(f"{args.conditions} conditions, chunks of {args.chunk} "
              f"({os.cpu_count()} cores, float64)")
        for (label, _, _, pin), (seconds, eq) in zip(cases, results.values(), strict=True):
            same = all(np.array_equal(eq[k], base[k], equal_nan=True) for k in base.files)
            ratio = (one_core if pin else base_time) / seconds
            print(f"  {label:28s} {seconds:6.2f} s  {args.conditions / seconds:7.0f} solves/s  "
                  f"{ratio:4.2f}x {'one core' if pin else 'the baseline'}  "
                  f"{'identical' if same else 'different'} results")


if __name__ == "__main__":
    main()
