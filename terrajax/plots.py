"""Figures in the style of the paper (Fig. 10, 11, 16, 23). Each returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

__all__ = ["fig11_forces", "fig16_slip", "fig10_lateral_load", "fig23_traverse",
           "traverse_summary", "optimal_roll_figure", "design_figure", "tuning_figure",
           "testbed_forces"]


def _subplots(rows, cols, figsize, **kwargs):
    """A figure and its axes, without pyplot: no GUI backend, no figure kept alive by a
    global registry, and 0.3 s less of import; `savefig` renders with Agg."""
    fig = Figure(figsize=figsize, constrained_layout=True)
    return fig, fig.subplots(rows, cols, **kwargs)


def _panel_grid(rows, cols, figsize, *, left=0.75, right=0.15, top=0.8, bottom=0.55,
                wgap=0.9, hgap=0.5, **kwargs):
    """A grid of panels with fixed margins and gaps in inches (room for tick labels, a
    y label per panel, panel titles and a suptitle): the layout costs nothing at `savefig`,
    where constrained layout measures every text (half of a panel figure's rendering)."""
    width, height = figsize
    fig = Figure(figsize=figsize)
    axes = fig.subplots(rows, cols, **kwargs)
    panel_w = (width - left - right - (cols - 1) * wgap) / cols
    panel_h = (height - top - bottom - (rows - 1) * hgap) / rows
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height, wspace=wgap / panel_w, hspace=hgap / panel_h)
    for ax in np.ravel(axes):
        # At most 6 ticks an axis: matplotlib builds and draws each tick's artists (a
        # quarter of a 16-panel figure's rendering at its default density).
        ax.locator_params(nbins=5)
    return fig, axes


def fig11_forces(slips, slip_angles_deg, drawbar_pull, side_force, title=""):
    """Drawbar pull and side force [N] against slip ratio, one curve per slip angle (Fig. 11).

    `drawbar_pull`, `side_force`: arrays of shape (n_slip_angles, n_slips).
    """
    fig, axes = _subplots(1, 2, (10, 4.2))
    colors = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.85, len(slip_angles_deg)))
    for i, beta in enumerate(slip_angles_deg):
        axes[0].plot(slips, drawbar_pull[i], color=colors[i], label=f"β = {beta:g}°")
        axes[1].plot(slips, side_force[i], color=colors[i], label=f"β = {beta:g}°")
    axes[0].set(xlabel="slip ratio s [-]", ylabel="drawbar pull Fx [N]", title="Drawbar pull")
    axes[1].set(xlabel="slip ratio s [-]", ylabel="side force Fy [N]", title="Side force")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.6)
        if slips[-1] > slips[0]:  # one slip: matplotlib picks the margins
            ax.set_xlim(slips[0], slips[-1])
    axes[1].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def testbed_forces(rows, title="", torque=False):
    """Single-wheel test-bed runs against the fitted model, in Fig. 11's style: per row (a
    load and wheel tilt) the drawbar pull, side force [N], sinkage [mm] and, with `torque`,
    the torque [N·m] against slip, one colour per slip angle; the measured runs as points
    with ±1.96 σ bars, the model at each run as a line.

    `rows`: list of dicts with `label` and `series`, a list of dicts with `slip_angle_deg`,
    `slip` (n,), `measured`, `error`, `fitted` (each (3 or 4, n): Fx [N], Fy [N], sinkage
    [mm], torque [N·m]).
    """
    n_rows, n_cols = len(rows), 4 if torque else 3
    fig, axes = _panel_grid(n_rows, n_cols, (4 * n_cols, 0.6 + 2.3 * n_rows + 0.55), top=0.75,
                            squeeze=False, sharex=True)
    angles = sorted({s["slip_angle_deg"] for r in rows for s in r["series"]})
    colors = dict(zip(angles, matplotlib.colormaps["viridis"](np.linspace(0.0, 0.85,
                                                                           len(angles))),
                      strict=True))
    names = ("drawbar pull Fx [N]", "side force Fy [N]", "sinkage [mm]", "torque T [N·m]")
    for i, row in enumerate(rows):
        for j in range(n_cols):
            ax = axes[i, j]
            bars, bar_colors = [], []
            for series in row["series"]:
                color = colors[series["slip_angle_deg"]]
                order = np.argsort(series["slip"])
                slip = np.asarray(series["slip"])[order]
                measured = np.asarray(series["measured"][j])[order]
                error = np.asarray(series["error"][j])[order]
                ax.plot(slip, np.asarray(series["fitted"][j])[order], color=color, lw=1.2,
                        label=f"β = {series['slip_angle_deg']:g}°")
                ax.plot(slip, measured, "o", ms=2.5, color=color)
                bars.append(np.stack([np.stack([slip, measured - error], axis=-1),
                                      np.stack([slip, measured + error], axis=-1)], axis=1))
                bar_colors += [color] * len(slip)
            # The panel's error bars as one collection: an `errorbar` per series would make
            # a collection, a line and a container each.
            ax.add_collection(LineCollection(np.concatenate(bars), colors=bar_colors,
                                             linewidths=0.8))
            ax.grid(alpha=0.3)
            ax.set_ylabel(names[j], fontsize=8)
            ax.tick_params(labelsize=8)
            ax.set_title(row["label"], fontsize=9)
            if i == n_rows - 1:
                ax.set_xlabel("slip ratio s [-]", fontsize=8)
    axes[0, 1].legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _panel_label(slope_deg, mass):
    return f"α = {slope_deg:g}°, {mass:g} kg"


