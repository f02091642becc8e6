"""Rovers and soils by name: the presets, or a TOML file (what the CLI's --rover and --soil take).
"""

from __future__ import annotations

from pathlib import Path

from . import _toml
from ._errors import InputError
from ._params import Rover, Soil

__all__ = ["ROVER_PRESETS", "SOIL_PRESETS", "load_rover", "load_soil", "file_name_of"]

ROVER_PRESETS = {"el_dorado_2a": Rover.el_dorado_2a, "el_dorado_2b": Rover.el_dorado_2b}
SOIL_PRESETS = {"toyoura": Soil.toyoura, "cohesive_sand": Soil.cohesive_sand,
                "regolith_simulant": Soil.regolith_simulant}


def file_name_of(spec, base=None):
    """The `name` a rover or soil TOML file gives itself (its file name where it gives none),
    or None for a preset."""
    if spec in ROVER_PRESETS or spec in SOIL_PRESETS:
        return None
    path = _resolve(spec, base, "rover or soil", {**ROVER_PRESETS, **SOIL_PRESETS})
    name = _toml.read_table(path).get("name")
    return name.strip() if isinstance(name, str) and name.strip() else path.name


def load_rover(spec, base=None) -> Rover:
    """A rover from a preset name (`ROVER_PRESETS`) or a TOML file (relative to `base`)."""
    if spec in ROVER_PRESETS:
        return ROVER_PRESETS[spec]()
    return Rover.from_toml(_resolve(spec, base, "rover", ROVER_PRESETS))


def load_soil(spec, base=None) -> Soil:
    """A soil from a preset name (`SOIL_PRESETS`) or a TOML file (relative to `base`)."""
    if spec in SOIL_PRESETS:
        return SOIL_PRESETS[spec]()
    return Soil.from_toml(_resolve(spec, base, "soil", SOIL_PRESETS))


def _resolve(spec, base, what, presets):
    path = Path(spec)
    if base is not None and not path.is_absolute():
        path = Path(base) / path
    if not path.suffix and not path.exists():
        raise InputError(f"unknown {what} '{spec}': name a preset ({', '.join(presets)}) or a "
                         f"TOML file.")
    return path
