"""Traced programs kept across processes: `jax.export` beside the compilation cache.

JAX's persistent compilation cache saves XLA's compilation, but every process still traces and
lowers each program (2 s of a fit's start). `exported(name, fn, args)` runs `fn(*args)` through
a `jax.export.Exported` loaded from `<cache>/exports/` when one was made before, keyed by the
program's name, the array shapes and dtypes, its static arguments, the JAX and jaxlib versions,
the platform and a digest of terrajax's own source (a code change invalidates every entry); it
exports and stores the program on a miss. Every process runs the exported program, so its
compilation, cached by JAX, is shared too. `exported_together` does the same for several
programs, compiling or loading them on threads at once. Without a cache folder
(`set_cache_dir(None)`, the default: only the command line sets one) it is
`eqx.filter_jit(fn)(*args)`.

A command records which programs it ran under a signature of its arguments and input files
(`remember`); the same command on the same files starts loading them first thing
(`prefetch`), on threads, while it reads its files: loading a program from the cache takes
about a second, mostly XLA's, which releases the GIL.

Programs called from one thread run one after the other on the CPU device, even when JAX
dispatches them asynchronously; called from threads of their own they run at once, one per
core. `exported_programs` returns `Program`s, whose `start` runs a program on a thread of its
own beside whatever the calling thread runs next.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import equinox as eqx
import jax

__all__ = ["Program", "before_next_call", "clear_before_next_call", "exported",
           "exported_programs", "exported_together", "jitted", "prefetch", "remember",
           "set_cache_dir"]

_CACHE_DIR: Path | None = None
_LOADED: dict = {}  # (program key, compiler options) → its compiled executable
_JITTED: dict = {}  # (fn, compiler options) → its `eqx.filter_jit`, without a cache folder
_COMPILED: dict = {}  # without a cache folder: (program key, compiler options) → its executable
_SOURCE_DIGEST: str | None = None
_LAPACK_LOADED = False
_BEFORE_NEXT_CALL: list = []  # callbacks for the next program's first call (`before_next_call`)
_USED: dict = {}  # (program key, compiler options) → its name: what this process ran
_PREFETCHING: dict = {}  # (program key, compiler options) → the thread loading it (`prefetch`)


def set_cache_dir(path):
    """Keep exported programs under `path` / "exports" (None: do not)."""
    global _CACHE_DIR
    _CACHE_DIR = None if path is None else Path(path) / "exports"


def before_next_call(callback):
    """Run `callback()` once, just before the next exported program that is not yet loaded
    runs for the first time: its compilation (or its loading from the cache) releases the
    GIL, so a thread started then overlaps XLA's work instead of the tracing before it."""
    _BEFORE_NEXT_CALL.append(callback)


def clear_before_next_call():
    """Forget the callbacks that no program has run yet (a command that compiled nothing)."""
    _BEFORE_NEXT_CALL.clear()


def _run_before_next_call():
    while _BEFORE_NEXT_CALL:
        _BEFORE_NEXT_CALL.pop(0)()


def _source_digest():
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        digest = hashlib.sha256()
        for f in sorted(Path(__file__).parent.rglob("*.py")):
            digest.update(f.relative_to(Path(__file__).parent).as_posix().encode())
            digest.update(f.read_bytes())
        _SOURCE_DIGEST = digest.hexdigest()
    return _SOURCE_DIGEST


def _key(name, leaves, treedef, static):
    import jaxlib

    parts = [name, jax.__version__, jaxlib.__version__, jax.default_backend(),
             str(jax.config.jax_enable_x64), _source_digest(), str(treedef),
             repr(jax.tree_util.tree_flatten(static))]
    parts += [f"{tuple(leaf.shape)}:{leaf.dtype}" for leaf in leaves]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def exported(name, fn, args, rebuild=tuple, compiler_options=None):
    """`fn(*args)` (array leaves traced, everything else static, as `eqx.filter_jit`), whose
    result is rebuilt from its flat list of arrays by `rebuild` (an exported program returns
    arrays only: a tuple of arrays as it is, an `eqx.Module` of array fields by its class).
    `compiler_options`: XLA options for this program's compilation (`jax.jit`'s), e.g. its
    code generator; the exported program itself does not depend on them."""
    return exported_together([(name, fn, args, rebuild, compiler_options)])[0]


