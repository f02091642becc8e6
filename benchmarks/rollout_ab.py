"""Closed-loop traverses of this tree against another tree's, in one process, calls alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/rollout_ab.py /tmp/base [--dunes 4] [--steps 120] [--repeats 5]

`tj.rollout` of El-Dorado-II-B with Table 5's roll and yaw controllers on each of `--dunes`
dunes (`tj.dune(seed)`), one jitted rollout after another, `--steps` steps of 1 s toward
x = 8 m, for both trees' libraries imported into one process (`_ab.two_libraries`): each
tree's first call (compilation included; no persistent cache is set), then the calls
alternate. Printed per tree: the seconds per rollout (best and median), Newton iterations
in all, the steps' final statuses, and the largest difference between the trees'
trajectories (x, y, heading, slip, slip angle).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _ab import alternate, machine, report, two_libraries  # noqa: E402

FIELDS = ("x", "y", "heading", "slip", "slip_angle")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("--dunes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    with two_libraries(args.base) as libraries:
        calls, results = {}, {}
        for name, tj in libraries.items():
            rover = tj.Rover.el_dorado_2b()
            controller = tj.table5_controllers(rover)["roll+yaw"]
            start = tj.Pose(0.0, 0.0, 0.0)
            terrains = [tj.dune(seed) for seed in range(args.dunes)]

            def call(tj=tj, rover=rover, controller=controller, start=start,
                     terrains=terrains):
                return [jax.block_until_ready(tj.rollout(rover, terrain, controller, start,
                                                         args.steps, 1.0, goal_x=8.0))
                        for terrain in terrains]

            began = time.perf_counter()
            trajectories = call()
            print(f"{name}: first call {time.perf_counter() - began:.1f} s (compilation "
                  "included)")
            iterations = sum(int(np.sum(t.iterations)) for t in trajectories)
            statuses = [tj.STATUS_CODES[int(t.status[-1])] for t in trajectories]
            print(f"{name}: {iterations:,} Newton iterations in all; final statuses {statuses}")
            calls[name], results[name] = call, trajectories
        for field in FIELDS:
            pairs = zip(*(results[name] for name in results), strict=True)
            worst = max(float(np.nanmax(np.abs(np.asarray(getattr(a, field)) -
                                               np.asarray(getattr(b, field)))))
                        for a, b in pairs)
            print(f"largest difference of {field}: {worst:.1e}")
        times = alternate(calls, args.repeats)
    per = args.dunes
    report(times, f"{per} rollouts of {args.steps} steps")
    for name, ts in times.items():
        print(f"{name}: {1e3 * min(ts) / per:.1f} ms per rollout best, "
              f"{1e3 * np.median(ts) / per:.1f} median")
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
