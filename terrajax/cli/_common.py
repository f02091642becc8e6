"""What every command shares: the usage error, list parsing, JAX's set-up, reading logs."""

from __future__ import annotations

import math
import sys

__all__ = ["UsageError", "parse_list", "positive_int", "finite_float", "setup_jax",
           "read_logs", "fit_params", "write_outputs", "check_out", "MAX_POINTS", "check_work",
           "MAX_CONDITIONS", "MAX_STATE_UPDATES", "MAX_STARTS", "add_process_flags",
           "main_process"]


class UsageError(Exception):
    """A problem the user can fix in the command line: printed as one line, exit code 2."""


#: The most values a list or range flag may expand to.
MAX_POINTS = 10_000


def parse_list(text, name, max_points=MAX_POINTS):
    """'1,2,3' or 'start:stop:step' (inclusive stop) into a list of finite floats, at most
    `max_points` of them; a step that is zero, negative for a rising range, not finite or
    too small for the numbers' precision is refused before anything is allocated."""
    usage = (f"--{name}: expected finite numbers like '0,5,10' or 'start:stop:step', "
             f"got {text!r}")
    if ":" in text:
        try:
            start, stop, step = (float(p) for p in text.split(":"))
        except ValueError:
            raise UsageError(usage) from None
        if not all(math.isfinite(v) for v in (start, stop, step)):
            raise UsageError(usage)
        if step == 0 or (stop - start) / step < 0:
            raise UsageError(f"--{name}: the step {step:g} does not lead from {start:g} to "
                             f"{stop:g}.")
        span = (stop - start) / step
        if not math.isfinite(span) or span + 1 > max_points:
            raise UsageError(f"--{name}: {text!r} has more than {max_points:,} values; use a "
                             "larger step.")
        count = int(math.floor(span + 1e-9)) + 1
        values = [start + i * step for i in range(count)]
        if len(set(values)) != len(values):
            raise UsageError(f"--{name}: the step {step:g} is below the numbers' precision.")
        return values
    try:
        values = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise UsageError(usage) from None
    if not values or not all(math.isfinite(v) for v in values):
        raise UsageError(usage)
    if len(values) > max_points:
        raise UsageError(f"--{name}: more than {max_points:,} values.")
    return values


#: The most work one command may be asked for: equilibrium conditions of a sweep, rover
#: state updates of a traverse or a tuning (dunes × controllers × steps), starts of a fit.
MAX_CONDITIONS = 1_000_000
MAX_STATE_UPDATES = 5_000_000
MAX_STARTS = 64


def check_work(total, limit, what, hint):
    """Refuse a command whose grids multiply to more than `limit` (checked before anything
    is allocated)."""
    if total > limit:
        raise UsageError(f"{what} ask for {total:,}, more than the {limit:,} one run may do; "
                         f"{hint}.")


def positive_int(text):
    """argparse type: an integer ≥ 1."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def finite_float(text):
    """argparse type: a finite number."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


_PRELOADS: list = []


def preload_plots():
    """Import matplotlib (`terrajax.plots`) on a thread while the command computes, started
    when the command's first program compiles or loads (`_export.before_next_call`): XLA's
    work releases the GIL, so the 0.3–0.5 s of import overlap it, where a thread started
    earlier would compete with the tracing. Without a program to wait for (nothing compiled,
    no cache folder), the figure imports it when drawn. `main` joins the thread before it
    returns."""
    import threading

    from terrajax import _export

    def load():
        import terrajax.plots  # noqa: F401

    def start():
        thread = threading.Thread(target=load, name="terrajax-preload-plots", daemon=True)
        thread.start()
        _PRELOADS.append(thread)

    _export.before_next_call(start)


def join_preloads(timeout=30.0):
    from terrajax import _export

    _export.clear_before_next_call()  # a command that compiled nothing started no thread
    while _PRELOADS:
        _PRELOADS.pop().join(timeout)


