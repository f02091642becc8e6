# %% [markdown]
# # Fit your own single-wheel test-bed logs
#
# A test bed runs one wheel in a soil bin at a set slip ratio, slip angle and load, and logs
# the forces, the sinkage and the torque. Here the "own logs" are a third of the bundled
# synthetic campaign (`data/testbed`: true k = 0.025 m, φ = 38°), copied to a folder of their
# own; put yours there instead (format: `data/README.md`).

# %%
import math
import shutil
import sys
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import terrajax as tj  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
logs = Path(tempfile.mkdtemp()) / "my_testbed"
logs.mkdir()
for path in sorted((ROOT / "data" / "testbed").glob("*_w40_g00_*.csv")):  # 40 N, wheel upright
    shutil.copy(path, logs)
print(f"{len(list(logs.glob('*.csv')))} logs in {logs}")

# %% [markdown]
# Read them: each run's steady-state drawbar pull, side force, sinkage and torque with their
# standard errors, and the conditions (slip, slip angle, load) from the file.

# %%
bed = tj.read_testbed(logs)
print(f"{len(bed.runs)} runs; slips {sorted({round(r.slip, 2) for r in bed.runs})}")

# %% [markdown]
# Fit k and φ, starting away from the truth; the other fields stay at the start soil's. The
# profile intervals are skipped for speed (`profile=False`: Wald intervals).

# %%
start = tj.Soil.toyoura(k=0.03, phi=math.radians(35.0), delta=math.radians(15.0), ca=250.0)
result = tj.fit(None, start, ("k", "phi"), testbed=bed, profile=False)
print(result.summary())

# %%
k_lo, k_hi = result.interval95["k"]
assert result.code == "converged" and k_lo < 0.025 < k_hi, result.interval95
sys.stdout.flush()
