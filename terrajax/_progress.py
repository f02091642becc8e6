"""Progress on stderr for long work, the commands' and anyone's: a one-line bar (a callback
`bar(done, total)`, the form every long-running function of the library takes) and a line
per iteration of a descent (`fit(progress=True)`)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["ProgressBar", "IterationLine", "fit_progress_lines"]


class ProgressBar:
    """A one-line progress bar on stderr, shown only once the work has taken over a second.

    On a terminal it redraws in place (at most 10 times a second); into a file or a pipe it
    writes one line per tenth of the work, so that logs stay readable."""

    def __init__(self, label, min_seconds=1.0, stream=None):
        self.label = label
        self.start = time.perf_counter()
        self.min_seconds = min_seconds
        self.stream = stream or sys.stderr
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self.shown = False
        self.last_draw = -1.0
        self.last_tenth = -1
        self.finished = False

    def __call__(self, done, total):
        if self.finished:  # the last line is drawn once
            return
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.min_seconds and (done < total or not self.shown):
            return
        tenth = int(10 * done / max(total, 1))
        if done < total:
            if self.interactive and now - self.last_draw < 0.1:
                return
            if not self.interactive and tenth == self.last_tenth:
                return
        self.last_draw, self.last_tenth = now, tenth
        width = 30
        filled = int(width * done / max(total, 1))
        rate = done / elapsed if elapsed > 0 else 0.0
        rate_text = f"{rate:,.0f}/s" if rate >= 10 else f"{rate:.2g}/s"
        line = (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                f"{done}/{total} ({rate_text}, {elapsed:.1f} s)")
        self.finished = done >= total
        if self.interactive:
            self.stream.write("\r" + line + ("\n" if done >= total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True


class IterationLine:
    """A running computation's progress: one line redrawn in place on a terminal, one line per
    call into a file, a pipe or a notebook's captured stream; nothing while `silent()` is
    true. `end()` finishes the line.

    Args:
        silent: called before each line; True leaves the line out (the command line's
            --quiet).
    """

    def __init__(self, silent: Callable[[], bool] | None = None):
        self.start = time.perf_counter()
        self.interactive = sys.stderr.isatty()
        self.open = False
        self.silent = silent

    def __call__(self, text: str) -> None:
        if self.silent is not None and self.silent():
            return
        line = f"{text} ({time.perf_counter() - self.start:.0f} s)"
        if self.interactive:
            sys.stderr.write("\r" + line)
            self.open = True
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def end(self) -> None:
        if self.open:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.open = False


def fit_progress_lines(line: IterationLine):
    """(descent callback, profile callback) for `fit`, printing through `line`: a line per
    descent iteration, then one per batch of the profile intervals' constrained fits (their
    number is known only at the end: a bound can cut a side short)."""

    def progress(it, total, loss):
        line(f"fit: descent iteration {it}, loss {loss:.4g}")

    shown = []

    def profile_progress(done, planned):
        if done not in shown:  # the last count is reported twice
            shown.append(done)
            line(f"fit: profile intervals, {done} constrained fits")

    return progress, profile_progress
