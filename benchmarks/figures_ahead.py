"""The fit's figures drawn while its profiles run (`terrajax fit`'s `FiguresAhead`) against
drawn after the fit, in one process, calls alternating.

    python benchmarks/figures_ahead.py testbed      # data/testbed, k, δ, c_a, φ, kφ
    python benchmarks/figures_ahead.py joint        # data/sandbox + data/testbed, k, δ, c_a
    python benchmarks/figures_ahead.py testbed --repeats 8

Runs the command once (filling the cache of compiled programs; `TERRAJAX_CACHE_DIR` as
set), keeping the arguments it passed to `terrajax.fit` and to its figures; then calls, in
turn, the fit followed by drawing and rendering its figures ("after", as "base") and the fit
with the figures drawn and rendered on a thread from its `on_estimate` result ("ahead", as
"this tree"). The first call of each is left out. Both give the same PNG bytes (checked).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))
from _ab import HERE, alternate, machine, report  # noqa: E402
from startup import COMMANDS  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("job", choices=("testbed", "joint"))
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args(argv)
    os.chdir(HERE)
    import terrajax as tj
    from terrajax import cli
    from terrajax.cli import _common, _fit

    seen = {}
    fit, figures = tj.fit, _fit._figures

    def kept_fit(*a, **k):
        seen["fit"] = (a, k)
        return fit(*a, **k)

    def kept_figures(result, *rest):
        seen["figures"] = rest
        return figures(result, *rest)

    tj.fit, _fit._figures = kept_fit, kept_figures
    with tempfile.TemporaryDirectory() as out:
        if cli.main([*COMMANDS[args.job], "--out", out, "--quiet"]) != 0:
            raise SystemExit(f"terrajax {' '.join(COMMANDS[args.job])} failed")
    tj.fit, _fit._figures = fit, figures
    positional, keywords = seen["fit"]
    keywords = dict(keywords, progress=False, profile_progress=None, on_estimate=None)
    rest = seen["figures"]
    pngs = {}

    def after():
        result = fit(*positional, **keywords)
        pngs["after"] = {name: _common.render_png(figure)
                         for name, figure in figures(result, *rest).items()}

    def ahead():
        drawing = _common.FiguresAhead(lambda result: figures(result, *rest))
        result = fit(*positional, **dict(keywords, on_estimate=drawing.start))
        pngs["ahead"] = drawing.finish(result)

    calls = {"base": after, "this tree": ahead}
    alternate(calls, 1)  # fonts, glyph caches
    times = alternate(calls, args.repeats)
    if pngs["after"] != pngs["ahead"]:
        raise SystemExit("the figures drawn ahead differ from those drawn after the fit")
    print("base: drawn after the fit; this tree: drawn while the profiles run")
    report(times, f"{args.job}: the fit and its figures")
    print(f"(machine: {machine()})")
    os._exit(0)  # XLA's threads: no teardown (as the command)


if __name__ == "__main__":
    main()
