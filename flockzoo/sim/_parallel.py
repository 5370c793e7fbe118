"""When the multi-threaded numba kernels may run: never in a child forked from a process whose
numba threads are GNU OpenMP ones.

numba picks its threading layer once per process: TBB when the `tbb` package is installed,
otherwise OpenMP, which on Linux is GNU's libgomp. libgomp does not survive `fork`: a forked
child that enters a parallel region is killed (`Terminating: fork() called from a process
already using GNU OpenMP, this is unsafe.`), and a `multiprocessing` pool of such children
waits forever for results that never come. A parent that stepped a large env (n = 100) has
started those threads, so every fork-based worker (`multiprocessing`'s default start method
on Linux before Python 3.14, SuperSuit's vector envs, Gymnasium's `AsyncVectorEnv`) would die.

So a fork handler marks such children, and the kernels' dispatchers (`lidar.py`,
`_dynamics_kernels.py`) then run their serial builds there: the same numbers, on one core.
The handler also sets torch to one thread in those children: torch's CPU ops share that
libgomp and can deadlock on the parent's threads too.
The parent keeps its OpenMP threads. Why not switch numba to its fork-safe `workqueue`
layer instead: the threading layer is a process-wide setting that belongs to the application
(a library that changes it changes every other numba user in the process), and `workqueue`
aborts the process when two Python threads launch parallel kernels at once, which the OpenMP
and TBB layers allow. An application that wants parallel kernels inside fork children can set
`NUMBA_THREADING_LAYER=workqueue` (or install `tbb`) itself; with those layers this guard
never triggers.
"""

from __future__ import annotations

import os
import types
from collections.abc import Callable
from typing import Any

import numba
import torch

_forked_from_gnu_openmp = False


def _gnu_openmp_started() -> bool:
    """True when this process has started numba's threads and they are GNU OpenMP ones."""
    try:
        layer = numba.threading_layer()
    except ValueError:  # not started yet: a child may start its own pool
        return False
    if layer != "omp":
        return False
    try:
        # a compiled extension of OpenMP builds only: numba's typed sources do not list it
        from numba.np.ufunc import omppool  # type: ignore[attr-defined]
    except ImportError:  # pragma: no cover - numba built without OpenMP cannot report omp
        return True
    return getattr(omppool, "openmp_vendor", "GNU") == "GNU"


def _after_fork_in_child() -> None:
    global _forked_from_gnu_openmp
    if _gnu_openmp_started():
        _forked_from_gnu_openmp = True
        # torch's CPU ops use the same libgomp: one that enters a parallel region in the
        # child deadlocks on the parent's OpenMP team (seen after a TorchRL collector ran in
        # the parent), so the child's torch runs on one thread, as DataLoader workers do
        torch.set_num_threads(1)


os.register_at_fork(after_in_child=_after_fork_in_child)


def parallel_allowed() -> bool:
    """Whether this process may launch numba's parallel kernels (module docstring)."""
    return not _forked_from_gnu_openmp


_pool_started = False


def parallel_threads() -> int:
    """The threads a parallel kernel about to run may use: 1 where `parallel_allowed` says no,
    else numba's thread count, starting numba's thread pool first if it is not running yet
    without changing torch's intra-op thread count.

    Why: numba's OpenMP pool, when it starts, sets the OpenMP thread count of the calling
    thread, and torch's CPU ops on the same libgomp read that setting. A process that chose
    `torch.set_num_threads(1)` (the trainer's `--threads 1`) then ran torch on numba's thread
    count from its first parallel kernel on: measured, a one-world training process used 1.5
    cores, its second thread spinning between torch ops. The dispatchers of the compiled
    kernels (`lidar.py`, `_dynamics_kernels.py`, `_task_kernels.py`) call this before they
    choose a parallel build.
    """
    global _pool_started
    if not parallel_allowed():
        return 1
    if _pool_started:
        return numba.get_num_threads()
    before = torch.get_num_threads()
    count = numba.get_num_threads()  # starts the pool
    if torch.get_num_threads() != before:
        torch.set_num_threads(before)
    _pool_started = True
    return count


def named_copy(func: Callable[..., Any], name: str) -> types.FunctionType:
    """The same function under another name: numba's on-disk cache is keyed by the qualified
    name, not by the compile flags, so the serial and the parallel build need distinct names."""
    if not isinstance(func, types.FunctionType):
        raise TypeError(f"named_copy copies a plain Python function, got {func!r}")
    clone = types.FunctionType(
        func.__code__, func.__globals__, name, func.__defaults__, func.__closure__
    )
    clone.__qualname__ = name
    return clone