def exported_together(requests):
    """`exported(*request)` for every request (name, fn, args, rebuild, compiler_options), in
    order; the programs not yet loaded in this process are compiled (or loaded from the
    cache) at once, each on a thread of its own: XLA's work releases the GIL, so one
    program's compilation overlaps the next one's tracing and compilation. Without a cache
    folder, `jitted(fn)(*args)` each, compiled at once in the same way."""
    programs = exported_programs(requests)
    return [program(*request[2]) for program, request in zip(programs, requests, strict=True)]


def exported_programs(requests):
    """For every request (name, fn, args, rebuild, compiler_options), a `Program` that runs
    `fn` as `exported` does, on arguments like `args` (array leaves of the same shapes and
    dtypes, the same static rest); the programs not yet loaded in this process are compiled
    (or loaded) at once first, as in `exported_together`. So a program whose inputs are
    another's outputs is compiled beside it, from inputs of the right shapes."""
    if _CACHE_DIR is None:
        keys = _compile_jitted_together(requests)
        return [Program(request, _jitted_executable(request, key))
                for request, key in zip(requests, keys, strict=True)]
    entries = []
    for name, fn, args, _rebuild, options in requests:
        leaves, treedef, static, loaded = _flattened(name, args, options)
        entries.append((name, fn, leaves, treedef, static, options, loaded))
        _USED[loaded] = name
    _load_lapack_kernels()  # before any program's first call (once)
    ahead = [_PREFETCHING.pop(e[-1]) for e in entries if e[-1] in _PREFETCHING]
    if ahead:
        _run_before_next_call()  # the wait releases the GIL, as a compilation does
        for thread in ahead:
            thread.join()
    missing = [e for e in entries if e[-1] not in _LOADED]
    if missing:
        damaged = _compile_together(missing, from_cache=True)
        for entry in damaged:
            sys.stderr.write(f"terrajax: the cached program {_path(entry).name} is damaged; "
                             "rebuilding it.\n")
        _compile_together(damaged, from_cache=False)
    return [Program(request, _loaded_executable(request, entry))
            for request, entry in zip(requests, entries, strict=True)]


class Program:
    """One request's program (`exported_programs`), called like its function: on the
    request's own arguments it runs the executable compiled (or loaded) for them; on others
    (of the same structure) it is looked up, or compiled, anew."""

    def __init__(self, request, executable):
        self._request = request
        self._executable = executable  # () → a function of no arguments running it

    def __call__(self, *args):
        request_args = self._request[2]
        if len(args) == len(request_args) and all(
                a is b for a, b in zip(args, request_args, strict=True)):
            return self._executable()()
        name, fn, _args, rebuild, options = self._request
        if _CACHE_DIR is None:
            return jitted(fn, options)(*args)
        return exported_programs([(name, fn, args, rebuild, options)])[0](*args)

    def start(self):
        """Run on the request's own arguments on a thread of its own, while the calling
        thread goes on (with other programs: they run at once, one per core); returns a
        function of no arguments that waits for the outputs and returns them (or raises the
        program's error). The thread runs the compiled executable only: nothing is traced
        there, where JAX's configuration of the calling thread would not hold."""
        import threading

        run, outcome = self._executable(), {}

        def run_it():
            try:
                outcome["out"] = jax.block_until_ready(run())
            except Exception as error:  # noqa: BLE001 - raised on the waiting thread
                outcome["error"] = error

        thread = threading.Thread(target=run_it, name=f"terrajax-run-{self._request[0]}",
                                  daemon=True)
        thread.start()

        def wait():
            thread.join()
            if "error" in outcome:
                raise outcome["error"]
            return outcome["out"]
        return wait


