"""Gross outliers among replicates: a run whose measurement sits far from its condition's
other runs (a wheel speed logged in rpm as rad/s, a failed run), found before a fit so that it
cannot inflate the variance model that would hide it.

The rule (`_variance.gross_outliers`): in every condition of at least three runs, a value
further than `OUTLIER_SCALES` robust scatters from the condition's median, the robust scatter
being the channel's largest median absolute deviation over its conditions. `fit` refuses a
campaign with one (naming the log) unless told to keep it; the command line leaves such runs
out, says so, and keeps them with `--keep-outliers`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._logs import Campaign
from ._testbed import TestbedCampaign, replicate_groups
from ._variance import OUTLIER_SCALES, gross_outliers

__all__ = ["Outlier", "find_outliers", "without_outliers"]

#: The quantities each data set's rule looks at, with a unit for the message: (field, unit,
#: factor from SI).
_QUANTITIES = {"rover": (("slip", "", 1.0), ("slip_angle", " deg", 180 / math.pi)),
               "testbed": (("drawbar_pull", " N", 1.0), ("side_force", " N", 1.0),
                           ("sinkage", " mm", 1000.0), ("torque", " N m", 1.0))}


@dataclass(frozen=True)
class Outlier:
    """A run whose `quantity` (`value`, SI) lies `scatters` robust scatters from its
    condition's `median`; `data_set` "rover" or "testbed", `index` the run's position in it."""

    path: str
    data_set: str
    index: int
    quantity: str
    value: float
    median: float
    scatters: float

    def describe(self) -> str:
        """'PATH: slip 0.90 against its replicates' median 0.055 (410 robust scatters)'."""
        unit, factor = next((u, f) for q, u, f in _QUANTITIES[self.data_set]
                            if q == self.quantity)
        name = self.quantity.replace("_", " ")
        return (f"{self.path}: {name} {self.value * factor:.4g}{unit} against its replicates' "
                f"median {self.median * factor:.4g}{unit} ({self.scatters:.0f} robust "
                f"scatters; over {OUTLIER_SCALES:g} is a gross error: a unit mistake or a "
                "failed run?)")


def _rover_conditions(campaign: Campaign):
    keys = list(zip(np.round(campaign.mass, 6), np.round(campaign.slope, 8),
                    np.round(campaign.roll, 8), np.round(campaign.array("wheel_radius"), 9),
                    strict=True))
    unique = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    return np.array([unique[k] for k in keys], dtype=int)


def find_outliers(campaign: Campaign | None = None,
                  testbed: TestbedCampaign | None = None) -> tuple:
    """The gross outliers (`Outlier`, one per run and quantity) of the rover runs and the
    test-bed runs, each run compared with the replicates of its condition."""
    found = []
    for name, runs, index in (
            ("rover", campaign, None if campaign is None else _rover_conditions(campaign)),
            ("testbed", testbed, None if testbed is None else
             np.array(replicate_groups(testbed.runs), dtype=int))):
        if runs is None or not runs.runs:
            continue
        values = np.stack([runs.array(q) for q, _, _ in _QUANTITIES[name]])
        for i, j, value, median, scatters in gross_outliers(index, values):
            found.append(Outlier(path=runs.runs[i].path, data_set=name, index=i,
                                 quantity=_QUANTITIES[name][j][0], value=value, median=median,
                                 scatters=scatters))
    return tuple(found)


def without_outliers(campaign: Campaign | None, testbed: TestbedCampaign | None, outliers: tuple):
    """(campaign, testbed) without the runs of `outliers`, each listed in its data set's
    `skipped` with the reason."""
    def drop(runs, name):
        if runs is None:
            return None
        bad = {}
        for o in outliers:
            if o.data_set == name:
                bad.setdefault(o.index, o)
        kept = tuple(r for i, r in enumerate(runs.runs) if i not in bad)
        skipped = tuple(runs.skipped) + tuple(
            (o.path, f"left out as a gross outlier: {o.describe()}") for o in bad.values())
        return type(runs)(runs=kept, skipped=skipped)

    return drop(campaign, "rover"), drop(testbed, "testbed")
