"""The `terrajax` command's entry point, outside the package so that an interrupt while JAX is
being imported (the first second of every command) ends with one line, not a traceback."""

import sys


def run():
    """Import the command line and run it; exit with its code (130 when interrupted)."""
    try:
        from terrajax.cli import main

        code = main()
    except KeyboardInterrupt:
        sys.stderr.write("terrajax: interrupted; nothing was written.\n")
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    run()
