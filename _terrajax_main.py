"""The `terrajax` command's entry point, outside the package so that an interrupt while JAX is
being imported (the first second of every command) ends with one line, not a traceback."""

import os
import sys

#: The exit code of an interrupted command (128 + SIGINT).
INTERRUPTED = 130


def run():
    """Import the command line and run it; exit with its code (130 when interrupted)."""
    try:
        from terrajax.cli import main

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
