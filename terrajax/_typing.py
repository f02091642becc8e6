"""The type aliases of the public signatures."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax

__all__ = ["ArrayLike", "PathLike", "Callback"]

#: A number or an array of numbers (NumPy, JAX, or a Python scalar).
ArrayLike = jax.typing.ArrayLike
#: A file or folder: a string or a `pathlib.Path`.
PathLike = str | os.PathLike
#: A progress callback (its arguments as each function documents), or None.
Callback = Callable[..., Any] | None