def fig16_slip(panels, title=""):
    """Slip ratio and slip angle against roll, one column per (slope, mass) panel (Fig. 16).

    `panels`: list of dicts with keys `slope_deg`, `mass`, `roll_deg` (n,), `slip` (n,),
    `slip_angle_deg` (n,), and optionally measured `meas_roll_deg`, `meas_slip`,
    `meas_slip_err`, `meas_slip_angle_deg`, `meas_slip_angle_err`.
    """
    n = len(panels)
    fig, axes = _panel_grid(2, n, (3.3 * n + 0.6, 6.0), squeeze=False)
    for k, p in enumerate(panels):
        ax_s, ax_b = axes[0, k], axes[1, k]
        ax_s.plot(p["roll_deg"], p["slip"], "-", color="C0", label="model")
        ax_b.plot(p["roll_deg"], p["slip_angle_deg"], "-", color="C3", label="model")
        if "meas_roll_deg" in p:
            ax_s.errorbar(p["meas_roll_deg"], p["meas_slip"], yerr=p.get("meas_slip_err"),
                          fmt="o", ms=4, color="k", capsize=2, label="measured")
            ax_b.errorbar(p["meas_roll_deg"], p["meas_slip_angle_deg"],
                          yerr=p.get("meas_slip_angle_err"), fmt="o", ms=4, color="k",
                          capsize=2, label="measured")
        ax_b.axvline(p["slope_deg"], color="0.5", lw=0.8, ls="--")
        ax_s.axvline(p["slope_deg"], color="0.5", lw=0.8, ls="--")
        ax_b.axhline(0.0, color="k", lw=0.6)
        label = _panel_label(p["slope_deg"], p["mass"])
        ax_s.set_title(f"{p['label']}: {label}" if p.get("label") else label)
        ax_s.set_ylabel("slip ratio s [-]")
        ax_b.set_ylabel("slip angle β [deg]")
        ax_b.set_xlabel("roll ψh [deg]")
        for ax in (ax_s, ax_b):
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def fig10_lateral_load(panels, title=""):
    """Lateral load W_i·sin α' of the uphill and downhill wheels against roll (Fig. 10), with
    the side forces Fy of the solved equilibrium.

    `panels`: dicts with `slope_deg`, `mass`, `roll_deg`, `lateral_up`, `lateral_down`,
    `fy_up`, `fy_down` (N).
    """
    n = len(panels)
    fig, axes = _panel_grid(1, n, (3.3 * n + 0.6, 3.6), squeeze=False, top=0.75)
    for k, p in enumerate(panels):
        ax = axes[0, k]
        ax.plot(p["roll_deg"], p["lateral_up"], "-", color="C0", label="uphill W·sin α'")
        ax.plot(p["roll_deg"], p["lateral_down"], "-", color="C1", label="downhill W·sin α'")
        ax.plot(p["roll_deg"], p["fy_up"], ":", color="C0", label="uphill Fy (solved)")
        ax.plot(p["roll_deg"], p["fy_down"], ":", color="C1", label="downhill Fy (solved)")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axvline(p["slope_deg"], color="0.5", lw=0.8, ls="--")
        ax.set_title(_panel_label(p["slope_deg"], p["mass"]))
        ax.set_xlabel("roll ψh [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("lateral load per wheel [N]")
    axes[0, 0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return fig


_CONTROLLER_COLORS = {"none": "C3", "roll": "C0", "yaw": "C2", "roll+yaw": "C1"}


def fig23_traverse(runs, terrain_map, title=""):
    """One seed's traverses (Fig. 23): (a) paths in the horizontal plane over the terrain, (b)
    absolute roll against time with the slope under the rover, (c) yaw against time.

    `runs`: dict controller name → dict of NumPy arrays `time` [s], `x`, `y` [m],
    `heading_deg`, `roll_deg`, `slope_deg`, and `status` (str, final).
    `terrain_map`: dict with `x` (nX,), `y` (nY,) [m], `height` (nY, nX) [m] and
    `looseness` (nY, nX) [-].
    """
    fig = Figure(figsize=(12, 7.2), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.25, 1])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_roll = fig.add_subplot(grid[0, 1])
    ax_yaw = fig.add_subplot(grid[1, 1], sharex=ax_roll)
    xs, ys = terrain_map["x"], terrain_map["y"]
    image = ax_path.imshow(terrain_map["looseness"], origin="lower", cmap="YlOrBr", vmin=0,
                           vmax=1, extent=(xs[0], xs[-1], ys[0], ys[-1]), alpha=0.55,
                           aspect="equal")
    contours = ax_path.contour(xs, ys, terrain_map["height"], levels=12, colors="0.35",
                               linewidths=0.6)
    ax_path.clabel(contours, fontsize=6, fmt="%.1f m")
    fig.colorbar(image, ax=ax_path, shrink=0.6, label="soil looseness w (0 firm, 1 loose)")
    for name, run in runs.items():
        color = _CONTROLLER_COLORS.get(name, None)
        ax_path.plot(run["x"], run["y"], "-", color=color, lw=2,
                     label=f"{name} ({run['status']})")
        ax_path.plot(run["x"][-1], run["y"][-1], "o", color=color, ms=5)
        ax_roll.plot(run["time"], run["roll_deg"], "-", color=color, label=name)
        ax_yaw.plot(run["time"], run["heading_deg"], "-", color=color, label=name)
    first = next(iter(runs.values()))
    ax_roll.plot(first["time"], first["slope_deg"], "--", color="0.4", lw=1,
                 label=f"slope under the rover ({next(iter(runs))})")
    ax_path.axhline(0.0, color="k", lw=0.8, ls=":")
    ax_path.set(xlabel="X [m] (horizontal, desired direction)", ylabel="Y [m] (uphill)",
                title="(a) Traversal paths in the horizontal plane")
    ax_path.set_xlim(xs[0], xs[-1])
    ax_path.legend(loc="lower left", fontsize=8)
    ax_roll.set(ylabel="roll ψ [deg]", title="(b) Roll angle (IMU)")
    ax_yaw.set(xlabel="time [s]", ylabel="yaw θ [deg]", title="(c) Yaw angle")
    for ax in (ax_roll, ax_yaw):
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.6)
    ax_roll.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def traverse_summary(deviations, ratios, paper_ratios, title=""):
    """Downhill deviation per seed and controller, and its ratio to the uncontrolled run.

    `deviations`: dict name → (n_seeds,) [m]; `ratios`: dict name → (n_seeds,) [-] (for the
    controlled runs); `paper_ratios`: dict name → the paper's single-run ratio [-].
    """
    fig, axes = _subplots(1, 2, (11, 4.2))
    names = list(deviations)
    rng = np.random.default_rng(0)
    for i, name in enumerate(names):
        values = np.asarray(deviations[name])
        jitter = rng.uniform(-0.15, 0.15, len(values))
        axes[0].plot(i + jitter, values, "o", ms=3, alpha=0.6,
                     color=_CONTROLLER_COLORS.get(name))
    axes[0].boxplot([np.asarray(deviations[n]) for n in names], positions=range(len(names)),
                    widths=0.5, showfliers=False)
    axes[0].set_xticks(range(len(names)), names)
    axes[0].set(ylabel="downhill deviation at the end [m]",
                title=f"Final downhill deviation ({len(next(iter(deviations.values())))} dunes)")
    controlled = list(ratios)
    for i, name in enumerate(controlled):
        values = 100 * np.asarray(ratios[name])
        jitter = rng.uniform(-0.15, 0.15, len(values))
        axes[1].plot(i + jitter, values, "o", ms=3, alpha=0.6,
                     color=_CONTROLLER_COLORS.get(name))
        if name in paper_ratios:
            axes[1].plot([i - 0.35, i + 0.35], [100 * paper_ratios[name]] * 2, "k--", lw=1.5)
            axes[1].annotate(f"paper {100 * paper_ratios[name]:.0f} %",
                             (i + 0.37, 100 * paper_ratios[name]), fontsize=8, va="center")
    if controlled:
        axes[1].boxplot([100 * np.asarray(ratios[n]) for n in controlled],
                        positions=range(len(controlled)), widths=0.5, showfliers=False)
        axes[1].set_xticks(range(len(controlled)), controlled)
        axes[1].set_xlim(-0.6, len(controlled) - 0.1)
    axes[1].set(ylabel="deviation / uncontrolled deviation [%]",
                title="Ratio to the uncontrolled run, per dune")
    for ax in axes:
        ax.grid(alpha=0.3, axis="y")
        ax.axhline(0.0, color="k", lw=0.6)
    if title:
        fig.suptitle(title)
    return fig


