"""The command line's jobs of this tree against another tree's: fresh processes, alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/startup_ab.py /tmp/base [testbed joint fit design] [--rounds 2] [--warm 2]

Each round runs each job (`benchmarks/startup.py`'s COMMANDS) in the other tree and in this
one, one after the other, as `python -m terrajax.cli ...` in the tree's folder with the tree
on `PYTHONPATH` (so any commit runs the same way), each time with a new, empty
`TERRAJAX_CACHE_DIR`: once with the cache empty, then `--warm` times with it filled. Prints the wall
times per round, job and tree; a job that fails in either tree ends the benchmark (exit 1).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
from _ab import HERE, machine  # noqa: E402
from startup import COMMANDS  # noqa: E402


def timed_run(tree: Path, job: str, cache: Path, out: Path) -> float:
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "terrajax.cli", *COMMANDS[job], "--out",
                           str(out)], cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"{job} failed in {tree} (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return wall


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("jobs", nargs="*", choices=list(COMMANDS),
                        help="jobs to run (default: testbed joint fit design)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--warm", type=int, default=2, help="runs with the cache filled")
    args = parser.parse_args(argv)
    jobs = args.jobs or ["testbed", "joint", "fit", "design"]
    trees = {"base": args.base.resolve(), "this tree": HERE}
    for tree in trees.values():
        if not (tree / "terrajax" / "cli").is_dir():
            sys.exit(f"{tree} has no terrajax/cli")
    work = Path(tempfile.mkdtemp(prefix="terrajax-startup-ab-"))
    try:
        for round_ in range(1, args.rounds + 1):
            for job in jobs:
                for name, tree in trees.items():
                    run = work / f"{round_}-{job}-{name.replace(' ', '-')}"
                    walls = [timed_run(tree, job, run / "cache", run / f"out-{i}")
                             for i in range(1 + args.warm)]
                    filled = ", ".join(f"{w:.1f}" for w in walls[1:])
                    print(f"round {round_} {job:8s} {name:10s}: empty cache {walls[0]:.1f} s, "
                          f"filled {filled} s", flush=True)
                    shutil.rmtree(run, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
