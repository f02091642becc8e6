"""The library's own error type."""

__all__ = ["InputError"]


class InputError(ValueError):
    """An input terrajax cannot use: a wrong type or shape, an impossible parameter, a
    malformed file. Raised before any tracing, with a sentence that says what is wrong; it is
    a `ValueError`, so `except ValueError` catches it too. The command line prints it as one
    line and exits with code 2; any other exception is a bug and keeps its traceback."""