#: The command line's verbosity, set by `main` from --quiet/--verbose: -1 quiet (results and
#: errors only), 0 normal, 1 verbose (timings too).
VERBOSITY = [0]

#: About how long each command takes on a first run (compilation) on 2 CPU cores [s].
FIRST_RUN_SECONDS = {"fit": 10, "sweep": 7, "traverse": 25, "optimize roll": 15,
                     "optimize gains": 90, "design": 25}


def quiet():
    return VERBOSITY[0] < 0


class _Silent:
    """A progress callback that shows nothing (--quiet)."""

    shown = False

    def __call__(self, *args):
        pass


def progress_bar(label, min_seconds=1.0):
    """The commands' progress bar (`terrajax.ProgressBar`); silent with --quiet."""
    from terrajax._progress import ProgressBar

    return _Silent() if quiet() else ProgressBar(label, min_seconds=min_seconds)


def IterationLine():
    """The library's progress line (`terrajax._progress.IterationLine`), silent under
    --quiet."""
    from terrajax._progress import IterationLine as Line

    return Line(silent=quiet)


def say(text):
    """An informational line on stderr (progress, what was written), not with --quiet."""
    if not quiet():
        print(text, file=sys.stderr, flush=True)


def _cache_dir():
    """The command line's compilation cache: TERRAJAX_CACHE_DIR, by default
    ~/.cache/terrajax/jax; "" when switched off."""
    import os

    return os.environ.get("TERRAJAX_CACHE_DIR",
                          os.path.join(os.path.expanduser("~"), ".cache", "terrajax", "jax"))


def run_signature(args):
    """A digest of a command's arguments (all but where it writes and how much it says) and
    of the files and folders they name (each file's name, size and modification time): the
    same command on the same files has the same signature (`terrajax._export.prefetch`)."""
    import hashlib
    import os

    parts = []
    for name, value in sorted(vars(args).items()):
        if name in ("out", "quiet", "verbose", "func"):
            continue
        parts.append(f"{name}={value!r}")
        for item in value if isinstance(value, (list, tuple)) else [value]:
            if not isinstance(item, str) or not os.path.exists(item):
                continue
            try:
                found = (sorted(os.scandir(item), key=lambda e: e.name)
                         if os.path.isdir(item) else [item])
                for entry in found:
                    stat = os.stat(entry)
                    parts.append(f"{os.fspath(entry)}:{stat.st_size}:{stat.st_mtime_ns}")
            except OSError:
                parts.append(f"{item}: unreadable")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def announce_compilation(command):
    """One line before the first result: whether the programs are compiled now (a first run,
    or the cache switched off) or loaded from the cache."""
    import os

    cache = _cache_dir()
    cached = False
    if cache and os.path.isdir(cache):
        with os.scandir(cache) as entries:
            cached = any(entries)
    seconds = FIRST_RUN_SECONDS.get(command)
    if cached:
        say(f"terrajax {command}: loading compiled programs from the cache ({cache})")
    else:
        about = f", about {seconds} s" if seconds else ""
        where = "; later runs load them from the cache" if cache else " (cache switched off)"
        say(f"terrajax {command}: compiling (first run{about}){where}")


def add_process_flags(parser):
    """The flags that join a multi-process run (`jax.distributed`)."""
    group = parser.add_argument_group(
        "several processes (jax.distributed): each solves its share, process 0 prints and "
        "writes the outputs")
    group.add_argument("--distributed", action="store_true",
                       help="join a run that the launcher describes (SLURM, Open MPI, ...)")
    group.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                       help="process 0's address; with --processes and --process-id")
    group.add_argument("--processes", type=positive_int, default=None,
                       help="number of processes")
    group.add_argument("--process-id", type=int, default=None,
                       help="this process's index, 0 to --processes - 1")


