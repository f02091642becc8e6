"""The rover and the soil a command uses: from --rover/--soil (a preset or a TOML file), else
from the logs' rover:/soil: lines, else the command's default; and how tables and figures name
them."""

from __future__ import annotations

from ._common import UsageError

__all__ = ["add_rover_soil_flags", "add_dune_soil_flags", "dune_soils_from", "choose_soil",
           "rover_and_soil"]


def add_rover_soil_flags(parser, rover_default="el_dorado_2a", soil=True, logs=False):
    """--rover (and --soil) on a command: a preset name or a TOML file (`logs`: the command
    reads logs, whose rover:/soil: lines come before the defaults)."""
    from terrajax._presets import ROVER_PRESETS, SOIL_PRESETS

    first = "the logs' {}:, else " if logs else ""
    parser.add_argument("--rover", default=None,
                        help=f"a preset ({', '.join(ROVER_PRESETS)}) or a rover TOML file "
                             f"(default: {first.format('rover')}{rover_default})")
    if soil:
        parser.add_argument("--soil", default=None,
                            help=f"a preset ({', '.join(SOIL_PRESETS)}) or a soil TOML file "
                                 f"(default: {first.format('soil')}toyoura)")


#: How the presets are named in tables and figures.
_TITLES = {"el_dorado_2a": "El-Dorado-II-A", "el_dorado_2b": "El-Dorado-II-B",
           "toyoura": "Toyoura sand", "cohesive_sand": "cohesive sand",
           "regolith_simulant": "regolith simulant"}


def _title(spec, base=None):
    """A preset's name for people, or the name a TOML file gives itself (its `name`, else the
    file's name), relative to `base`."""
    from terrajax._errors import InputError
    from terrajax._presets import file_name_of

    if spec in _TITLES:
        return _TITLES[spec]
    try:
        return file_name_of(spec, base) or str(spec)
    except InputError:
        return str(spec)


def add_dune_soil_flags(parser):
    """--soil and --loose-soil for the commands that drive on procedural dunes."""
    parser.add_argument("--soil", default=None,
                        help="the dunes' firm soil: a preset or a soil TOML file (default: "
                             "the dune's own, terrajax.dune_soils)")
    parser.add_argument("--loose-soil", default=None,
                        help="the soil of the dunes' loose patches (default: the dune's own)")


def dune_soils_from(args):
    """(firm, loose) soils of the dunes from --soil/--loose-soil, or None for the defaults."""
    from terrajax._errors import InputError
    from terrajax._presets import load_soil
    from terrajax._terrain import dune_soils

    if args.soil is None and args.loose_soil is None:
        return None
    firm, loose = dune_soils()
    try:
        firm = firm if args.soil is None else load_soil(args.soil)
    except InputError as exc:
        raise UsageError(f"--soil: {exc}") from None
    try:
        loose = loose if args.loose_soil is None else load_soil(args.loose_soil)
    except InputError as exc:
        raise UsageError(f"--loose-soil: {exc}") from None
    return firm, loose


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


def _choose(args, kind, runs, per_run, default):
    """(value, label, source) of the rover or soil (`kind`): --rover/--soil, which every
    log's own line must agree with, else the logs' lines (agreeing, or per run), else
    `default`."""
    from terrajax._presets import load_rover, load_soil

    loader = {"rover": load_rover, "soil": load_soil}[kind]
    value, label, source = _from_flag(args, kind, loader)
    given = _named_in_logs(runs, kind, loader)
    if value is not None:
        for run, (spec, obj) in given:
            differs = _difference(obj, value, mass=False)
            if differs is not None:
                raise UsageError(f"{run.path}: the log's {kind} '{spec}' is not the {kind} "
                                 f"of {source}: {differs}.")
    elif given:
        value, label, source = _agreed(given, kind, per_run)
    if value is None:
        value, label, source = loader(default), _title(default), "the default"
    return value, label, source


def choose_soil(args, runs):
    """(soil, label) for `runs` of any kind (rover and test-bed logs): --soil, else their
    `soil:` lines, which must agree, else Toyoura sand."""
    value, label, _ = _choose(args, "soil", runs, False, "toyoura")
    return value, label