def optimal_roll_figure(slopes_deg, strategies, title=""):
    """Roll, slip ratio, slip angle and rollover risk against slope for several roll
    strategies and masses.

    `strategies`: dict label → dict mass → dict of arrays over `slopes_deg`: `roll_deg`,
    `slip`, `slip_angle_deg`, `risk`.
    """
    fig, axes = _subplots(1, 4, (15, 3.9))
    styles = ["-", "--", ":", "-."]
    colors = {"optimal": "C1", "levelled ψh = α": "C0", "ψh = 0": "C3"}
    for label, by_mass in strategies.items():
        for k, (mass, v) in enumerate(by_mass.items()):
            kw = dict(color=colors.get(label), ls=styles[k % len(styles)], marker="o", ms=3,
                      label=f"{label}, {mass:g} kg")
            axes[0].plot(slopes_deg, v["roll_deg"], **kw)
            axes[1].plot(slopes_deg, v["slip"], **kw)
            axes[2].plot(slopes_deg, v["slip_angle_deg"], **kw)
            axes[3].plot(slopes_deg, v["risk"], **kw)
    axes[0].set(ylabel="roll ψh [deg]", title="Roll")
    axes[1].set(ylabel="slip ratio s [-]", title="Slip ratio")
    axes[2].set(ylabel="slip angle β [deg]", title="Slip angle")
    axes[3].set(ylabel="(Wd − Wu)/(Wd + Wu) [-]", title="Rollover risk")
    for ax in axes:
        ax.set_xlabel("slope α [deg]")
        ax.grid(alpha=0.3)
    # long enough handles that a dashed line shows its gaps beside the marker
    axes[0].legend(fontsize=7, handlelength=3.2)
    if title:
        fig.suptitle(title)
    return fig


