"""Control over XLA's operator fusion and memory: `materialise` computes values once, into
memory; `vmap_in_chunks` keeps a large batch's temporaries small enough for the caches;
`fast_compilation` chooses XLA:CPU's faster-compiling code generator.

XLA fuses a value's computation into each loop that reads it, and where that loop broadcasts
the value (a per-wheel or per-face constant read at every quadrature node or trial angle) it
evaluates it again for every element. XLA's CPU backend removes `lax.optimization_barrier`
before fusion, so the barrier does not prevent this. A loop is a fusion boundary XLA keeps:
`materialise` passes its values through a two-trip `while_loop` whose body XLA cannot prove to
be the identity (a loop of one trip, or one that only counts, is removed).

This relies on how XLA:CPU fuses, measured with jax 0.10.2 (`pyproject.toml` bounds jax to
the releases measured). On a release that fuses otherwise the values and derivatives stay
exact (the loop is an identity); only the speed-up can be lost, which `benchmarks/` shows.

`TERRAJAX_PLAIN=1` in the environment (read at import) turns this module's and `_trig`'s
tuning off: `materialise` is then the identity, and sine and cosine are `jnp.sin` and
`jnp.cos`, so the physics runs as its equations read (`tests/test_plain_path.py` holds the
two paths equal).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["materialise", "vmap_in_chunks", "map_in_chunks", "fast_compilation", "PLAIN"]

#: The plain `jnp` path, without the XLA:CPU tuning (`TERRAJAX_PLAIN=1`).
PLAIN = os.environ.get("TERRAJAX_PLAIN", "") == "1"

#: XLA:CPU's older (elemental) code generator instead of its fusion emitters: the models
#: compile in about half the time (benchmarks/README.md, "Time to first result"); at run time
#: the compiled fit and `wheel_forces` are 10-25 % slower with it, the sweep's chunk faster
#: (it chooses its own generator either way: "The sweep's code generator and stage
#: hand-over"). The results agree to rounding.
FAST_COMPILATION_FLAG = "--xla_cpu_use_fusion_emitters=false"


def fast_compilation() -> bool:
    """Make XLA:CPU compile with `FAST_COMPILATION_FLAG`, for this process, unless `XLA_FLAGS`
    already chooses the code generator. It takes effect only before JAX's first computation
    (XLA reads its flags once); returns whether it did. The command line calls it first."""
    from jax._src import xla_bridge

    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return False
    if xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FAST_COMPILATION_FLAG}".strip()
    return True


@jax.custom_jvp
def _materialise(values):
    """`values` (a pytree of arrays), computed once and written to memory (see module doc).

    The identity for values and derivatives (forward and reverse mode): the loop runs on the
    primal values only, and tangents pass straight through. Under `vmap` the loop runs once
    over the whole batch, and it never reads across the batch (so a batch sharded over
    devices needs no communication).
    """
    return _loop_identity(values)


@_materialise.defjvp
def _materialise_jvp(primals, tangents):
    (values,), (values_dot,) = primals, tangents
    # _materialise, not the loop itself: higher derivatives differentiate this line again.
    return _materialise(values), values_dot


def _loop(values):
    """The identity through a two-trip loop whose body XLA cannot prove to be one."""

    def step(count, carried):
        # Never true (count ≥ 0), but XLA cannot prove it, so the loop is not simplified away.
        bump = jnp.where(count < 0, 1, 0)

        def touch(a):
            # Adds −0 to one element (the exact identity, also for −0 and NaN): O(1), in
            # place, and it reads nothing, so a batch sharded over devices needs no
            # communication (adding a replicated scalar is local to the owning device).
            a = jnp.asarray(a)
            if a.dtype == jnp.bool_:
                return a
            return a.at[(0,) * a.ndim].add(-bump.astype(a.dtype))

        return jax.tree_util.tree_map(touch, carried)

    return jax.lax.fori_loop(0, 2, step, values)


@jax.custom_batching.custom_vmap
def _loop_identity(values):
    return _loop(values)


@_loop_identity.def_vmap
def _loop_identity_vmap(axis_size, in_batched, values):
    # The batched values are plain arrays here: one loop for the whole batch.
    return _loop(values), in_batched[0]


def _as_they_are(values):
    """`values` as they are (the plain path, `TERRAJAX_PLAIN=1`)."""
    return values


#: `values` (a pytree of arrays) computed once and written to memory: the identity for values
#: and derivatives (`_materialise`; with `PLAIN`, the identity itself).
materialise: Callable[[Any], Any] = _as_they_are if PLAIN else _materialise


def vmap_in_chunks(fn: Callable, chunk: int, *args):
    """`jax.vmap(fn)(*args)` (every leaf of `args` batched along its leading axis, N), run
    through `lax.map` in equal chunks of at most `chunk` elements when N is larger.

    A vmapped model's temporaries grow with the batch; once they outgrow the caches every
    element costs more (benchmarks/README.md)."""
    return map_in_chunks(lambda a: jax.vmap(fn)(*a), chunk, args)


def map_in_chunks(fn: Callable, chunk: int, args):
    """`fn(args)` for a batch `args` (a pytree, every leaf batched along its leading axis,
    N), where `fn` maps a batch to a batch of the same size, through `lax.map` in equal
    chunks of at most `chunk` elements when N is larger. Equal chunks (the last padded with
    copies of the last element, then dropped) compile `fn` once, not once more for a
    remainder."""
    size = jax.tree_util.tree_leaves(args)[0].shape[0]
    if size <= chunk:
        return fn(args)
    chunks = -(-size // chunk)
    width = -(-size // chunks)
    pad = chunks * width - size

    def split(x):
        if pad:
            x = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad,) + x.shape[1:])])
        return x.reshape((chunks, width) + x.shape[1:])

    result = jax.lax.map(fn, jax.tree_util.tree_map(split, args))
    return jax.tree_util.tree_map(lambda a: a.reshape((chunks * width,) + a.shape[2:])[:size],
                                  result)
