"""Batched slope × roll × mass sweeps of the equilibrium, sharded over devices.

The grid is flattened, padded to a whole number of fixed-size chunks (one compilation for any
grid), and each chunk is one jitted, vmapped solve. With several devices (GPUs, or CPU devices
from `XLA_FLAGS=--xla_force_host_platform_device_count=N`) each chunk is laid out with a
`jax.sharding.NamedSharding` over a one-axis mesh, so XLA splits the batch across devices; the
same code runs on one CPU.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._distributed import gather_items, my_items, own_devices
from ._equilibrium import Equilibrium, solve_many_primal
from ._errors import InputError
from ._export import exported, jitted
from ._params import Rover, Soil
from ._quadrature import Quadrature
from ._typing import ArrayLike, Callback
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["Sweep", "sweep", "solve_conditions", "roll_grid", "sweep_panels", "lateral_loads",
           "PAYLOAD_KG"]

#: The payload [kg] of the default loaded configuration (Table 2: 23.8 kg, loaded 33.8 kg).
PAYLOAD_KG = 10.0


def roll_grid(rover: Rover, step_deg: float = 1.0) -> list:
    """The rover's reachable roll range [`roll_min`, `roll_max`] in steps of `step_deg`
    [deg], both ends included where the step divides the range: a list of rolls [deg]."""
    if not step_deg > 0:
        raise InputError(f"step_deg must be positive, got {step_deg!r}.")
    low = round(float(np.degrees(float(rover.roll_min))), 9)
    high = round(float(np.degrees(float(rover.roll_max))), 9)
    count = int(np.floor((high - low) / step_deg + 1e-9)) + 1
    return [low + i * step_deg for i in range(count)]


def sweep_panels(rover: Rover, slopes_deg: Sequence[float] = (10.0, 15.0, 20.0),
                 payload_kg: float = PAYLOAD_KG):
    """Table 2's pattern for `rover`: its own mass on each of `slopes_deg` and, loaded with
    `payload_kg`, on the steepest: [(mass [kg], slope [deg]), ...] (El-Dorado-II-A: Table 2's
    23.8 kg on 10, 15, 20° and 33.8 kg on 20°)."""
    mass = round(float(rover.mass), 6)
    slopes = [float(a) for a in slopes_deg]
    return [(mass, a) for a in slopes] + [(round(mass + payload_kg, 6), max(slopes))]


class Sweep(eqx.Module):
    """A sweep's results on the grid (n_slopes, n_rolls, n_masses).

    - `slopes`, `rolls` [rad], `masses` [kg]: the grid's coordinates, shapes (n_slopes,),
      (n_rolls,), (n_masses,).
    - `equilibrium`: an `Equilibrium` whose fields have leading shape
      (n_slopes, n_rolls, n_masses); NaN where not converged, with the result `code`.
    """

    slopes: jax.Array
    rolls: jax.Array
    masses: jax.Array
    equilibrium: Equilibrium


#: XLA:CPU options of a chunk's program: its chunked Newton passes run 15-25 % faster and
#: compile in three quarters of the time with the loop emitters than with the fusion
#: emitters, and a few % faster again with 512-bit vectors where the processor has them
#: (benchmarks/README.md, "The sweep's code generator and stage hand-over"). Given on the
#: CPU only.
CHUNK_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False,
                          "xla_cpu_prefer_vector_width": 512}


def _solve_chunk(rover, soil, slope, roll, mass, quadrature, max_steps, tol, devices=1):
    """One chunk's equilibria; on one device through the program kept across processes
    (`exported`), on several through `eqx.filter_jit` (its sharding is the inputs')."""
    args = (rover, soil, slope, roll, mass, quadrature, max_steps, tol)
    if devices == 1:
        return exported("sweep_chunk", _solve_chunk_traced, args, Equilibrium,
                        _chunk_options())
    return _solve_chunk_jit(*args)


def _chunk_options():
    return CHUNK_COMPILER_OPTIONS if jax.default_backend() == "cpu" else None


def _solve_chunk_traced(rover, soil, slope, roll, mass, quadrature, max_steps, tol):
    def make(shared, b):
        rv, so = shared
        a, p, m = b
        return eqx.tree_at(lambda r: r.mass, rv, m), so, a, p, 0.0

    n = slope.shape[0]
    return solve_many_primal(make, (rover, soil), (slope, roll, mass),
                             jnp.zeros((n, 4), slope.dtype), jnp.zeros(n, bool), quadrature,
                             max_steps, tol)


def _solve_chunk_jit(*args):
    return jitted(_solve_chunk_traced, _chunk_options())(*args)


def solve_conditions(rover: Rover, soil: Soil, slope: ArrayLike, roll: ArrayLike, mass: ArrayLike,
                     *, quadrature: Quadrature = DEFAULT_QUADRATURE, max_steps: int = 40,
                     tol: float | None = None, chunk_size: int = 4096,
                     devices: Sequence[jax.Device] | None = None,
                     progress: Callback = None) -> Equilibrium:
    """Equilibria of flat arrays of conditions (slope [rad], roll [rad], mass [kg]), shape (N,).

    Chunks of `chunk_size` conditions (padded; one compilation) are sharded over `devices`
    (default: all of this process's devices, `jax.local_devices()`). Under
    `jax.distributed` (see `terrajax.distributed_initialize`) each process solves its share
    of the chunks and every process returns the whole result, equal to a single process's.
    `progress(done, total)` is called after each chunk: conditions in a single process,
    this process's chunks in several.
    """
    slope, roll, mass = (np.asarray(v, dtype=float).reshape(-1) for v in (slope, roll, mass))
    if not (slope.shape == roll.shape == mass.shape):
        raise InputError("slope, roll and mass must have the same number of conditions.")
    if np.any(mass <= 0) or not np.all(np.isfinite(mass)):
        raise InputError("every mass must be a positive number of kilograms.")
    for name, value in (("slope", slope), ("roll", roll)):
        if not np.all(np.isfinite(value)) or np.any(np.abs(value) >= np.pi / 2):
            raise InputError(f"every {name} must be finite and within (-90, 90) degrees.")
    n = slope.size
    if n == 0:
        raise InputError("the sweep has no conditions.")
    dtype = jnp.result_type(float)
    if tol is None:
        tol = 1e-10 if dtype == jnp.float64 else 1e-5
    devices = own_devices(devices)
    chunk = min(chunk_size, n)
    chunk = -(-chunk // len(devices)) * len(devices)  # a multiple of the device count
    n_chunks = -(-n // chunk)
    padded = n_chunks * chunk

    def pad(v, fill):
        return np.concatenate([v, np.full(padded - n, fill)])

    # Padding repeats a benign condition (level ground) so that no padded element stalls.
    slope_p, roll_p, mass_p = pad(slope, 0.0), pad(roll, 0.0), pad(mass, float(mass[0]))
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    mine = my_items(n_chunks)  # all of them in a single process
    parts = []
    for done, i in enumerate(mine, start=1):
        sl = slice(i * chunk, (i + 1) * chunk)
        args = [jax.device_put(jnp.asarray(v[sl], dtype), sharding)
                for v in (slope_p, roll_p, mass_p)]
        parts.append(jax.device_get(_solve_chunk(rover, soil, *args, quadrature, max_steps, tol,
                                                 len(devices))))
        if progress is not None:
            progress(min(done * chunk, n) if len(mine) == n_chunks else done, len(mine))
    parts = gather_items(n_chunks, parts)
    joined = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n], *parts)
    return joined


def sweep(rover: Rover, soil: Soil, slopes: ArrayLike, rolls: ArrayLike,
          masses: ArrayLike | None = None, *, quadrature: Quadrature = DEFAULT_QUADRATURE,
          max_steps: int = 40, tol: float | None = None, chunk_size: int = 4096,
          devices: Sequence[jax.Device] | None = None, progress: Callback = None) -> Sweep:
    """The equilibrium on the full grid slopes × rolls × masses (Fig. 16's simulation).

    Args:
        rover, soil: parameters (scalar leaves); `masses` default to `rover.mass`.
        slopes: slope angles α [rad], shape (n_slopes,).
        rolls: roll angles ψh [rad], shape (n_rolls,).
        masses: rover masses [kg], shape (n_masses,).
        chunk_size, devices, progress: see `solve_conditions`.

    Returns:
        A `Sweep` with arrays of shape (n_slopes, n_rolls, n_masses) and result codes.
    """
    if not isinstance(rover, Rover):
        raise InputError(f"rover must be a terrajax.Rover, got {type(rover).__name__}.")
    slopes = np.atleast_1d(np.asarray(slopes, dtype=float))
    rolls = np.atleast_1d(np.asarray(rolls, dtype=float))
    masses = np.atleast_1d(np.asarray(rover.mass if masses is None else masses, dtype=float))
    for name, v in (("slopes", slopes), ("rolls", rolls), ("masses", masses)):
        if v.ndim != 1:
            raise InputError(f"{name} must be a one-dimensional list of values.")
    a, p, m = np.meshgrid(slopes, rolls, masses, indexing="ij")
    flat = solve_conditions(rover, soil, a.ravel(), p.ravel(), m.ravel(), quadrature=quadrature,
                            max_steps=max_steps, tol=tol, chunk_size=chunk_size,
                            devices=devices, progress=progress)
    grid = jax.tree_util.tree_map(lambda v: v.reshape(a.shape + v.shape[1:]), flat)
    return Sweep(slopes=slopes, rolls=rolls, masses=masses, equilibrium=grid)


def lateral_loads(equilibrium: Equilibrium, slope: ArrayLike, roll: ArrayLike):
    """(uphill, downhill) lateral load per wheel [N] (Fig. 10): each wheel's gravity load
    (`Equilibrium.load_uphill`, `load_downhill`, Eq. 3–4) times sin(α − ψh), the part along
    the axle of a body rolled by ψh on a slope α [rad]; shapes as the equilibrium's."""
    tilt = np.sin(np.asarray(slope, dtype=float) - np.asarray(roll, dtype=float))
    return (np.asarray(equilibrium.load_uphill) * tilt,
            np.asarray(equilibrium.load_downhill) * tilt)
