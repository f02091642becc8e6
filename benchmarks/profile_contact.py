"""Where the wheel model's time goes: XLA kernel times of one `wheel_forces` batch.

    python benchmarks/profile_contact.py [--batch 10000] [--top 25]

Traces three calls with `jax.profiler` (a Perfetto trace in a temporary folder), sums each
compiled kernel's time and prints the largest, with the model function it comes from. The
kernels of a batch run on both cores, so their sum exceeds the wall time.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=10000)
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from contact import states

    import terrajax as tj

    wheel, soil = tj.Wheel.el_dorado_2a(), tj.Soil.regolith_simulant()
    xs = tuple(jnp.asarray(a) for a in states(args.batch))
    fn = jax.jit(lambda *x: tj.wheel_forces(soil, wheel, *x))
    hlo = fn.lower(*xs).compile().as_text()
    jax.block_until_ready(fn(*xs))
    repeats = 3
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(repeats):
                jax.block_until_ready(fn(*xs))
        trace = glob.glob(os.path.join(folder, "**", "*.trace.json.gz"), recursive=True)[0]
        with gzip.open(trace) as f:
            events = json.load(f)["traceEvents"]
    totals = collections.Counter()
    for event in events:
        name = event.get("name", "")
        if event.get("ph") == "X" and not name.startswith(("$", "Thunk", "Pjit", "end:")):
            totals[name] += event["dur"] / repeats / 1000.0
    print(f"sum of kernel times per batch of {args.batch}: {sum(totals.values()):.1f} ms")
    for name, ms in totals.most_common(args.top):
        found = re.search(r"%" + re.escape(name) + r" = (\S+) .*?op_name=\"([^\"]*)\"", hlo)
        shape, where = (found.group(1), found.group(2)) if found else ("", "")
        where = re.sub(r"jit\(<lambda>\)/|closed_call/|while/body/", "", where)
        print(f"{ms:7.2f} ms  {name[:30]:30s} {shape[:24]:24s} {where[-70:]}")


if __name__ == "__main__":
    main()