def _loaded_executable(request, entry):
    """For `Program`: a function giving a function of no arguments that runs `request`'s
    loaded executable on its own arguments (flattened in `entry`), loading it first where it
    is not (any longer)."""
    rebuild = request[3]
    leaves, loaded = entry[2], entry[-1]

    def executable():
        if loaded not in _LOADED:
            exported_programs([request])
        compiled = _LOADED[loaded]

        def run():
            out = compiled(*leaves)
            return out if rebuild is tuple else rebuild(*out)
        return run
    return executable


def _jitted_executable(request, key):
    """The same without a cache folder: `request`'s executable compiled by
    `_compile_jitted_together` under `key`."""
    args = request[2]

    def executable():
        if key not in _COMPILED:
            _compile_jitted_together([request])
        compiled = _COMPILED[key]
        return lambda: compiled(*args)
    return executable


def prefetch(signature):
    """Start loading, each on a thread of its own, the programs that the last run recorded
    under `signature` (`remember`) ran, so that their loading overlaps what the command does
    before it needs them (reading its input files). A program whose file changed since is
    left to `exported_together`, as is everything when nothing was recorded."""
    import json
    import threading

    _USED.clear()  # a command's start: what it runs is recorded anew
    if _CACHE_DIR is None:
        return
    record = _CACHE_DIR / f"prefetch-{signature}.json"
    try:
        if not record.is_file() or record.stat().st_size > 2**20:
            return  # none, or not one of ours (a FIFO would block)
        listing = json.loads(record.read_text())
        wanted = [(str(e["name"]), str(e["key"]),
                   tuple((str(k), v) for k, v in e["options"]), str(e["sha256"]))
                  for e in listing[:8]]
    except Exception:  # noqa: BLE001 - none recorded, or unreadable: nothing to start
        return
    _load_lapack_kernels()  # here: a program's lowering would import all of scipy.linalg
    for name, key, options, digest in wanted:
        loaded = (key, options)
        if not (name.isidentifier() and key.isalnum()) or loaded in _LOADED or \
                loaded in _PREFETCHING:
            continue  # a name that is not one of ours, or loaded already
        thread = threading.Thread(target=_prefetch_one, args=(name, loaded, digest),
                                  name=f"terrajax-prefetch-{name}", daemon=True)
        _PREFETCHING[loaded] = thread
        thread.start()


def _prefetch_one(name, loaded, digest):
    """Load one program for `prefetch` into `_LOADED`, if its file is still the one recorded
    (its SHA-256 `digest`): a damaged or replaced file is left to `exported_together`, which
    says so and rebuilds it."""
    try:
        program = _load(_CACHE_DIR / f"{name}-{loaded[0]}.bin", digest)
        if program is None:
            return
        call = jax.jit(program.call, compiler_options=dict(loaded[1]) or None)
        _LOADED[loaded] = call.lower(
            *[jax.ShapeDtypeStruct(a.shape, a.dtype) for a in program.in_avals]).compile()
    except Exception:  # noqa: BLE001 - only a head start: exported_together loads it
        return


def remember(signature):
    """Record under `signature` the programs this process ran since `prefetch` (each with its
    file's SHA-256), for the next run's `prefetch`."""
    import json

    if _CACHE_DIR is None or not _USED:
        return
    listing = []
    for (key, options), name in _USED.items():
        try:
            digest = hashlib.sha256((_CACHE_DIR / f"{name}-{key}.bin").read_bytes())
        except OSError:
            continue
        listing.append({"name": name, "key": key, "options": [list(o) for o in options],
                        "sha256": digest.hexdigest()})
    try:
        handle, temporary = tempfile.mkstemp(dir=_CACHE_DIR, prefix=".prefetch-")
    except OSError:
        return  # a read-only cache: the next run loads them as it needs them
    try:
        with os.fdopen(handle, "w") as out:
            json.dump(listing, out)
        os.replace(temporary, _CACHE_DIR / f"prefetch-{signature}.json")  # whole or not at all
    except (OSError, TypeError, ValueError):
        Path(temporary).unlink(missing_ok=True)


def _flattened(name, args, options):
    """(array leaves, their treedef, the static rest, the program's key with its compiler
    options) of one request's arguments."""
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    return (leaves, treedef, static,
            (_key(name, leaves, treedef, static), tuple(sorted((options or {}).items()))))