def design_figure(params, labels, stderrs, reference, design, runs, title=""):
    """Standard errors before and after (predicted and simulated-and-fitted), and the
    conditions of both campaigns.

    `stderrs`: dict series label → dict param → standard error in display units; `labels`:
    param → axis label; `reference`, `design`: (n, 3) of (mass [kg], slope [deg], roll [deg]);
    `runs`: (n_design,) run counts.
    """
    fig, axes = _subplots(1, len(params) + 1, (4.0 * (len(params) + 1), 4.0))
    series = list(stderrs)
    colors = ["0.55", "C0", "0.3", "C1", "0.75", "C2"]
    for k, p in enumerate(params):
        ax = axes[k]
        values = [stderrs[s][p] for s in series]
        ax.bar(range(len(series)), values, color=colors[:len(series)])
        ax.set_xticks(range(len(series)), series, rotation=20, ha="right", fontsize=8)
        ax.set(title=f"standard error of {p}", ylabel=labels[p])
        ax.grid(alpha=0.3, axis="y")
    ax = axes[-1]
    ax.scatter(reference[:, 1], reference[:, 2], s=30 * reference[:, 0] / 23.8, marker="s",
               facecolors="none", edgecolors="0.4", label="reference (Table 2)")
    runs = np.asarray(runs)
    masses = np.concatenate([reference[:, 0], design[:, 0]])
    area = 40 + 8 * runs  # of each condition's disc [pt²]
    sc = ax.scatter(design[:, 1], design[:, 2], s=area, c=design[:, 0],
                    cmap="viridis", vmin=masses.min(), vmax=max(masses.max(), masses.min() + 1),
                    edgecolors="k", linewidths=0.5, label="designed", zorder=3)
    span_a = np.concatenate([reference[:, 1], design[:, 1]])
    span_p = np.concatenate([reference[:, 2], design[:, 2]])
    x_lo, x_hi = span_a.min() - 3, span_a.max() + 3
    for (m, a, p), n, disc in zip(design, runs, area, strict=True):
        # above the disc, and toward the panel's middle from a point near its left or right
        # edge, so that the label stays inside the panel
        where = (a - x_lo) / (x_hi - x_lo)
        ha = "right" if where > 0.7 else "left" if where < 0.3 else "center"
        ax.annotate(f"{int(n)} runs, {m:g} kg", (a, p), textcoords="offset points",
                    xytext=(0, 0.5 * np.sqrt(disc) + 3), ha=ha, fontsize=7)
    fig.colorbar(sc, ax=ax, label="mass [kg]")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(span_p.min() - 2.5, span_p.max() + 4)
    ax.set(xlabel="slope [deg]", ylabel="roll [deg]", title="Conditions")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
              markerscale=0.5)
    if title:
        fig.suptitle(title)
    return fig


