"""Write the shipped campaigns as tables of steady-state results, one row per condition.

    python experiments/make_tables.py [--out data/tables]

Reads `data/testbed` and `data/sandbox` with terrajax's own readers, groups each campaign's
replicates (`replicate_groups` for the test bed; equal mass, slope and roll for the rover),
and writes, per condition, the mean of every quantity with the standard deviation of its
replicates (`_sd`) and their count `n`: the form in which labs publish processed results.
The values are the synthetic campaigns' (see `data/README.md` for their generators and true
soils); fitting a table should land within the standard errors of fitting the logs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import terrajax as tj
from terrajax._tables import TABLE_SIGNATURE
from terrajax._testbed import replicate_groups

ROOT = Path(__file__).resolve().parents[1]


def _groups(labels):
    order = list(dict.fromkeys(labels))
    return [[i for i, g in enumerate(labels) if g == label] for label in order]


def _fmt(v):
    return "" if not math.isfinite(v) else f"{v:.10g}"


def testbed_table(folder):
    campaign = tj.read_testbed(folder)
    runs = campaign.runs
    radius = {r.wheel_radius for r in runs}
    width = {r.wheel_width for r in runs}
    if len(radius) != 1 or len(width) != 1:
        raise SystemExit("one wheel per table: the campaign has several")
    lines = [TABLE_SIGNATURE, "# kind: testbed",
             f"# source: {folder} (synthetic test-bed logs), one row per condition, written "
             "by experiments/make_tables.py",
             f"# soil: {runs[0].metadata.get('soil', 'toyoura')}",
             f"# wheel_radius_m: {radius.pop():g}", f"# wheel_width_m: {width.pop():g}"]
    fields = [("slip", 1.0), ("load_N", 1.0), ("drawbar_pull_N", 1.0), ("side_force_N", 1.0),
              ("sinkage_mm", 1000.0), ("torque_Nm", 1.0)]
    attr = {"slip": "slip", "load_N": "load", "drawbar_pull_N": "drawbar_pull",
            "side_force_N": "side_force", "sinkage_mm": "sinkage", "torque_Nm": "torque"}
    header = ["condition", "slip_angle_deg", "contact_angle_deg", "slope_deg", "n"]
    for name, _ in fields:
        header += [name, f"{name}_sd"]
    lines.append(",".join(header))
    for k, members in enumerate(_groups(replicate_groups(runs))):
        here = [runs[i] for i in members]
        row = [f"c{k + 1:03d}", _fmt(math.degrees(here[0].slip_angle)),
               _fmt(math.degrees(here[0].contact_angle)), _fmt(math.degrees(here[0].slope)),
               str(len(here))]
        for name, factor in fields:
            values = np.array([getattr(r, attr[name]) for r in here]) * factor
            row += [_fmt(float(np.mean(values))),
                    _fmt(float(np.std(values, ddof=1)) if len(values) > 1 else math.nan)]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n", len(runs)


def rover_table(folder):
    campaign = tj.read_campaign(folder)
    runs = campaign.runs
    keys = [(round(r.mass, 6), round(r.slope, 8), round(r.roll, 8)) for r in runs]
    lines = [TABLE_SIGNATURE, "# kind: rover",
             f"# source: {folder} (synthetic sandbox logs), one row per condition, written by "
             "experiments/make_tables.py",
             f"# rover: {runs[0].metadata.get('rover', 'el_dorado_2a')}",
             "# soil: toyoura",
             "mass_kg,slope_deg,roll_deg,n,slip,slip_sd,slip_angle_deg,slip_angle_deg_sd"]
    for members in _groups(keys):
        here = [runs[i] for i in members]
        slip = np.array([r.slip for r in here])
        angle = np.degrees([r.slip_angle for r in here])
        lines.append(",".join([_fmt(here[0].mass), _fmt(math.degrees(here[0].slope)),
                               _fmt(math.degrees(here[0].roll)), str(len(here)),
                               _fmt(slip.mean()), _fmt(slip.std(ddof=1)),
                               _fmt(angle.mean()), _fmt(angle.std(ddof=1))]))
    return "\n".join(lines) + "\n", len(runs)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "data" / "tables"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, (text, count) in (("testbed_conditions.csv", testbed_table("data/testbed")),
                                ("sandbox_conditions.csv", rover_table("data/sandbox"))):
        (out / name).write_text(text)
        rows = sum(1 for line in text.splitlines() if not line.startswith("#")) - 1
        print(f"wrote {out / name}: {rows} rows from {count} runs")


if __name__ == "__main__":
    main()
