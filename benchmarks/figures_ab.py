"""The test-bed figure (`plots.testbed_forces`) of this tree against another tree's, in one
process, calls alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/figures_ab.py /tmp/base [--repeats 6]

The rows are the shipped campaign's (`data/testbed`: 288 runs, 4 rows of load and tilt, 4
slip angles, 4 columns with the torque), the measured means standing in for the model's
values (the drawing does not depend on them). Each call builds the figure and renders it as
`terrajax fit` writes it (PNG, 110 dpi); prints the best and median seconds per tree. The
first call of each tree is left out (fonts and caches).
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _ab import HERE, alternate, machine, report, two_libraries  # noqa: E402


def shipped_rows(tj):
    """`testbed_forces`' rows for the shipped test-bed campaign, grouped as `terrajax fit`
    groups them (`terrajax.cli._fit.testbed_rows`)."""
    from terrajax.cli._fit import testbed_rows

    bed = tj.read_testbed(HERE / "data" / "testbed")
    measured = np.stack([bed.array("drawbar_pull"), bed.array("side_force"),
                         1000 * bed.array("sinkage"), bed.array("torque")])
    error = 1.96 * np.stack([bed.array("drawbar_pull_se"), bed.array("side_force_se"),
                             1000 * bed.array("sinkage_se"), bed.array("torque_se")])
    return testbed_rows(bed, measured, error, measured)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the other tree (holding terrajax/)")
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args(argv)
    with two_libraries(args.base.resolve()) as libraries:
        rows = shipped_rows(libraries["this tree"])
        plots = {name: importlib.import_module(f"{lib.__name__}.plots")
                 for name, lib in libraries.items()}

        def draw(module):
            figure = module.testbed_forces(rows, title="the shipped test-bed runs", torque=True)
            figure.savefig(io.BytesIO(), format="png", dpi=110)

        calls = {name: (lambda m=module: draw(m)) for name, module in plots.items()}
        alternate(calls, 1)  # fonts, glyph caches
        report(alternate(calls, args.repeats), "the test-bed figure, built and rendered")
    print(f"(machine: {machine()})")


if __name__ == "__main__":
    main()
