"""A damped, projected Newton solver with continuation stages, batched and differentiated
implicitly.

The solver knows nothing of wheels: it finds a root of `fn(x, eps) = 0`, where `eps` is a
homotopy parameter that runs through a `schedule` of stages (the equilibrium uses it for the
shear direction's regularisation, from smooth to nearly exact). An element iterates at stage k
until its residual is below the stage tolerance, then moves on to stage k + 1 from there; only
the last stage's residual counts as converged. Gradients come from `jax.lax.custom_root`
(implicit function theorem) at the last stage: nothing is differentiated through the
iterations.

Interface (used by `_equilibrium` and `_axles`): `NewtonState`, `newton_init`, `newton_run`,
`newton_solve`, `newton_batch`, `root_solve`, `implicit_root`, `with_tangents_of`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from ._fusion import map_in_chunks

__all__ = ["NewtonState", "newton_init", "newton_run", "newton_solve", "newton_batch",
           "root_solve", "implicit_root", "with_tangents_of"]

STALL_PATIENCE = 6  # iterations without a 10 % drop of ‖F‖₂ before giving up
PIN_PATIENCE = 4  # consecutive iterations whose step the bounds cut before giving up
# Trial steps 1, 1/2, 1/4, 1/8: converging conditions need no more, and under vmap every
# element pays for the most that any element takes.
LINE_SEARCH_STEPS = 4
#: Residual norm at which an intermediate stage hands over to the next (or `tol` if larger);
#: `newton_batch` takes its own.
STAGE_TOL = 1e-4


class NewtonState(eqx.Module):
    """The iteration state of one system (under `vmap`, every field gains the batch axis).

    - `x`: the unknowns, shape (d,) (units of the caller's layout).
    - `iterations`: Newton iterations taken, shape () int.
    - `done`: True once converged or given up, shape () bool.
    - `best`: the lowest ‖F‖₂ reached at the current stage [-], shape ().
    - `stall`: iterations since ‖F‖₂ last dropped by 10 %, shape () int.
    - `pinned`: consecutive iterations whose step the bounds cut, shape () int.
    - `stage`: index of the current continuation stage in the schedule, shape () int.
    - `evaluated`: True when `f`, `jac` and `aux` are those at `x` and the current stage,
      shape () bool (False before the first evaluation and after a stage hands over).
    - `f`: the residual at `x`, shape (d,); `jac`: ∂F/∂x there, shape (d, d); `aux`: what
      the caller's `jacobian` computed beside them there (a pytree; () by default).
    - `step`: the Newton step from `x`, shape (d,); `t`: the line search's trial length,
      shape (); `trial`: trials taken of this step, shape () int.
    - `origin`: the start x0, shape (d,); `restart`: True while a cold start through the
      continuation stages may still start again from `origin` at the last stage (once), shape
      () bool; `solved`: True once the last stage's residual is below the tolerance, shape
      () bool; `first_x`, `first_iterations`: where the first attempt gave up, reported
      instead if the restart fails too.
    """

    x: jax.Array
    iterations: jax.Array
    done: jax.Array
    best: jax.Array
    stall: jax.Array
    pinned: jax.Array
    stage: jax.Array
    evaluated: jax.Array
    f: jax.Array
    jac: jax.Array
    aux: object
    step: jax.Array
    t: jax.Array
    trial: jax.Array
    origin: jax.Array
    restart: jax.Array
    solved: jax.Array
    first_x: jax.Array
    first_iterations: jax.Array


def _default_jacobian(fn):
    def with_value(x, eps):
        r = fn(x, eps)
        return r, r

    def jacobian(x, eps):
        jac, f = jax.jacfwd(with_value, has_aux=True)(x, eps)
        return jac, f, ()

    return jacobian


def newton_init(x0, active=True, stage=0, aux=()) -> NewtonState:
    """The state before the first iteration. `active` False marks the system done (a batched
    retry where only some elements need it then costs nothing for the others); `stage` is the
    first continuation stage (a warm start near a last-stage root starts at the last stage).
    `aux`: the shapes (`jax.ShapeDtypeStruct` pytree) of the aux that the solver's `jacobian`
    returns (declared, so that the model is not traced once more to find them)."""
    d = x0.shape[0]
    jac, f = jnp.zeros((d, d), x0.dtype), jnp.zeros((d,), x0.dtype)
    aux = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), aux)
    stage = jnp.asarray(stage, jnp.int32)
    return NewtonState(x=x0, iterations=jnp.asarray(0), done=~jnp.asarray(active),
                       best=jnp.asarray(jnp.inf, x0.dtype), stall=jnp.asarray(0),
                       pinned=jnp.asarray(0), stage=stage,
                       evaluated=jnp.asarray(False), f=f, jac=jac, aux=aux,
                       step=jnp.zeros_like(x0), t=jnp.asarray(1.0, x0.dtype),
                       trial=jnp.asarray(0), origin=x0, restart=stage == 0,
                       solved=jnp.asarray(False), first_x=x0, first_iterations=jnp.asarray(0))


def _restart_or_stop(st: NewtonState, gave_up, last) -> NewtonState:
    """Where a cold start through the continuation stages gave up, start once more from its
    origin at the last stage: the smoother stages can follow a branch that folds away as
    the regularisation narrows, while the problem itself has a root elsewhere (a rover
    levelled to within the sidewall face switch's band)."""
    again = gave_up & st.restart
    return dataclasses.replace(
        st, x=jnp.where(again, st.origin, st.x), done=st.done & ~again,
        best=jnp.where(again, jnp.inf, st.best), stall=jnp.where(again, 0, st.stall),
        pinned=jnp.where(again, 0, st.pinned),
        stage=jnp.where(again, jnp.asarray(last, st.stage.dtype), st.stage),
        evaluated=st.evaluated & ~again, restart=st.restart & ~again,
        first_x=jnp.where(again, st.x, st.first_x),
        first_iterations=jnp.where(again, st.iterations, st.first_iterations))


def settle(st: NewtonState, max_steps) -> NewtonState:
    """The state to report once the iterations are over: where a restart (`_restart_or_stop`)
    failed too, the first attempt's iterate and iteration count, so that the failure is
    classified as it was found."""
    over = st.done | (st.iterations >= max_steps)
    revert = over & ~st.solved & (st.first_iterations > 0)
    return dataclasses.replace(
        st, x=jnp.where(revert, st.first_x, st.x),
        iterations=jnp.where(revert, st.first_iterations, st.iterations),
        evaluated=st.evaluated & ~revert)


def _norm(r):
    # The 2-norm merit: the Newton direction is always a descent direction for it.
    return jnp.sqrt(jnp.sum(r * r))


def _newton_step(jac, f, limits):
    step = jnp.linalg.solve(jac, f)
    step = jnp.where(jnp.all(jnp.isfinite(step)), step, jnp.zeros_like(step))
    return step / jnp.maximum(jnp.max(jnp.abs(step) / limits), 1.0)


def _select(flag, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(flag, a, b), new, old)


def newton_run(fn, state: NewtonState, schedule, max_steps, tol, project, step_limits,
               jacobian=None) -> NewtonState:
    """Damped Newton with backtracking on ‖F‖₂ and projection onto the bounds, from `state`,
    until done, returning the state (`newton_batch` runs the same passes, `_trial_pass`,
    over a batch itself, skipping its finished elements).

    `fn(x, eps)` is the residual at stage parameter `eps = schedule[stage]` (`schedule` a 1-D
    array; its last entry is the problem to solve); `jacobian(x, eps)` gives (∂fn/∂x, fn,
    aux), aux anything else the caller wants at the same point (default `jax.jacfwd`, no
    aux). `project(x)` maps onto the bounds and `step_limits` (d,) caps each unknown's step.
    A stage hands over at ‖F‖₂ < max(`STAGE_TOL`, tol). Stops when the last stage's
    ‖F‖₂ < tol, when ‖F‖₂ has not dropped by 10 % in `STALL_PATIENCE` iterations, when the
    bounds have cut the step `PIN_PATIENCE` times in a row (the iterate creeps along a bound
    toward a root outside: the caller classifies it), or after `max_steps`. Under `vmap`
    every element pays for the slowest, so giving up early on hopeless ones matters.

    Each pass of the loop evaluates `jacobian` once, at one point: the start (or after a
    stage hands over), or a line-search trial, whose Jacobian, once the trial is accepted,
    gives the next step. So the compiled program holds one copy of the model, where a
    Jacobian at the iterate and a residual at each trial would be two (XLA compiles each
    call site anew; the model's compilation is most of a cold start). The iterates are
    those of the textbook loop: a trial is accepted when ‖F‖₂ ≤ (1 − 1e-4·t)·‖F(x)‖₂, with
    t = 1, 1/2, ..., and the last of `LINE_SEARCH_STEPS` trials is taken regardless.
    """
    loop = _make_loop(fn, schedule, tol, project, step_limits, jacobian, state.x.dtype)
    return jax.lax.while_loop(lambda st: _pending(st, max_steps),
                              lambda st: _trial_pass(loop, st), state)


def _pending(st: NewtonState, max_steps):
    """Whether `st` iterates on: not done and under `max_steps` iterations."""
    return ~st.done & (st.iterations < max_steps)


def _make_loop(fn, schedule, tol, project, step_limits, jacobian, dtype,
               stage_tol=STAGE_TOL) -> _Loop:
    schedule = jnp.asarray(schedule, dtype)
    return _Loop(schedule=schedule, last=schedule.shape[0] - 1,
                 limits=jnp.asarray(step_limits, dtype), tol=tol,
                 stage_tol=jnp.maximum(stage_tol, tol), project=project,
                 evaluate=_default_jacobian(fn) if jacobian is None else jacobian)


@dataclasses.dataclass(frozen=True)
class _Loop:
    """What every pass of `newton_run`'s loop reads (closed over, not carried)."""

    schedule: jax.Array  # the stages' eps, (stages,)
    last: int  # the last stage's index
    limits: jax.Array  # each unknown's step cap, (d,)
    tol: float  # the last stage's tolerance on ‖F‖₂
    stage_tol: jax.Array  # an intermediate stage's
    project: Callable  # onto the bounds
    evaluate: Callable  # (∂F/∂x, F, aux) at (x, eps)


def _trial_pass(loop: _Loop, st: NewtonState) -> NewtonState:
    """One pass of the one-evaluation loop: the first evaluation at x (its step next), or a
    line-search trial, accepted (the iteration ends there) or halved."""
    eps = loop.schedule[st.stage]
    trial = st.x - st.t * st.step
    point = jnp.where(st.evaluated, loop.project(trial), st.x)
    jac, f, aux = loop.evaluate(point, eps)
    new_norm = _norm(f)
    fresh_step = _newton_step(jac, f, loop.limits)
    # A first evaluation (or one after a stage handed over) at x: take its step next.
    started = dataclasses.replace(st, evaluated=jnp.asarray(True), f=f, jac=jac, aux=aux,
                                  step=fresh_step, t=jnp.asarray(1.0, st.t.dtype),
                                  trial=jnp.asarray(0))
    # A trial of the step: accept it, or halve the step and try again.
    accepted = new_norm <= (1.0 - 1e-4 * st.t) * _norm(st.f)
    moves = accepted | (st.trial + 1 >= LINE_SEARCH_STEPS)
    backtracked = dataclasses.replace(st, t=0.5 * st.t, trial=st.trial + 1)
    # The Newton iteration ends at the trial point.
    moved, gave_up, advance = _iterated(loop, started, st, point, new_norm,
                                        jnp.any(point != trial))
    moved = _restart_or_stop(dataclasses.replace(moved, evaluated=~advance), gave_up,
                             loop.last)
    return _select(~st.evaluated, started, _select(moves, moved, backtracked))


def _iterated(loop: _Loop, base: NewtonState, st: NewtonState, x_new, new_norm, clipped):
    """(`base` at the end of the Newton iteration from `st` to `x_new` with ‖F‖₂ `new_norm`,
    whether it gave up, whether its stage handed over): the stall and pin counts, the stage
    hand-over at the stage's tolerance, done at the last stage's."""
    improved = new_norm < 0.9 * st.best
    best = jnp.where(improved, new_norm, st.best)
    stall = jnp.where(improved, 0, st.stall + 1)
    pinned = jnp.where(clipped, st.pinned + 1, 0)
    final = st.stage == loop.last
    stuck_step = jnp.max(jnp.abs(x_new - st.x)) < 1e-15
    reached = (new_norm < jnp.where(final, loop.tol, loop.stage_tol)) | stuck_step
    advance = reached & ~final
    gave_up = ((stall >= STALL_PATIENCE) | (pinned >= PIN_PATIENCE)) & ~reached
    done = ((reached & final) | gave_up) & ~advance
    moved = dataclasses.replace(
        base, x=x_new, iterations=st.iterations + 1, done=done,
        best=jnp.where(advance, jnp.inf, best), stall=jnp.where(advance, 0, stall),
        pinned=jnp.where(advance, 0, pinned),
        stage=st.stage + advance.astype(st.stage.dtype),
        solved=reached & final & (new_norm < loop.tol))
    return moved, gave_up, advance


def newton_solve(fn, x0, schedule, max_steps, tol, project, step_limits, active=True,
                 stage=0, jacobian=None, aux=()):
    """`newton_run` from x0 to the end (`aux`: the shapes of `jacobian`'s aux, as in
    `newton_init`); returns (x, iterations)."""
    state = _solved(fn, x0, schedule, max_steps, tol, project, step_limits, active, stage,
                    jacobian, aux)
    return state.x, state.iterations


def _solved(fn, x0, schedule, max_steps, tol, project, step_limits, active, stage, jacobian,
            aux) -> NewtonState:
    """`newton_solve`'s final state (`settle`d)."""
    state = newton_run(fn, newton_init(x0, active, stage, aux), schedule, max_steps, tol,
                       project, step_limits, jacobian)
    return settle(state, max_steps)


#: Elements per chunk of a batch's pass: beyond a few hundred, the forward-mode model's
#: temporaries outgrow the caches and each element's pass costs about twice as much
#: (benchmarks/README.md, "Chunked passes, direct starts and the design's programs").
PASS_CHUNK = 256


def newton_batch(fn, params, guesses, stages, schedule, max_steps, tol, project, step_limits,
                 jacobian=None, aux=(), stage_tol=STAGE_TOL):
    """Newton on N independent systems fn(p, x, eps) = 0, p an element of the pytree `params`
    (leading axis N), from `guesses` (N, d) at first stages `stages` (N,) int;
    `jacobian(p, x, eps)` and `aux` (its aux's shapes) as in `newton_run` and `newton_init`;
    an intermediate stage hands over at ‖F‖₂ < max(`stage_tol`, tol).
    Returns the final `NewtonState` (leading axis
    N): `x`, `iterations`, and where `evaluated` (and the last stage reached) the residual,
    Jacobian and aux at `x`.

    Under `vmap` a while loop runs until its slowest element is done, and every element pays
    for every pass. So a batch larger than `PASS_CHUNK` goes through each pass in chunks of
    that size, its unfinished elements sorted to the front first, and a chunk with none of
    them is skipped: an element costs about the passes it takes itself. Each element follows
    exactly the iterations it would alone.
    """
    n = guesses.shape[0]

    def one_pass(p, st):
        jac = None if jacobian is None else (lambda x, eps: jacobian(p, x, eps))
        loop = _make_loop(lambda x, eps: fn(p, x, eps), schedule, tol, project, step_limits,
                          jac, st.x.dtype, stage_tol)
        return _trial_pass(loop, st)

    def pending(st):
        return _pending(st, max_steps)

    def chunk_pass(chunk):
        ps, st = chunk
        going = pending(st)
        return jax.lax.cond(jnp.any(going),
                            lambda: jax.vmap(_select)(going, jax.vmap(one_pass)(ps, st), st),
                            lambda: st)

    def body(carry):
        # What `jax.vmap` makes of `newton_run`'s loop (iterate while any element goes on,
        # keep the finished ones as they are), one pass per trip.
        ps, st, order = carry
        if n > PASS_CHUNK:
            front = jnp.argsort(~pending(st), stable=True)  # unfinished first
            ps, st, order = jax.tree_util.tree_map(lambda a: a[front], (ps, st, order))
        return ps, map_in_chunks(chunk_pass, PASS_CHUNK, (ps, st)), order

    state = jax.vmap(lambda x0, k: newton_init(x0, True, k, aux))(guesses, stages)
    _, state, order = jax.lax.while_loop(lambda c: jnp.any(pending(c[1])), body,
                                         (params, state, jnp.arange(n)))
    if n > PASS_CHUNK:  # back to the callers' order
        state = jax.tree_util.tree_map(lambda a: a.at[order].set(a), state)
    return jax.vmap(lambda st: settle(st, max_steps))(state)


def _tangent_solve(g, y):
    return jnp.linalg.solve(jax.jacfwd(g)(y), y)


def implicit_root(fn, x, solve=None):
    """A root of fn with the gradients of the implicit function (`jax.lax.custom_root`).

    Without `solve`, x is a root found elsewhere and the forward pass returns it as it is;
    with it, the root is `solve(fn, x)` (x the start), which is never differentiated."""
    solve = (lambda f, x0: x0) if solve is None else solve
    return jax.lax.custom_root(fn, jax.lax.stop_gradient(x), solve, _tangent_solve)


def with_tangents_of(model, args, values):
    """`model(*args)` where it is differentiated, `values` where it is not: `values` are the
    model's outputs at `args` as computed already (the solver's last evaluation, made
    without gradients), so that a program that differentiates nothing does not evaluate the
    model again, and one that does evaluates it once, in the JVP (whose primal is then the
    model's own, so that higher derivatives hold too). `model` (a pure function of `args`,
    closing over no traced value) gives a pytree of floating arrays shaped as `values`."""
    @jax.custom_jvp
    def reuse(args, values):
        del args
        return values

    @reuse.defjvp
    def reuse_jvp(primals, tangents):
        (args, _), (args_dot, _) = primals, tangents
        return jax.jvp(lambda a: model(*a), (args,), (args_dot,))

    return reuse(args, values)


def root_solve(fn, guess, schedule, max_steps, tol, project, step_limits, active=True,
               stage=0, jacobian=None, aux=(), last_evaluation=False):
    """Newton (`newton_solve` on `fn(x, eps)`; `jacobian`, `aux` as there) for the forward
    pass, `jax.lax.custom_root` on the last stage's `fn(x, schedule[-1])` for the implicit
    gradients. Returns (x, iterations as a float); with `last_evaluation`, also (f, aux,
    current): the solver's last evaluation (the residual, `jacobian`'s aux), without
    gradients, and whether it is at x and the last stage (else it is stale)."""
    target = jnp.asarray(schedule)[-1]
    last = jnp.asarray(schedule).shape[0] - 1

    def solve(_, x0):
        state = _solved(fn, x0, schedule, max_steps, tol, project, step_limits, active, stage,
                        jacobian, aux)
        # custom_root's JVP rule wants a floating auxiliary output (no float0 tangents).
        iterations = state.iterations.astype(x0.dtype)
        if not last_evaluation:
            return state.x, iterations
        current = state.evaluated & (state.stage == last)
        evaluation = jax.tree_util.tree_map(lambda a: a.astype(x0.dtype),
                                            (state.f, state.aux, current))
        return state.x, (iterations, evaluation)

    x, out = jax.lax.custom_root(lambda x: fn(x, target), guess, solve, _tangent_solve,
                                 has_aux=True)
    if not last_evaluation:
        return x, out
    iterations, (f, evaluated_aux, current) = out
    evaluated_aux = jax.tree_util.tree_map(lambda a, shape: a.astype(shape.dtype),
                                           evaluated_aux, aux)
    return x, iterations, (f, evaluated_aux, current > 0.5)
