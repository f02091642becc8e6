"""`terrajax init rover|soil FILE`: a commented TOML template to describe your own."""

from __future__ import annotations

from pathlib import Path

from ._common import UsageError, say, setup_jax

_HEADER = {
    "rover": ("# A rover for terrajax (--rover FILE). Edit the values; each key's suffix is its\n"
              "# unit (_m, _kg, _rad). Lu, Ld: the centre of gravity's distances from the\n"
              "# uphill and downhill wheels; Lh: its height. Written from the preset {preset}.\n"),
    "soil": ("# A soil for terrajax (--soil FILE). Edit the values; each key's suffix is its\n"
             "# unit (_pa, _rad, _kg_m3, _m); kc, kphi, n are Reece's dimensionless moduli.\n"
             "# Written from the preset {preset}.\n"),
}
_DEFAULT = {"rover": "el_dorado_2a", "soil": "toyoura"}


def cmd_init(args):
    setup_jax()  # float64: the presets' values as written
    from terrajax._presets import ROVER_PRESETS, SOIL_PRESETS

    presets = ROVER_PRESETS if args.kind == "rover" else SOIL_PRESETS
    preset = args.preset or _DEFAULT[args.kind]
    if preset not in presets:
        raise UsageError(f"--preset: no {args.kind} preset '{preset}'; choose from "
                         f"{', '.join(presets)}.")
    path = Path(args.file)
    if path.exists() and not args.force:
        raise UsageError(f"{path} exists; give another name or --force to overwrite it.")
    if not path.parent.is_dir():
        raise UsageError(f"{path.parent} is not a folder.")
    name = f"my {args.kind} (from {preset})"
    text = _HEADER[args.kind].format(preset=preset) + presets[preset]().to_toml(name=name)
    try:
        path.write_text(text)
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror}.") from exc
    say(f"wrote {path}")
    return 0


def add_parser(sub):
    """Add this command's parser to the subparsers `sub`."""
    p = sub.add_parser("init", help="write a commented rover or soil TOML template")
    p.add_argument("kind", choices=("rover", "soil"), help="what the file describes")
    p.add_argument("file", help="the TOML file to write")
    p.add_argument("--preset", default=None,
                   help="the preset to start from (rover: el_dorado_2a, el_dorado_2b; soil: "
                        "toyoura, cohesive_sand, regolith_simulant; default: the first)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_init)
