"""Figures in the style of the paper (Fig. 10, 11, 16, 23). Each returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig11_forces"]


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
