# %% [markdown]
# # Which soil field moves the slip most? Sensitivities by `jax.grad`
#
# The equilibrium is differentiated implicitly, so the gradient of the slip ratio with respect
# to every `Soil` field comes in one backward pass. Scaled by each field's value (d s / d log
# field) they compare fields of different units.

# %%
import dataclasses

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
import terrajax as tj  # noqa: E402

rover = tj.Rover.el_dorado_2a()
soil = tj.Soil.toyoura(k=0.025, delta=np.radians(15.0), ca=250.0)
slope, roll = np.radians(20.0), np.radians(10.0)


def slip(s):
    return tj.solve_equilibrium(rover, s, slope, roll).slip


gradient = jax.grad(slip)(soil)
print(f"slip at 20 deg slope, 10 deg roll: {float(slip(soil)):.4f}")

# %%
rows = []
for field in dataclasses.fields(soil):
    value = np.asarray(getattr(soil, field.name), dtype=float)
    grad = np.asarray(getattr(gradient, field.name), dtype=float)
    if value.shape == () and value != 0:
        rows.append((field.name, float(grad * value)))
rows.sort(key=lambda r: -abs(r[1]))
for name, d in rows:
    print(f"{name:8s} d s / d log {name}: {d:+.4f}")

# %% [markdown]
# A check of the largest against a central finite difference:

# %%
name = rows[0][0]
h = 1e-4 * float(getattr(soil, name))
up = float(slip(dataclasses.replace(soil, **{name: getattr(soil, name) + h})))
down = float(slip(dataclasses.replace(soil, **{name: getattr(soil, name) - h})))
numeric = (up - down) / (2 * h) * float(getattr(soil, name))
print(f"{name}: implicit {rows[0][1]:+.5f}, finite difference {numeric:+.5f}")
assert abs(numeric - rows[0][1]) < 1e-3 * max(1.0, abs(numeric)), (numeric, rows[0][1])
