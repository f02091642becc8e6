"""The CLI's progress bar: one line per tenth of the work when the output is not a terminal."""

import io

from terrajax import ProgressBar


def test_progress_into_a_file_writes_a_line_per_tenth():
    stream = io.StringIO()
    bar = ProgressBar("work", min_seconds=0.0, stream=stream)
    for done in range(1, 1001):
        bar(done, 1000)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert len(lines) == 11
    assert lines[-1].startswith("work [" + "#" * 30 + "] 1000/1000")


def test_progress_is_silent_for_quick_work():
    stream = io.StringIO()
    bar = ProgressBar("work", min_seconds=60.0, stream=stream)
    for done in range(1, 11):
        bar(done, 10)
    assert stream.getvalue() == ""