def tuning_figure(loss_history, heldout, title=""):
    """Training loss per iteration, and the held-out final deviations per gain set.

    `loss_history`: (n,) [m²]; `heldout`: dict label → (n_dunes,) final |deviation| [m].
    """
    fig, axes = _subplots(1, 2, (10.5, 4.0))
    axes[0].plot(np.arange(1, len(loss_history) + 1), loss_history, "o-", color="C1")
    axes[0].set(xlabel="iteration", ylabel="training loss (deviation² + traction) [m²]",
                title="Training (smooth dead band)", yscale="log")
    axes[0].grid(alpha=0.3)
    labels = list(heldout)
    rng = np.random.default_rng(0)
    for i, label in enumerate(labels):
        v = np.asarray(heldout[label])
        axes[1].plot(i + rng.uniform(-0.15, 0.15, len(v)), v, "o", ms=3, alpha=0.6)
    axes[1].boxplot([np.asarray(heldout[k]) for k in labels], positions=range(len(labels)),
                    widths=0.5, showfliers=False)
    axes[1].set_xticks(range(len(labels)), labels)
    axes[1].set(ylabel="|final downhill deviation| [m]",
                title=f"Held-out dunes ({len(next(iter(heldout.values())))}, exact dead band)")
    axes[1].grid(alpha=0.3, axis="y")
    if title:
        fig.suptitle(title)
    return fig
