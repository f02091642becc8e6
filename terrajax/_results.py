"""Result codes: one enumeration per solver (equilibrium, rollout, fit), each code with its
name and a sentence that says what it means.

Codes are small integers so that they live in arrays under `jit` and `vmap`; `names` is the
code → name table (`tj.RESULT_CODES`, `tj.STATUS_CODES`), `message` the sentence for a report.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._typing import ArrayLike

__all__ = ["Outcome", "Outcomes", "EQUILIBRIUM_RESULTS", "ROLLOUT_STATUS", "FIT_RESULTS"]


class Outcome(NamedTuple):
    """One result code: its integer, its name and what it means."""

    code: int
    name: str
    message: str


class Outcomes:
    """An enumeration of result codes, numbered from 0 in the order given.

    `code(name)` → int, `name(code)` → str, `message(code)` → str, `names` the code → name
    dict, `names_of(codes)` the names of an integer array (a NumPy object array of its shape).
    """

    def __init__(self, what: str, entries: list[tuple[str, str]]):
        self.what = what
        self.outcomes = tuple(Outcome(i, name, message)
                              for i, (name, message) in enumerate(entries))
        self.names = {o.code: o.name for o in self.outcomes}
        self._codes = {o.name: o.code for o in self.outcomes}

    def code(self, name: str) -> int:
        """The integer of the result called `name`."""
        return self._codes[name]

    def name(self, code: int) -> str:
        """The name of result `code`."""
        return self.outcomes[int(code)].name

    def message(self, code: int) -> str:
        """What result `code` means, as a sentence."""
        return self.outcomes[int(code)].message

    def names_of(self, codes: ArrayLike) -> np.ndarray:
        """The names of an array of codes (NumPy object array of the same shape)."""
        return np.vectorize(self.names.get, otypes=[object])(np.asarray(codes))

    def __iter__(self):
        return iter(self.outcomes)

    def __repr__(self):
        return f"Outcomes({self.what!r}, {', '.join(self._codes)})"


#: `solve_equilibrium`'s codes (`Equilibrium.code`).
EQUILIBRIUM_RESULTS = Outcomes("equilibrium", [
    ("converged", "the equilibrium was found."),
    ("no_equilibrium", "there is no equilibrium: the slip runs to 1, a sinkage reaches its "
                       "limit, the slip angle runs away, or Newton stalls at a nonzero minimum "
                       "of the residual."),
    ("tipped", "the uphill wheels carry no load (Ld·cos α ≤ Lh·sin α): the rover tips over."),
    ("max_steps", "Newton did not converge within its steps."),
    ("nonfinite", "a non-finite value appeared."),
    ("wall_invalid", "converged, but a passive sidewall wedge lies outside its validity "
                     "domain."),
    ("out_of_domain", "the soil's fields lie outside the model's domain (a traced soil, which "
                      "construction could not check)."),
])

#: A rollout's statuses (`Trajectory.status`); once not `driving`, a status stays.
ROLLOUT_STATUS = Outcomes("rollout", [
    ("driving", "the rover is still on its way."),
    ("arrived", "the rover reached the goal line."),
    ("stuck", "the equilibrium was lost along the slope for too little drawbar pull: the "
              "rover stalled."),
    ("tipped", "the uphill wheels lost their load: the rover tipped over."),
    ("off_map", "the rover left the terrain's map."),
    ("solver_failed", "the equilibrium solve failed for another reason (see its code)."),
    ("slid", "the equilibrium was lost across the slope, or the wheels could not brake on "
             "a downhill grade: the rover slid."),
])

#: `fit`'s codes (`FitResult.code`).
FIT_RESULTS = Outcomes("fit", [
    ("converged", "the descent converged."),
    ("max_steps", "the descent stopped at its iteration limit without converging."),
    ("model_failed", "the model could not be evaluated at the estimate (a failed "
                     "equilibrium or non-finite residuals)."),
])