def rover_and_soil(args, campaign=None, rover_default="el_dorado_2a", soil=True,
                   per_run=False):
    """The rover and soil a command uses, with a label each: from --rover/--soil, else from
    the logs' `rover:`/`soil:` metadata (a preset or a file relative to the log's folder),
    else the defaults. With `per_run`, logs that name different rovers give a list of each
    run's rover (the fit takes that) and the label lists them. A flag that disagrees with a
    log, logs that disagree otherwise, a log that names no rover beside logs that do, and a
    log whose wheel_radius_m is not its rover's wheel radius are UsageErrors naming the file
    and both values."""

    runs = () if campaign is None else campaign.runs
    chosen = {"rover": _choose(args, "rover", runs, per_run, rover_default)}
    if soil:
        chosen["soil"] = _choose(args, "soil", runs, per_run, "toyoura")
    rover, rover_label, rover_source = chosen["rover"]
    for i, run in enumerate(runs):
        radius = float((rover[i] if isinstance(rover, list) else rover).wheel.radius)
        if abs(run.wheel_radius - radius) > 1e-6 * radius:
            raise UsageError(f"{run.path}: wheel_radius_m = {run.wheel_radius:g} m, but the "
                             f"rover {rover_label} ({rover_source}) has {radius:g} m wheels; "
                             "name the rover with --rover or the logs' rover: line.")
    if not soil:
        return rover, rover_label
    return rover, rover_label, chosen["soil"][0], chosen["soil"][1]


def _from_flag(args, kind, loader):
    """(value, label, source) from --rover/--soil, or Nones when the flag is not given."""
    from terrajax._errors import InputError

    flag = getattr(args, kind, None)
    if flag is None:
        return None, None, None
    try:
        return loader(flag), _title(flag), f"--{kind} {flag}"
    except InputError as exc:
        raise UsageError(f"--{kind}: {exc}") from None


def _named_in_logs(runs, kind, loader):
    """[(run, (spec, loaded))] of the runs whose log names a `kind` (each file loaded once,
    relative to its log's folder); all runs or none of them must name one."""
    from pathlib import Path

    from terrajax._errors import InputError

    named, cache = [], {}
    for run in runs:
        spec = _metadata_spec(run.metadata.get(kind))
        if spec is None:
            named.append(None)
            continue
        key = (spec, str(Path(run.path).parent))
        if key not in cache:
            _inside_folder(run, kind, spec)
            try:
                cache[key] = loader(spec, base=Path(run.path).parent)
            except InputError as exc:
                raise UsageError(f"{run.path}: {kind}: {exc}") from None
        named.append((spec, cache[key]))
    given = [(run, n) for run, n in zip(runs, named, strict=True) if n is not None]
    if given and len(given) < len(runs):
        unnamed = next(run for run, n in zip(runs, named, strict=True) if n is None)
        raise UsageError(f"{unnamed.path}: names no {kind}, while {given[0][0].path} "
                         f"names '{given[0][1][0]}'; name it in every log or pass --{kind}.")
    return given


def _inside_folder(run, kind, spec):
    """A log's `rover:`/`soil:` file must lie in the log's folder (or below it): a file
    elsewhere is used only when the user names it (--rover/--soil)."""
    from pathlib import Path

    from terrajax._presets import ROVER_PRESETS, SOIL_PRESETS

    if spec in ROVER_PRESETS or spec in SOIL_PRESETS:
        return
    folder = Path(run.path).parent.resolve()
    target = (folder / spec).resolve()
    if folder != target and folder not in target.parents:
        raise UsageError(f"{run.path}: {kind}: '{spec}' lies outside the log's folder; a file "
                         f"there is used only when named on the command line (--{kind}).")


def _agreed(given, kind, per_run):
    """(value, label, source) from the logs' own `kind`: one if they agree, each run's rover
    (a list) if they differ and the command takes that (`per_run`), else a UsageError."""
    from pathlib import Path

    first_run, (first_spec, first) = given[0]
    # Logs naming the same file or preset share one loaded object: each compared once.
    differs = {}
    for _, (_, obj) in given:
        if id(obj) not in differs:
            differs[id(obj)] = obj is not first and _difference(obj, first,
                                                                mass=False) is not None
    different = [(run, spec, obj) for run, (spec, obj) in given if differs[id(obj)]]
    if not different:
        return first, _title(first_spec, Path(first_run.path).parent), first_run.path
    if kind == "rover" and per_run:
        specs = {}  # each spec with the first run naming it (files are relative to its log)
        for run, (spec, _) in given:
            specs.setdefault(spec, run)
        return ([obj for _, (_, obj) in given],
                ", ".join(_title(s, Path(r.path).parent) for s, r in specs.items())
                + " (each run its own)", "the logs")
    run, spec, obj = different[0]
    raise UsageError(f"{run.path}: the log's {kind} '{spec}' is not the {kind} of "
                     f"{first_run.path} ('{first_spec}'): {_difference(obj, first, mass=False)}"
                     f"; this command takes one {kind}.")
