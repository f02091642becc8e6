"""A one-line progress bar for long work (the commands' and anyone's: it is a callback
`bar(done, total)`, the form every long-running function of the library takes)."""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar"]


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