def _compile_jitted_together(requests):
    """Compile the requests not compiled yet in this process (`jitted(fn)` for their
    `args`), several at once each on a thread of its own, into `_COMPILED`; returns each
    request's key there. The jitted functions' own caches keep the compilations too."""
    keys = [_flattened(name, args, options)[-1] for name, _fn, args, _rebuild, options in requests]
    fresh = {}
    for (name, fn, args, _rebuild, options), key in zip(requests, keys, strict=True):
        if key not in _COMPILED and key not in fresh:
            fresh[key] = (jitted(fn, options).lower(*args), name)
    if len(fresh) > 1:
        started = {key: _compile_on_thread(lowered, name)
                   for key, (lowered, name) in fresh.items()}
        _join(list(started.values()))
        _COMPILED.update({key: outcome["compiled"] for key, (_t, outcome) in started.items()})
    else:
        _COMPILED.update({key: lowered.compile() for key, (lowered, _name) in fresh.items()})
    return keys


def _compile_on_thread(lowered, name):
    """Start `lowered.compile()` on a thread of its own (its compilation is kept in JAX's
    caches for the jitted function's first call too); returns (thread, outcome): `outcome`
    holds the compiled executable ("compiled"), or the error, once the thread is done."""
    import threading

    outcome = {}

    def compile_it():
        try:
            outcome["compiled"] = lowered.compile()
        except Exception as error:  # noqa: BLE001 - judged on the calling thread
            outcome["error"] = error

    thread = threading.Thread(target=compile_it, name=f"terrajax-compile-{name}", daemon=True)
    thread.start()
    return thread, outcome


def _join(started):
    """Wait for every (thread, outcome) of `_compile_on_thread`; raise the first error."""
    for thread, _outcome in started:
        thread.join()
    for _thread, outcome in started:
        if "error" in outcome:
            raise outcome["error"]


def _path(entry):
    return _CACHE_DIR / f"{entry[0]}-{entry[-1][0]}.bin"


def _compile_together(entries, from_cache):
    """Make each entry's program callable (`_LOADED`): read from the cache where
    `from_cache` and an entry is there, else exported anew and stored; each compiled (or its
    compilation loaded) on a thread of its own, started as soon as its program is lowered.
    Returns the entries whose cached program turned out to be damaged (nothing kept)."""
    pending, damaged = [], []
    # A cached program is decoded when it is lowered and compiled: a damaged entry fails
    # there, and the decoder prints its complaint on the process's stderr, held back until
    # we know.
    with _held_stderr() as held:
        for entry in entries:
            name, fn, leaves, treedef, static, options, loaded = entry
            program = _load(_path(entry)) if from_cache else None
            if program is None:
                program = _export_and_store(_path(entry), name, fn, leaves, treedef, static)
                from_disk = False
            else:
                from_disk = True
            call = jax.jit(program.call, compiler_options=options)
            try:
                lowered = call.lower(*leaves)
            except Exception:  # noqa: BLE001 - any decoder error: rebuild the entry
                if not from_disk:
                    raise
                damaged.append(entry)
                continue
            _run_before_next_call()
            pending.append((entry, *_compile_on_thread(lowered, name), from_disk))
        for entry, thread, outcome, from_disk in pending:
            thread.join()
            if "error" not in outcome:
                _LOADED[entry[-1]] = outcome["compiled"]
            elif from_disk:
                damaged.append(entry)
            else:
                raise outcome["error"]
        held.keep = not damaged
    return damaged


def jitted(fn, compiler_options=None):
    """`eqx.filter_jit(fn)` compiled with `compiler_options` (made once per function and
    options, so that its compilations are kept)."""
    key = (fn, tuple(sorted((compiler_options or {}).items())))
    if key not in _JITTED:
        _JITTED[key] = eqx.filter_jit(fn, compiler_options=compiler_options or None)
    return _JITTED[key]


