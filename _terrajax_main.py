"""The `terrajax` command's entry point, outside the package so that an interrupt while JAX is
being imported (the first second of every command) ends with one line, not a traceback."""

import os
import signal
import sys

#: The exit code of an interrupted command (128 + SIGINT).
INTERRUPTED = 130
#: The interrupts received before the command line took over (`terrajax.cli.main` reads it).
RECEIVED: list = []


def _note(signum, frame):
    RECEIVED.append(signum)
    raise KeyboardInterrupt


def _unraisable(unraisable):
    # An interrupt raised inside a callback Python runs for a library (XLA's garbage-
    # collector callback) cannot propagate and would print a traceback: it is noted instead.
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        RECEIVED.append(signal.SIGINT)
        return
    sys.__unraisablehook__(unraisable)


def run():
    """Import the command line and run it; exit with its code (130 when interrupted)."""
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # ignored stays ignored
        signal.signal(signal.SIGINT, _note)
    sys.unraisablehook = _unraisable
    try:
        from terrajax.cli import main

        if RECEIVED:  # an interrupt the import swallowed
            raise KeyboardInterrupt
        code = main()
    except KeyboardInterrupt:
        sys.stderr.write("terrajax: interrupted; nothing was written.\n")
        code = INTERRUPTED
    if code == INTERRUPTED:
        # An interrupted computation may leave XLA's threads mid-work; the interpreter's
        # teardown then races them (a segmentation fault after the message, seen under
        # load). Everything is said and written: leave at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
