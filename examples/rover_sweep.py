# %% [markdown]
# # Your rover from a TOML file, swept over roll × slope
#
# `terrajax init rover FILE` writes a commented template; here the rover of
# `data/second_rover/rover.toml` (0.13 m wheels, the centre of gravity off centre) stands in
# for yours.

# %%
import os
import tempfile
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import terrajax as tj  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
rover = tj.Rover.from_toml(ROOT / "data" / "second_rover" / "rover.toml")
soil = tj.Soil.toyoura()
print(f"wheel radius {rover.wheel.radius} m, mass {rover.mass} kg, roll range "
      f"{np.degrees(rover.roll_min):.0f}–{np.degrees(rover.roll_max):.0f} deg")

# %% [markdown]
# One batched call solves every (slope, roll) condition; where a condition has no
# equilibrium its slip is NaN and its result code says why.

# %%
slopes = np.radians(np.arange(5.0, 26.0, 5.0))
rolls = np.radians(np.arange(0.0, 21.0, 2.0))
grid = tj.sweep(rover, soil, slopes, rolls, [rover.mass]).equilibrium
slip = np.asarray(grid.slip)[:, :, 0]
codes = np.asarray(grid.code)[:, :, 0]
print({tj.RESULT_CODES[int(c)]: int((codes == c).sum()) for c in np.unique(codes)})

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
image = ax.pcolormesh(np.degrees(rolls), np.degrees(slopes), slip, shading="nearest")
fig.colorbar(image, label="slip ratio s")
ax.set(xlabel="roll ψh [deg]", ylabel="slope α [deg]", title="equilibrium slip of your rover")
fig.tight_layout()
out = Path(os.environ.get("EXAMPLES_OUT", tempfile.mkdtemp())) / "rover_sweep.png"
fig.savefig(out, dpi=100)
print(f"wrote {out}")
assert np.isfinite(slip).sum() > 0.5 * slip.size
