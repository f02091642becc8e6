"""The `terrajax` command line: `forces` (Fig. 11), `sweep` (Fig. 10, 16), `fit`, `traverse`
(Fig. 23), `optimize roll|gains` and `design`, one module each (`_forces.py`, ...) with its
`add_parser`, and `_common.py` for what they share.

Degrees at the edges only: every angle flag ends in `_deg` or says "deg" in its help. Errors in
the arguments or the input files print one line and exit with code 2: the command line's own
`UsageError` and the library's `terrajax.InputError`; anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import sys
import time

from terrajax._errors import InputError

from . import _design, _fit, _forces, _init, _optimize, _sweep, _traverse
from ._common import (
    INTERRUPTED,
    VERBOSITY,
    InterruptedOutput,
    UsageError,
    check_out,
    join_preloads,
)

__all__ = ["main", "build_parser"]


def build_parser():
    """The argument parser of every command."""
    from terrajax import __version__

    parser = _Parser(
        prog="terrajax",
        description="Differentiable terramechanics of rovers on sandy slopes (Inotsume et al.).",
        epilog="Run 'terrajax COMMAND --help' for a command's flags and their defaults.")
    parser.add_argument("--version", action="version", version=f"terrajax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in (_fit, _sweep, _forces, _traverse, _optimize, _design, _init):
        command.add_parser(sub)
    for command in _leaf_parsers(parser):
        group = command.add_mutually_exclusive_group()
        group.add_argument("-q", "--quiet", action="store_true",
                           help="print results and errors only (no progress)")
        group.add_argument("-v", "--verbose", action="store_true",
                           help="also print how long the command took")
    return parser


def _leaf_parsers(parser):
    """The parsers that run a command (the subcommands' own, nested ones included)."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                found.extend(_leaf_parsers(child) or [child])
    return found


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every flag's default in --help, except an off switch's or an unset one's."""

    def _get_help_string(self, action):
        if action.default in (None, False) or "(default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse with errors as one line (and exit code 2), defaults shown in --help."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _terminate(signum, frame):
    INTERRUPTED.append(signum)
    raise KeyboardInterrupt  # SIGTERM is handled as an interrupt: temporary files go


def _interrupt(signum, frame):
    # noted first: an interrupt that lands in a callback Python runs for XLA (its garbage
    # collector's) is swallowed there, and `write_outputs` then refuses to write
    INTERRUPTED.append(signum)
    raise KeyboardInterrupt


def main(argv=None):
    """Run the command line; returns the exit code."""
    import signal

    from terrajax._fusion import fast_compilation

    fast_compilation()  # before JAX's first computation: halves the compile time

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:  # a bare `terrajax` (or `terrajax optimize`)
        found = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        chosen = found[0].choices.get(args.command) if args.command else None
        (chosen or parser).print_help(sys.stderr)
        return 2
    VERBOSITY[0] = -1 if args.quiet else (1 if args.verbose else 0)
    INTERRUPTED.clear()  # a process may run several commands (tests, notebooks)
    start = time.perf_counter()
    previous = signal.signal(signal.SIGTERM, _terminate)
    previous_int = None
    try:
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # ignored stays ignored
            previous_int = signal.signal(signal.SIGINT, _interrupt)
    except ValueError:  # not the main thread
        pass
    # interrupts the entry point noted before this (one a callback swallowed, say)
    INTERRUPTED.extend(getattr(sys.modules.get("_terrajax_main"), "RECEIVED", ()))
    try:
        if hasattr(args, "out"):
            args.out = check_out(args.out)
        code = args.func(args)
    except UsageError as exc:
        print(f"terrajax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:  # the library's validation: one line, as the user's errors
        print(f"terrajax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except InterruptedOutput as exc:
        names = ", ".join(exc.names)
        if exc.committed:
            said = f"the new {names} were all written to {exc.folder} before it stopped"
        else:
            said = f"nothing was written; {exc.folder} keeps its old {names} (if any)"
        print(f"terrajax {args.command}: interrupted; {said}.", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"terrajax {args.command}: interrupted; no output was written.",
              file=sys.stderr)
        return 130
    finally:
        join_preloads()
        signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)
    if INTERRUPTED and code == 0:  # swallowed on the way, after the outputs were written
        print(f"terrajax {args.command}: interrupted after its outputs were written.",
              file=sys.stderr)
        return 130
    if args.verbose:
        print(f"terrajax {args.command}: done in {time.perf_counter() - start:.1f} s",
              file=sys.stderr)
    return code

