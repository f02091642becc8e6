"""Work shared between the processes of `jax.distributed`: each process solves its own
chunks on its own devices, and the results are exchanged once at the end.

Sweeps and traverses are many independent problems. Under `jax.distributed.initialize`
(several processes, one or more hosts), process p of P takes the items p, p + P, p + 2P, …
of a list of equal-sized chunks, runs them with exactly the programs a single process runs,
and `process_allgather` gives every process the whole list in order. The results are the
single-process run's to the last digit, because every chunk is the same computation on the
same shapes. In a single process nothing changes.
"""

from __future__ import annotations

import contextlib
import os
import sys

import jax
import numpy as np

from ._errors import InputError

__all__ = ["distributed_initialize", "my_items", "gather_items", "is_main_process", "own_devices"]


def distributed_initialize(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> None:
    """Join a multi-process run (`jax.distributed.initialize`), before any computation.

    Without arguments, the run is detected from the launcher's environment (SLURM,
    Open MPI, …); otherwise all three are given: the coordinator's "host:port" (process 0's
    host), the number of processes and this one's index. CPU processes exchange results
    through gloo collectives.
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes, process_id)


def is_main_process() -> bool:
    """True in process 0 (or a single process): the one that prints and writes."""
    return jax.process_index() == 0


def own_devices(devices=None) -> list:
    """`devices`, by default this process's (`jax.local_devices()`); each must be this
    process's own: under `jax.distributed` each process computes its share on its own."""
    devices = list(jax.local_devices() if devices is None else devices)
    if any(d.process_index != jax.process_index() for d in devices):
        raise InputError("devices must be this process's own (jax.local_devices()); under "
                         "jax.distributed each process takes its share of the work.")
    return devices


def my_items(count: int) -> list[int]:
    """The indices, of `count` items, that this process computes: p, p + P, … (item 0 once
    more, as a shape for the exchange, where a process has none)."""
    mine = list(range(jax.process_index(), count, jax.process_count()))
    return mine or [0]


def gather_items(count: int, results: list):
    """Every process's results, in item order: `results[j]` is item `my_items(count)[j]`,
    a pytree of arrays with a leading axis that may be shorter for the last item (padded
    for the exchange, trimmed after). Returns a list of `count` pytrees (of NumPy arrays when
    they were exchanged)."""
    from jax.experimental import multihost_utils

    processes = jax.process_count()
    if processes == 1:
        return list(results)  # as they are: nothing to exchange
    results = [jax.device_get(r) for r in results]
    slots = -(-count // processes)
    sizes = [jax.tree_util.tree_leaves(r)[0].shape[0] for r in results]
    with _without_stdout():  # gloo announces its connection there, amid the results
        longest = int(np.max(multihost_utils.process_allgather(np.array(max(sizes)))))
    padded = [jax.tree_util.tree_map(lambda a: _pad_rows(np.asarray(a), longest), r)
              for r in results]
    padded += [padded[0]] * (slots - len(padded))
    stacked = jax.tree_util.tree_map(lambda *a: np.stack(a), *padded)
    payload = (stacked, np.array(sizes + [0] * (slots - len(sizes))))
    everyone, every_size = multihost_utils.process_allgather(payload)
    ordered = []
    for item in range(count):
        p, j = item % processes, item // processes
        ordered.append(jax.tree_util.tree_map(lambda a, p=p, j=j: a[p, j, :every_size[p, j]],
                                              everyone))
    return ordered


@contextlib.contextmanager
def _without_stdout():
    """File descriptor 1 sent to the null device for the duration (C++ code's lines)."""
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _pad_rows(array, rows):
    """`array` with its leading axis repeated at the end up to `rows`."""
    if array.shape[0] == rows:
        return array
    return np.concatenate([array, np.repeat(array[-1:], rows - array.shape[0], axis=0)])