def _join_processes(args):
    """`jax.distributed.initialize` from the process flags, if any (before any computation)."""
    explicit = (args.coordinator, args.processes, args.process_id)
    if all(v is None for v in explicit) and not args.distributed:
        return
    if any(v is not None for v in explicit):
        if args.distributed or any(v is None for v in explicit):
            raise UsageError("--coordinator, --processes and --process-id go together (or "
                             "--distributed alone, under a launcher).")
        if not 0 <= args.process_id < args.processes:
            raise UsageError(f"--process-id must lie in 0..{args.processes - 1}, got "
                             f"{args.process_id}.")
    from terrajax._distributed import distributed_initialize

    try:
        distributed_initialize(*explicit)
    except (RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"could not join the multi-process run: {first}") from None


def main_process():
    """True where this process prints results and writes outputs (process 0, or alone);
    elsewhere it says so once."""
    from terrajax._distributed import is_main_process

    if is_main_process():
        return True
    import jax

    say(f"process {jax.process_index()} of {jax.process_count()}: solved its share; "
        "process 0 writes the outputs.")
    return False


def setup_jax(args=None):
    """JAX's settings for the commands: float64, the compilation cache, and the multi-process
    run that `args`' process flags describe (`add_process_flags`)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    # JAX's persistent compilation cache: the first run on a machine compiles, later
    # runs load the compiled solver. TERRAJAX_CACHE_DIR="" switches it off.
    cache = _cache_dir()
    if cache:
        from terrajax._export import set_cache_dir

        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        set_cache_dir(cache)  # and the traced programs beside it
    if args is not None and hasattr(args, "distributed"):
        _join_processes(args)


def read_logs(args):
    """The campaign in `args.folder` (a bad log is a UsageError; skipped ones are listed)."""
    from terrajax._logs import LogError, read_campaign

    try:
        campaign = read_campaign(args.folder, skip_bad=args.skip_bad)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    for _path, reason in campaign.skipped:
        print(f"skipped {reason}", file=sys.stderr)
    return campaign


def fit_params(args):
    """The fields named by --params, checked against what `fit` can fit (after setup_jax)."""
    from terrajax._params import FITTABLE

    params = tuple(p.strip() for p in args.params.split(",") if p.strip())
    for p in params:
        if p not in FITTABLE:
            raise UsageError(f"--params: cannot fit '{p}'; choose from {', '.join(FITTABLE)}.")
    return params


class InterruptedOutput(KeyboardInterrupt):
    """An interrupt while the outputs were being written. `committed`: True when it came
    during the move into place, which then finished (the new set is in place); False when it
    came before (the old set, or none, is as it was)."""

    def __init__(self, folder, names, committed):
        super().__init__()
        self.folder, self.names, self.committed = folder, names, committed


#: The signals (SIGINT, SIGTERM) a command received; `main` notes them before raising, so an
#: interrupt that a callback swallowed still stops the outputs.
INTERRUPTED: list = []


def check_out(text):
    """The --out folder, checked before any work: named, not a file, and creatable and
    writable (the nearest existing folder above it is writable)."""
    import os
    import tempfile
    from pathlib import Path

    if not str(text).strip():
        raise UsageError("--out: name a folder (an empty name would write into the current "
                         "folder).")
    out = Path(text)
    if out.is_symlink() and not out.exists():
        raise UsageError(f"--out {out}: is a link to {os.readlink(out)}, which does not "
                         "exist.")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder.")
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"--out {out}: {existing} is not a folder.")
    try:  # a probe: permissions alone do not tell (e.g. /proc)
        os.rmdir(tempfile.mkdtemp(prefix=".terrajax-probe-", dir=existing))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {existing} ({exc.strerror}).") from None
    return out


#: The resolution [dots per inch] of the commands' PNG figures.
FIGURE_DPI = 110


def render_png(figure, dpi=FIGURE_DPI):
    """The PNG file's bytes of a matplotlib `figure` at `dpi`."""
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