def _load_lapack_kernels():
    """Initialise jaxlib's LAPACK kernels (once) without importing all of `scipy.linalg`.

    An exported program's first call on the CPU initialises jaxlib's LAPACK kernels, which
    jaxlib takes from SciPy's `cython_blas` and `cython_lapack`, imported by name: that
    imports all of `scipy.linalg` first (0.2-0.3 s of a warm `terrajax fit`'s 3 s,
    `benchmarks/README.md`). The two extension modules need nothing else of it: they are
    loaded from their files and entered in `sys.modules` for the initialisation only, then
    taken out again, so that a later `import scipy.linalg` is SciPy's own. Anything unexpected
    (another SciPy layout, another jaxlib) leaves it to jaxlib's own import.
    """
    global _LAPACK_LOADED
    if _LAPACK_LOADED:
        return
    _LAPACK_LOADED = True
    if "scipy.linalg" in sys.modules:
        return  # imported already: nothing to save
    added = []
    try:
        import importlib.machinery
        import importlib.util

        import scipy
        from jax._src.lax.linalg import initialize_lapack

        folder = Path(scipy.__file__).parent / "linalg"
        for name in ("cython_blas", "cython_lapack"):
            full = f"scipy.linalg.{name}"
            files = [folder / (name + suffix)
                     for suffix in importlib.machinery.EXTENSION_SUFFIXES]
            found = next((f for f in files if f.is_file()), None)
            if found is None:
                return
            spec = importlib.util.spec_from_file_location(full, found)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            sys.modules[full] = module
            added.append(full)
        initialize_lapack()  # jaxlib keeps the kernels' addresses, not the modules
    except Exception:  # noqa: BLE001 - only a shortcut: jaxlib imports them itself
        return
    finally:
        for full in added:
            sys.modules.pop(full, None)


class _held_stderr:
    """Hold back what is written to file descriptor 2 (C++ libraries write there directly)
    inside the block; at its end, pass it on where `keep` (default) is true, else drop it."""

    def __enter__(self):
        self.keep = True
        try:
            sys.stderr.flush()
            self._saved = os.dup(2)
            self._file = tempfile.TemporaryFile()
            os.dup2(self._file.fileno(), 2)
        except (OSError, ValueError):
            self._saved = None  # no descriptor 2 to redirect: nothing held
        return self

    def __exit__(self, *exc):
        if self._saved is None:
            return False
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._file.seek(0)
        text = self._file.read()
        self._file.close()
        if self.keep and text:
            os.write(2, text)
        return False


#: A cached program larger than this is not one of terrajax's (they are a few MB).
MAX_EXPORT_BYTES = 256 * 2**20


def _load(path, digest=None):
    """The exported program stored at `path`, or None (none yet; not a regular file, too
    large, unreadable, not an export, or other bytes than the SHA-256 `digest` where one is
    given: it is then exported anew and replaced)."""
    try:
        if not path.is_file() or path.stat().st_size > MAX_EXPORT_BYTES:
            return None  # a FIFO would block, a link to a device never end
        data = path.read_bytes()
        if digest is not None and hashlib.sha256(data).hexdigest() != digest:
            return None
        return jax.export.deserialize(bytearray(data))
    except Exception:  # noqa: BLE001 - unreadable or corrupt (any parser error): export anew
        return None


def _export_and_store(path, name, fn, leaves, treedef, static):
    """Export `fn` for `leaves`' shapes and store it at `path` (atomically; a cache that
    cannot be written is skipped)."""

    def flat(*values):
        dynamic = jax.tree_util.tree_unflatten(treedef, values)
        return jax.tree_util.tree_leaves(fn(*eqx.combine(dynamic, static)))

    shapes = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]
    program = jax.export.export(jax.jit(flat))(*shapes)
    payload = program.serialize()
    try:
        _CACHE_DIR.mkdir(parents=True, exist_ok=True)
        if path.exists() and not path.is_file():
            return program  # a FIFO or a device in its place: leave it, run from memory
        handle, temporary = tempfile.mkstemp(dir=_CACHE_DIR, prefix=f".{name}-")
    except OSError:
        return program  # a read-only cache: the program still runs
    try:
        with os.fdopen(handle, "wb") as out:
            out.write(payload)
        os.replace(temporary, path)  # whole or not at all, also with several processes
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        if not isinstance(sys.exc_info()[1], OSError):
            raise
    return program
