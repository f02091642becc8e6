"""A large batch of closed-loop traverses: no NaN anywhere, every stop reported by status.

    python experiments/traverse_batch.py [--seeds 256]

Runs El-Dorado-II-B across `--seeds` procedural dunes (seeds 0..N-1) under each controller
(none, roll, roll+yaw; 8 m at 50 mm/s, dt = 1 s, 220 steps at most), checks that every field of
every time step is finite, and prints the final statuses and the deviation summary.
"""

import argparse
import sys
import time

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=256)
    args = parser.parse_args()
    rover = tj.Rover.el_dorado_2b()
    controllers = tj.table5_controllers(rover)
    terrains = tj.dunes(jnp.arange(args.seeds))
    start = tj.Pose(0.0, 0.0, 0.0)
    deviations = {}
    bad = 0
    for name in ("none", "roll", "roll+yaw"):
        ctrl = controllers[name]
        t0 = time.perf_counter()
        tr = tj.traverse(rover, terrains, ctrl, start, 220, 1.0, goal_x=8.0)
        elapsed = time.perf_counter() - t0
        nonfinite = [f for f, leaf in zip(tj.Trajectory.__dataclass_fields__,
                                          jax.tree_util.tree_leaves(tr), strict=True)
                     if not np.all(np.isfinite(np.asarray(leaf)))]
        bad += len(nonfinite)
        names, counts = np.unique(tr.status_names(), return_counts=True)
        deviations[name] = np.asarray(tj.downhill_deviation(tr, start))
        print(f"{name:9s} {elapsed:6.1f} s  non-finite fields: {nonfinite or 'none'}  "
              f"statuses: {dict(zip(names.tolist(), counts.tolist(), strict=True))}  "
              f"deviation {deviations[name].mean():.3f} ± {deviations[name].std(ddof=1):.3f} m",
              flush=True)
    for name in ("roll", "roll+yaw"):
        ratio = deviations[name] / deviations["none"]
        print(f"{name:9s} ratio to none: mean {100 * ratio.mean():.1f} %, median "
              f"{100 * np.median(ratio):.1f} %, std {100 * ratio.std(ddof=1):.1f} %")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
