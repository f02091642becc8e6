"""Control over XLA's operator fusion: `materialise` computes values once, into memory.

XLA fuses a value's computation into each loop that reads it, and where that loop broadcasts
the value (a per-wheel or per-face constant read at every quadrature node or trial angle) it
evaluates it again for every element. XLA's CPU backend removes `lax.optimization_barrier`
before fusion, so the barrier does not prevent this. A loop is a fusion boundary XLA keeps:
`materialise` passes its values through a `while_loop` whose trip count (one) XLA cannot
determine at compile time.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["materialise"]


@jax.custom_jvp
def materialise(values):
    """`values` (a pytree of arrays), computed once and written to memory (see module doc).

    The identity for values and derivatives (forward and reverse mode): the loop runs on the
    primal values only, and tangents pass straight through. Under `vmap` the loop runs once
    over the whole batch (a batched loop would test its condition per element).
    """
    return _loop_identity(values)


@materialise.defjvp
def _materialise_jvp(primals, tangents):
    (values,), (values_dot,) = primals, tangents
    # materialise, not the loop itself: higher derivatives differentiate this line again.
    return materialise(values), values_dot


@jax.custom_batching.custom_vmap
def _loop_identity(values):
    leaves = jax.tree_util.tree_leaves(values)
    if not leaves:
        return values
    # A trip count XLA cannot fold: 1 for every finite or infinite first element, 0 for NaN
    # (either way the output equals the input).
    first = jnp.ravel(leaves[0])[0]
    trips = jnp.where(first == first, 1, 0)

    def keep_going(state):
        return state[0] < trips

    def step(state):
        count, carried = state
        # Never true (count ≥ 0), but XLA cannot prove it, so the loop is not simplified away
        # (a loop that only counts is removed, and its values forwarded into the fusions).
        flip = count < 0

        def touch(a):  # one element, updated in place: no pass over the array
            a = jnp.asarray(a)
            corner = (0,) * a.ndim
            return a.at[corner].set(jnp.where(flip, -a[corner], a[corner]))

        return count + 1, jax.tree_util.tree_map(touch, carried)

    return jax.lax.while_loop(keep_going, step, (jnp.zeros((), jnp.int32), values))[1]


@_loop_identity.def_vmap
def _loop_identity_vmap(axis_size, in_batched, values):
    # The batched values are plain arrays here: one loop, with an unbatched trip count.
    return _loop_identity(values), in_batched[0]
