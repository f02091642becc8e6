"""What every command shares: the usage error, list parsing, JAX's set-up, reading logs."""

from __future__ import annotations

import math
import sys

__all__ = ["UsageError", "parse_list", "setup_jax", "read_logs", "fit_params", "write_outputs"]


class UsageError(Exception):
    """A problem the user can fix in the command line: printed as one line, exit code 2."""


def parse_list(text, name):
    """'1,2,3' or 'start:stop:step' (inclusive stop) into a list of floats."""
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3 or parts[2] == 0:
                raise ValueError
            start, stop, step = parts
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            if count < 1:
                raise ValueError
            return [start + i * step for i in range(count)]
        values = [float(p) for p in text.split(",") if p.strip()]
        if not values:
            raise ValueError
        return values
    except ValueError:
        raise UsageError(f"--{name}: expected numbers like '0,5,10' or 'start:stop:step', "
                         f"got {text!r}") from None


def setup_jax():
    import os

    import jax

    jax.config.update("jax_enable_x64", True)
    # JAX's persistent compilation cache: the first run on a machine compiles, later
    # runs load the compiled solver. TERRAJAX_CACHE_DIR="" switches it off.
    cache = os.environ.get("TERRAJAX_CACHE_DIR",
                           os.path.join(os.path.expanduser("~"), ".cache", "terrajax", "jax"))
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def read_logs(args):
    """The campaign in `args.folder` (a bad log is a UsageError; skipped ones are listed)."""
    from terrajax._logs import LogError, read_campaign

    try:
        campaign = read_campaign(args.folder, skip_bad=args.skip_bad)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    for _path, reason in campaign.skipped:
        print(f"skipped {reason}", file=sys.stderr)
    return campaign


def fit_params(args):
    """The fields named by --params, checked against what `fit` can fit (after setup_jax)."""
    from terrajax._fit import FITTABLE

    params = tuple(p.strip() for p in args.params.split(",") if p.strip())
    for p in params:
        if p not in FITTABLE:
            raise UsageError(f"--params: cannot fit '{p}'; choose from {', '.join(FITTABLE)}.")
    return params


def write_outputs(out, files, dpi=110):
    """Write each of `files` (name → text, or a matplotlib figure, saved as PNG at `dpi`)
    into the folder `out`, each atomically, in order, and say so."""
    from pathlib import Path

    from terrajax._io import atomic_savefig, atomic_write_text

    out = Path(out)
    for name, content in files.items():
        if isinstance(content, str):
            atomic_write_text(out / name, content)
        else:
            atomic_savefig(content, out / name, dpi=dpi)
    for name in files:
        print(f"wrote {out / name}")


def add_rover_soil_flags(parser, rover_default="el_dorado_2a", soil=True):
    """--rover (and --soil) on a command: a preset name or a TOML file."""
    from terrajax._toml import ROVER_PRESETS, SOIL_PRESETS

    parser.add_argument("--rover", default=None,
                        help=f"a preset ({', '.join(ROVER_PRESETS)}) or a rover TOML file "
                             f"(default: the logs' rover:, else {rover_default})")
    if soil:
        parser.add_argument("--soil", default=None,
                            help=f"a preset ({', '.join(SOIL_PRESETS)}) or a soil TOML file "
                                 "(default: the logs' soil:, else toyoura)")


#: How the presets are named in tables and figures.
_TITLES = {"el_dorado_2a": "El-Dorado-II-A", "el_dorado_2b": "El-Dorado-II-B",
           "toyoura": "Toyoura sand", "cohesive_sand": "cohesive sand",
           "regolith_simulant": "regolith simulant"}


def _title(spec):
    """A preset's name for people, or the file's name."""
    return _TITLES.get(spec, str(spec))


def _metadata_spec(value):
    """A log's `rover:`/`soil:` value without a trailing remark in parentheses."""
    if value is None:
        return None
    spec = value.split("(")[0].strip()
    return spec or None


def _difference(a, b, mass=True):
    """The first field in which two rovers or soils differ, as 'name a against b'."""
    import jax
    import numpy as np

    paths_a = jax.tree_util.tree_flatten_with_path(a)[0]
    leaves_b = jax.tree_util.tree_leaves(b)
    for (path, va), vb in zip(paths_a, leaves_b, strict=True):
        name = jax.tree_util.keystr(path).lstrip(".")
        if not mass and name == "mass":
            continue
        va, vb = np.asarray(va), np.asarray(vb)
        if va.shape != vb.shape or not np.allclose(va, vb, rtol=1e-9, atol=0.0):
            return f"{name} {np.round(va, 6).tolist()} against {np.round(vb, 6).tolist()}"
    return None


def rover_and_soil(args, campaign=None, rover_default="el_dorado_2a", soil=True):
    """The rover and soil a command uses, with a label each: from --rover/--soil, else from
    the logs' `rover:`/`soil:` metadata (a preset or a file relative to the log's folder),
    else the defaults. A flag that disagrees with a log, logs that disagree with each other
    and a log whose wheel_radius_m is not the rover's wheel radius are UsageErrors naming
    the file and both values. (A campaign of several rovers is not supported yet.)"""
    from pathlib import Path

    from terrajax._errors import InputError
    from terrajax._toml import load_rover, load_soil

    loaders = {"rover": load_rover, "soil": load_soil}
    defaults = {"rover": rover_default, "soil": "toyoura"}
    kinds = ("rover", "soil") if soil else ("rover",)
    chosen = {}
    for kind in kinds:
        flag = getattr(args, kind, None)
        value, label, source = None, None, None
        if flag is not None:
            try:
                value, label, source = loaders[kind](flag), _title(flag), f"--{kind} {flag}"
            except InputError as exc:
                raise UsageError(f"--{kind}: {exc}") from None
        for run in () if campaign is None else campaign.runs:
            spec = _metadata_spec(run.metadata.get(kind))
            if spec is None:
                continue
            try:
                named = loaders[kind](spec, base=Path(run.path).parent)
            except InputError as exc:
                raise UsageError(f"{run.path}: {kind}: {exc}") from None
            if value is None:
                value, label, source = named, _title(spec), f"{run.path}"
                continue
            differs = _difference(named, value, mass=False)
            if differs is not None:
                raise UsageError(f"{run.path}: the log's {kind} '{spec}' is not the {kind} "
                                 f"of {source}: {differs}.")
        if value is None:
            value, label = loaders[kind](defaults[kind]), _title(defaults[kind])
            source = "the default"
        chosen[kind] = (value, label, source)
    rover, rover_label, rover_source = chosen["rover"]
    radius = float(rover.wheel.radius)
    for run in () if campaign is None else campaign.runs:
        if abs(run.wheel_radius - radius) > 1e-6 * radius:
            raise UsageError(f"{run.path}: wheel_radius_m = {run.wheel_radius:g} m, but the "
                             f"rover {rover_label} ({rover_source}) has {radius:g} m wheels; "
                             "name the rover with --rover or the logs' rover: line.")
    if not soil:
        return rover, rover_label
    return rover, rover_label, chosen["soil"][0], chosen["soil"][1]
