"""The Newton solver on toy problems of its own: convergence, bounds, stages, batches and the
implicit gradients."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from terrajax._newton import (
    PASS_CHUNK,
    implicit_root,
    newton_batch,
    newton_solve,
    root_solve,
    with_tangents_of,
)


def no_bounds(x):
    return x


def test_scalar_cubic_converges_to_its_real_root():
    # x³ − 2x − 5 = 0 (Newton's own example): root 2.0945514815423265
    def fn(x, _):
        return x**3 - 2 * x - 5

    x, iterations = newton_solve(fn, jnp.array([2.0]), jnp.array([0.0]), 40, 1e-13, no_bounds,
                                 (10.0,))
    assert abs(float(x[0]) - 2.0945514815423265) < 1e-12
    assert 2 <= int(iterations) <= 8


def test_bounded_system_stops_on_the_bound_without_a_root_inside():
    # (x − 3, y − 1) = 0 with x clipped to ≤ 2: the iterate creeps along the bound and the
    # solver gives up (pinned) instead of running to max_steps.
    def fn(x, _):
        return jnp.stack([x[0] - 3.0, x[1] - 1.0])

    def project(x):
        return jnp.stack([jnp.minimum(x[0], 2.0), x[1]])

    x, iterations = newton_solve(fn, jnp.array([0.0, 0.0]), jnp.array([0.0]), 40, 1e-12,
                                 project, (10.0, 10.0))
    assert float(x[0]) == 2.0
    assert abs(float(x[1]) - 1.0) < 1e-12
    assert int(iterations) < 40


def test_two_dimensional_system_with_a_bound_finds_the_admissible_root():
    # x² + y² = 4, x = y: roots ±(√2, √2); the bound x ≥ 0 selects the positive one from a
    # start whose plain Newton step would cross to the negative side.
    def fn(x, _):
        return jnp.stack([x[0] ** 2 + x[1] ** 2 - 4.0, x[0] - x[1]])

    def project(x):
        return jnp.stack([jnp.maximum(x[0], 0.0), x[1]])

    x, _ = newton_solve(fn, jnp.array([0.1, 0.3]), jnp.array([0.0]), 60, 1e-12, project,
                        (1.0, 1.0))
    np.testing.assert_allclose(np.asarray(x), [np.sqrt(2.0), np.sqrt(2.0)], atol=1e-10)


def test_stages_hand_over_and_only_the_last_counts():
    # fn(x, eps) = x − eps: stage roots 1, 0.5, then 0.25; the result is the last one's.
    def fn(x, eps):
        return x - eps

    schedule = jnp.array([1.0, 0.5, 0.25])
    x, iterations = newton_solve(fn, jnp.array([3.0]), schedule, 40, 1e-12, no_bounds, (10.0,))
    assert float(x[0]) == 0.25
    assert int(iterations) == 3  # one exact Newton step per stage
    # a warm start at the last stage skips the others
    x, iterations = newton_solve(fn, jnp.array([3.0]), schedule, 40, 1e-12, no_bounds, (10.0,),
                                 stage=2)
    assert float(x[0]) == 0.25 and int(iterations) == 1


def test_batch_in_chunks_has_each_system_follow_its_own_iterations():
    n = PASS_CHUNK + 40
    targets = jnp.linspace(1.0, 50.0, n)

    def fn(c, x, _):
        return jnp.stack([x[0] ** 3 - c])

    guesses = jnp.ones((n, 1))
    state = newton_batch(fn, targets, guesses, jnp.zeros(n, jnp.int32), jnp.array([0.0]), 60,
                         1e-12, no_bounds, (100.0,))
    x, iterations = state.x, state.iterations
    np.testing.assert_allclose(np.asarray(x[:, 0]), np.cbrt(np.asarray(targets)), rtol=1e-12)
    alone = [int(newton_solve(lambda z, e, c=c: fn(c, z, e), jnp.ones(1), jnp.array([0.0]), 60,
                              1e-12, no_bounds, (100.0,))[1]) for c in targets[::37]]
    assert np.asarray(iterations)[::37].tolist() == alone


def test_a_batch_hands_its_stages_over_at_its_own_tolerance():
    # fn(x, eps) = x³ − eps from x = 3: Newton nears each stage's root from above, so a looser
    # hand-over takes fewer iterations at the first stage, and the last stage's root is the
    # same to the tolerance.
    def fn(_, x, eps):
        return jnp.stack([x[0] ** 3 - eps])

    schedule = jnp.array([8.0, 1.0])
    runs = {tol: newton_batch(fn, jnp.zeros(1), jnp.full((1, 1), 3.0), jnp.zeros(1, jnp.int32),
                              schedule, 60, 1e-12, no_bounds, (100.0,), stage_tol=tol)
            for tol in (1e-4, 1e-1)}
    tight, loose = (runs[t] for t in (1e-4, 1e-1))
    assert int(loose.iterations[0]) < int(tight.iterations[0])
    for state in (tight, loose):
        assert abs(float(state.x[0, 0]) - 1.0) < 1e-12


def test_implicit_gradients_match_the_closed_form():
    # root of x³ − a = 0 is a^(1/3): d/da = a^(−2/3)/3
    def root(a):
        def fn(x, _):
            return x**3 - a

        x, _ = root_solve(fn, jnp.array([1.0]), jnp.array([0.0]), 60, 1e-14, no_bounds, (10.0,))
        return x[0]

    a = 7.0
    assert abs(float(jax.grad(root)(a)) - a ** (-2 / 3) / 3) < 1e-12
    check_grads(root, (a,), order=1, modes=("fwd", "rev"))

    def attached(a):
        return implicit_root(lambda x: x**3 - a, jnp.cbrt(jnp.array([a])))[0]

    check_grads(attached, (a,), order=1, modes=("fwd", "rev"))


def _textbook_newton(fn, x, schedule, max_steps, tol, project, limits):
    """The textbook loop in NumPy, with the solver's rules written out: at each iteration the
    Jacobian (`jax.jacfwd`) at the iterate, the step capped by `limits`, then the residual
    alone at trials t = 1, 1/2, 1/4, 1/8 (the last taken regardless); a stage hands over at
    ‖F‖₂ < max(STAGE_TOL, tol); a cold start that stalls or stays pinned restarts once from
    its origin at the last stage. Returns (x, iterations)."""
    from terrajax._newton import LINE_SEARCH_STEPS, PIN_PATIENCE, STAGE_TOL, STALL_PATIENCE

    def residual(x, eps):
        return np.asarray(fn(jnp.asarray(x), eps))

    def jacobian(x, eps):
        return np.asarray(jax.jacfwd(fn)(jnp.asarray(x), eps))

    def bounded(x):
        return np.asarray(project(jnp.asarray(x)))

    x = np.asarray(x, float)
    origin, stage, last = x.copy(), 0, len(schedule) - 1
    best, stall, pinned, restart = np.inf, 0, 0, True
    for iterations in range(1, max_steps + 1):
        eps = float(schedule[stage])
        f = residual(x, eps)
        step = np.linalg.solve(jacobian(x, eps), f)
        step = step if np.all(np.isfinite(step)) else np.zeros_like(step)
        step = step / max(np.max(np.abs(step) / np.asarray(limits)), 1.0)
        f_norm, t = np.linalg.norm(f), 1.0
        for k in range(LINE_SEARCH_STEPS):
            trial = x - t * step
            x_new = bounded(trial)
            new_norm = np.linalg.norm(residual(x_new, eps))
            if new_norm <= (1.0 - 1e-4 * t) * f_norm or k == LINE_SEARCH_STEPS - 1:
                break
            t *= 0.5
        improved = new_norm < 0.9 * best
        best, stall = (new_norm, 0) if improved else (best, stall + 1)
        pinned = pinned + 1 if np.any(x_new != trial) else 0
        final = stage == last
        reached = new_norm < (tol if final else max(STAGE_TOL, tol)) or \
            np.max(np.abs(x_new - x)) < 1e-15
        x = x_new
        if reached and final:
            return x, iterations
        if reached:
            stage, best, stall, pinned = stage + 1, np.inf, 0, 0
        elif stall >= STALL_PATIENCE or pinned >= PIN_PATIENCE:
            if not restart:
                return x, iterations
            x, stage, best, stall, pinned, restart = origin.copy(), last, np.inf, 0, 0, False
    return x, max_steps


def test_the_one_evaluation_loop_takes_the_textbook_iterates():
    """The solver evaluates the Jacobian once per pass, at the start or at a line-search
    trial, and takes an accepted trial's Jacobian for the next step: the iteration of the
    textbook loop (the Jacobian at the iterate, the residual at each trial) all the same,
    with backtracking, bounds and stages: the same roots and iteration counts."""
    def fn(x, eps):  # backtracks from the start below; the bound x0 ≥ 0 matters
        return jnp.stack([jnp.arctan(4.0 * (x[0] - 1.0)) + eps, x[0] * x[1] - 2.0])

    def project(x):
        return jnp.stack([jnp.maximum(x[0], 0.0), x[1]])

    schedule = jnp.array([0.3, 0.0])
    for start in ([5.0, 1.0], [0.1, 3.0], [2.5, -1.0]):
        x, iterations = newton_solve(fn, jnp.array(start), schedule, 60, 1e-12, project,
                                     (2.0, 2.0))
        x_ref, iterations_ref = _textbook_newton(fn, start, np.asarray(schedule), 60, 1e-12,
                                                 project, (2.0, 2.0))
        np.testing.assert_allclose(np.asarray(x), x_ref, rtol=0, atol=1e-12)
        assert int(iterations) == iterations_ref, start
        assert np.max(np.abs(np.asarray(fn(x, 0.0)))) < 1e-12



def test_with_tangents_of_reuses_the_values_and_differentiates_the_model():
    """Undifferentiated, the given values and no evaluation of the model; differentiated (in
    forward and reverse mode, to second order, under vmap), the model's own derivatives."""
    def model(a, b):
        return (jnp.sin(a) * b,)

    given = (jnp.asarray(123.0),)  # not the model's value, to show which one comes out
    assert float(with_tangents_of(model, (0.3, 2.0), given)[0]) == 123.0
    assert "sin" not in str(jax.make_jaxpr(lambda a: with_tangents_of(model, (a, 2.0), given))(
        0.3))

    def reused(a):
        return with_tangents_of(model, (a, 2.0), jax.lax.stop_gradient(model(a, 2.0)))[0]

    check_grads(reused, (0.3,), order=2, modes=("fwd", "rev"))
    np.testing.assert_allclose(jax.vmap(jax.grad(reused))(jnp.array([0.1, 0.7])),
                               2.0 * np.cos([0.1, 0.7]), rtol=1e-14)