class FiguresAhead:
    """Figures drawn and rendered on a thread while the command computes on.

    `start(*args)` begins `draw(*args)` (→ {file name: matplotlib figure}) and the figures'
    PNG rendering on a thread; `finish(*args)` waits for it and returns {file name: PNG
    bytes}, raising whatever drawing raised, or draws them there from its own `args` if
    nothing was started. XLA's work releases the GIL, so drawing overlaps it."""

    def __init__(self, draw):
        self._draw, self._thread, self._outcome = draw, None, None

    def _run(self, args):
        try:
            self._outcome = (True, {name: render_png(fig)
                                    for name, fig in self._draw(*args).items()})
        except BaseException as exc:  # noqa: BLE001 - raised again by `finish`
            self._outcome = (False, exc)

    def start(self, *args):
        import threading

        if self._thread is not None:
            return
        # The command's thread waits on XLA in many short calls: it takes the GIL back from
        # the drawing within 0.5 ms, not Python's 5 ms.
        interval = sys.getswitchinterval()
        sys.setswitchinterval(5e-4)

        def run():
            try:
                self._run(args)
            finally:
                sys.setswitchinterval(interval)

        self._thread = threading.Thread(target=run, daemon=True, name="terrajax-figures")
        self._thread.start()

    def finish(self, *args):
        if self._thread is None:
            self._run(args)
        else:
            self._thread.join()
        done, value = self._outcome
        if not done:
            raise value
        return value


def write_outputs(out, files, dpi=FIGURE_DPI):
    """Write `files` (name → text, PNG bytes (`render_png`), or a matplotlib figure, saved as
    PNG at `dpi`) into the folder `out` as one set, and say so.

    The figures are rendered and every file written into a staging folder beside `out`
    first; then all of them move into place by renames, with SIGINT and SIGTERM noted and
    held off until the last one is done. So an interrupt leaves the old set (before the
    move) or the new one (during it), never a mix, and no staging folder:
    `InterruptedOutput` says which.
    Files honour the umask; other files in `out` are left alone."""
    import os
    import shutil
    import signal
    import tempfile
    from pathlib import Path

    from terrajax._io import current_umask

    out = Path(out)
    names = list(files)
    if INTERRUPTED:  # an interrupt that something swallowed: the result may be incomplete
        raise InterruptedOutput(out, names, committed=False)
    for name in names:
        if (out / name).is_dir():
            raise UsageError(f"--out {out}: {out / name} is a folder; nothing was written.")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = None
    try:
        blobs = {}
        for name, content in files.items():
            if isinstance(content, str):
                blobs[name] = content.encode("utf-8")
            elif isinstance(content, bytes):
                blobs[name] = content
            else:
                blobs[name] = render_png(content, dpi)
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
        for name, blob in blobs.items():
            with open(staging / name, "wb") as handle:  # open() honours the umask
                handle.write(blob)
                handle.flush()
                os.fsync(handle.fileno())
    except KeyboardInterrupt:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        raise InterruptedOutput(out, names, committed=False) from None
    except OSError as exc:  # the disk is full, a file-size limit, ...: nothing half-written
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        raise UsageError(f"--out {out}: could not write the outputs ({exc.strerror or exc}); "
                         "nothing was written.") from None
    except BaseException:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        raise
    # Python runs signal handlers in the main thread: these note a signal and let the
    # renames finish (blocking the signal would not do: XLA's threads would take it).
    arrived = []
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[signum] = signal.signal(signum, lambda n, frame: arrived.append(n))
        except ValueError:  # not the main thread: nothing to hold
            pass
    try:
        if not out.exists():
            os.chmod(staging, 0o777 & ~current_umask())  # mkdtemp made it 0700
            os.rename(staging, out)  # the whole folder in one step
        else:
            for name in names:
                os.replace(staging / name, out / name)
            os.rmdir(staging)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if arrived:
        raise InterruptedOutput(out, names, committed=True)
    for name in names:
        say(f"wrote {out / name}")
