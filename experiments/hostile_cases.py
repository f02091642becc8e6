"""The hostile inputs of `tests/test_hostile.py` and `tests/test_hostile_two.py` (logs that
cannot be measurements, flags that cannot be used, work past every bound), each run through
the command line in this process, as a table of case → exit code, stderr lines, message and
whether anything was written.

    python experiments/hostile_cases.py

Nothing is compiled (every case is refused before any JAX work).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).parents[1]
sys.path.insert(0, str(ROOT))
os.environ["TERRAJAX_CACHE_DIR"] = ""

from terrajax.cli import main  # noqa: E402
from tests.test_hostile import FLAGS, LOGS  # noqa: E402
from tests.test_hostile_two import WORK_BOUNDS  # noqa: E402
from tests.test_logs import write  # noqa: E402


def run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own refusals
            code = exc.code
    return code, err.getvalue().strip().splitlines()


def main_table():
    tmp = Path(tempfile.mkdtemp(prefix="terrajax-hostile-"))
    rows = []
    for name, (lines, _) in LOGS.items():
        folder = tmp / name
        folder.mkdir()
        write(folder, f"{name}.csv", lines)
        out = tmp / f"out-{name}"
        code, err = run(["fit", str(folder), "--out", str(out)])
        rows.append((f"log: {name}", code, err, out.exists()))
    for argv, _ in FLAGS + WORK_BOUNDS:
        out = tmp / "out-flags"
        code, err = run(argv if "--out" in argv else argv + ["--out", str(out)])
        rows.append((" ".join(argv), code, err, out.exists()))
    print("| case | exit | stderr lines | message | output written |")
    print("| --- | --- | --- | --- | --- |")
    for case, code, err, written in rows:
        message = (err[0].replace(str(tmp), "…") if err else "")[:110].replace("|", "\\|")
        print(f"| `{case}` | {code} | {len(err)} | {message} | {'yes' if written else 'no'} |")
    bad = [r for r in rows if r[1] != 2 or len(r[2]) != 1 or r[3]]
    if bad:
        sys.exit(f"{len(bad)} cases did not end in one line, exit 2 and nothing written")


if __name__ == "__main__":
    main_table()
