"""Figures in the style of the paper (Fig. 10, 11, 16, 23). Each returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig11_forces", "fig16_slip", "fig10_lateral_load"]


def fig11_forces(slips, slip_angles_deg, drawbar_pull, side_force, title=""):
    """Drawbar pull and side force [N] against slip ratio, one curve per slip angle (Fig. 11).

    `drawbar_pull`, `side_force`: arrays of shape (n_slip_angles, n_slips).
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(slip_angles_deg)))
    for i, beta in enumerate(slip_angles_deg):
        axes[0].plot(slips, drawbar_pull[i], color=colors[i], label=f"β = {beta:g}°")
        axes[1].plot(slips, side_force[i], color=colors[i], label=f"β = {beta:g}°")
    axes[0].set(xlabel="slip ratio s [-]", ylabel="drawbar pull Fx [N]", title="Drawbar pull")
    axes[1].set(xlabel="slip ratio s [-]", ylabel="side force Fy [N]", title="Side force")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlim(slips[0], slips[-1])
    axes[1].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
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
    fig, axes = plt.subplots(2, n, figsize=(3.3 * n + 0.6, 6.0), squeeze=False,
                             constrained_layout=True)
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
        ax_s.set_title(_panel_label(p["slope_deg"], p["mass"]))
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
    fig, axes = plt.subplots(1, n, figsize=(3.3 * n + 0.6, 3.6), squeeze=False,
                             constrained_layout=True)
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
