"""Is dt = 1 s fine enough for the traverses? Final deviations at dt = 1 s against 0.5 s.

    python experiments/time_step_check.py [--seeds 16]

Runs El-Dorado-II-B across `--seeds` dunes (seeds 0..N-1, 8 m at 50 mm/s) with no control
and with roll control (Table 5), at dt = 1 s (220 steps at most) and dt = 0.5 s (440), and
prints the median and largest difference of the final downhill deviations.
"""

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    args = parser.parse_args()
    rover = tj.Rover.el_dorado_2b()
    controllers = tj.table5_controllers(rover)
    terrains = tj.dunes(jnp.arange(args.seeds))
    start = tj.Pose(0.0, 0.0, 0.0)
    for name in ("none", "roll"):
        finals = []
        for dt, steps in ((1.0, 220), (0.5, 440)):
            tr = tj.traverse(rover, terrains, controllers[name], start, steps, dt, goal_x=8.0)
            finals.append(np.asarray(tj.downhill_deviation(tr, start)))
        diff = np.abs(finals[0] - finals[1])
        print(f"{name:5s} |deviation(dt=1) - deviation(dt=0.5)| over {args.seeds} dunes: "
              f"median {1e3 * np.median(diff):.1f} mm, max {1e3 * diff.max():.1f} mm "
              f"(mean deviation {finals[1].mean():.3f} m at dt = 0.5 s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
