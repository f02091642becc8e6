"""Closed-loop traverses per second: `traverse` (one rover at a time on CPU, the default; and
the whole batch vmapped and sharded) against one-at-a-time `rollout` calls, in one process.

    python benchmarks/rollout.py [--seeds 64] [--controllers none,roll,roll+yaw]

El-Dorado-II-B, 8 m at 50 mm/s (dt = 1 s, 220 steps at most; stops early once every rover has
arrived or stopped), the real equilibrium solve at every step for both axles. For each
controller: the first batch (compilation included; no persistent cache is set) and a second
identical batch (compiled). Baseline: the jitted single `rollout` called once per dune in a
Python loop (as a user without vmap would), timed on 8 dunes after its compilation.
The CPU cores are exposed as JAX devices (as `terrajax traverse` does) so the batch is sharded.
"""

import argparse
import os
import time

if "force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count()}")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402

STEPS, DT, GOAL = 220, 1.0, 8.0


def block(tree):
    return jax.block_until_ready(tree)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=64)
    parser.add_argument("--controllers", default="roll+yaw",
                        help="comma list of none, roll, roll+yaw (default roll+yaw)")
    args = parser.parse_args()
    rover = tj.Rover.el_dorado_2b()
    controllers = tj.table5_controllers(rover)
    start = tj.Pose(0.0, 0.0, 0.0)
    terrains = tj.dunes(jnp.arange(args.seeds))
    print(f"jax {jax.__version__}, {len(jax.devices())} CPU devices, {os.cpu_count()} cores; "
          f"{args.seeds} dunes, {STEPS} steps of {DT:g} s at most, goal {GOAL:g} m")
    print(f"{'controller':10s} {'group':>6s} {'first batch':>12s} {'compiled':>10s} "
          f"{'steps run':>10s} {'per traverse':>13s} {'rollout loop':>13s} {'ratio':>6s}")
    for name in args.controllers.split(","):
        ctrl = controllers[name]
        block(tj.rollout(rover, tj.dune(0), ctrl, start, STEPS, DT, goal_x=GOAL))  # compile
        n_seq = min(8, args.seeds)
        t0 = time.perf_counter()
        for seed in range(n_seq):
            block(tj.rollout(rover, jax.tree_util.tree_map(lambda a, s=seed: a[s], terrains),
                             ctrl, start, STEPS, DT, goal_x=GOAL))
        sequential = (time.perf_counter() - t0) / n_seq
        for group in (1, args.seeds):
            t0 = time.perf_counter()
            tr = block(tj.traverse(rover, terrains, ctrl, start, STEPS, DT, goal_x=GOAL,
                                   group_size=group))
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            tr = block(tj.traverse(rover, terrains, ctrl, start, STEPS, DT, goal_x=GOAL,
                                   group_size=group))
            compiled = time.perf_counter() - t0
            driving = np.asarray(tr.status) == 0
            steps_run = int(np.max(np.sum(driving, axis=1))) + 1
            per = compiled / args.seeds
            print(f"{name:10s} {group:6d} {first:10.1f} s {compiled:8.1f} s {steps_run:10d} "
                  f"{per:11.3f} s {sequential:11.3f} s {sequential / per:5.1f}×", flush=True)


if __name__ == "__main__":
    main()
