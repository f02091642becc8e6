"""Atomic file output: a failed or interrupted run never leaves a half-written file."""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text", "current_umask", "csv_text", "strict_json",
           "json_text"]


@contextlib.contextmanager
def atomic_write(path, mode="w", **kwargs):
    """Open a temporary file beside `path`; move it into place only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file private (0600); the result honours the umask as open() would
        os.chmod(tmp, 0o666 & ~current_umask())
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def current_umask():
    """The process's umask (read by setting it and restoring it at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text):
    """Write `text` to `path` atomically."""
    with atomic_write(path, "w", encoding="utf-8", newline="") as handle:
        handle.write(text)


def csv_text(header, rows):
    """CSV text from a header (sequence of names) and rows (sequences of numbers/strings)."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)

    lines = [",".join(header)] + [",".join(cell(v) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def strict_json(value):
    """`value` with every non-finite float as None (JSON null: strict JSON has no NaN or
    infinity; an interval's null end is one the data do not bound)."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(value, indent=2):
    """Strict JSON text of `value` (a non-finite number is null), ending in a newline."""
    import json

    return json.dumps(strict_json(value), indent=indent, allow_nan=False) + "\n"
