"""The `terrajax` command's entry point, outside the package so that an interrupt while JAX is
being imported (the first second of every command) ends with one line, not a traceback."""

import os
import signal
import sys

#: The exit code of an interrupted command (128 + SIGINT).
INTERRUPTED = 130
#: The exit code when the results could not be printed on stdout (Python's own).
STDOUT_LOST = 120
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
    except BrokenPipeError:  # the reader of the printed results went away (`| head`)
        _say("terrajax: the standard output was closed before the results were all "
             "printed.\n")
        code = STDOUT_LOST
    # Everything is said and written (the outputs are synced, the caches' files closed):
    # leave without the interpreter's teardown, which frees XLA's programs and threads one
    # by one and, after an interrupt, races XLA's threads still at work (a segmentation
    # fault after the message, seen under load).
    if code != INTERRUPTED:  # a peer of an interrupted run may never reach the barrier
        _leave_distributed()
    try:
        sys.stdout.flush()
    except (OSError, ValueError) as exc:  # a closed or full stdout: the results are lost
        if code != STDOUT_LOST:  # (not said already)
            _say(f"terrajax: could not print the results on the standard output "
                 f"({getattr(exc, 'strerror', None) or exc}).\n")
        code = code or STDOUT_LOST
    _say("")
    os._exit(code)


def _leave_distributed():
    """A process of a multi-process run leaves it with the others: JAX's shutdown barrier,
    which the skipped teardown would have run."""
    jax = sys.modules.get("jax")
    if jax is None or not jax.distributed.is_initialized():
        return
    try:
        jax.distributed.shutdown()
    except Exception:  # noqa: BLE001 - a peer already gone: nothing is left to wait for
        pass


def _say(text):
    try:
        sys.stderr.write(text)
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    run()
