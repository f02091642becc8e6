# %% [markdown]
# # A closed-loop traverse, and its tuning
#
# El-Dorado-II-B crosses procedural dunes under the paper's roll and yaw controllers (Table 5),
# then Adam tunes the gains through batched closed-loop rollouts. Kept short here (one
# training dune, 30 s of travel, 2 iterations); `terrajax optimize gains` runs the full study.

# %%
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import terrajax as tj  # noqa: E402

rover, start = tj.Rover.el_dorado_2b(), tj.Pose(0.0, 0.0, 0.0)
table5 = tj.combine(tj.roll_controller(rover=rover), tj.yaw_controller(rover=rover))
trajectory = tj.rollout(rover, tj.dune(0), table5, start, steps=30, dt=1.0)
print(f"after 30 s: x = {float(trajectory.x[-1]):.2f} m, downhill deviation "
      f"{-float(trajectory.y[-1]):.3f} m, status "
      f"{tj.STATUS_CODES[int(trajectory.status[-1])]}")

# %%
roll = tj.roll_controller(rover=rover)  # Table 5: Cr = 4.4 mm/deg, ψε = 2.5°, ψd = 0
initial = dict(psi_d=0.0, c_r=float(roll.c_r), psi_eps=float(roll.psi_eps), k_p=0.1, k_i=0.0,
               k_d=0.0)
result = tj.tune_gains(rover, tj.dunes(jnp.arange(1000, 1001)), initial, steps=30, dt=1.0,
                       iterations=2)
print("loss per iteration [m²]:", [f"{v:.3g}" for v in result.loss_history])
print("tuned gains:", {k: round(float(v), 4) for k, v in result.gains.items()})
assert len(result.loss_history) >= 2 and np.all(np.isfinite(result.loss_history))
