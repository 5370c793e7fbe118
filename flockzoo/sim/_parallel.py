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
How many threads, on a machine others share: as many as there are cores the other processes
leave free (`free_cores`), at most numba's thread count. A parallel kernel splits its work
statically among its threads and waits for the last; with a busy process beside it on a
2-core machine, one of the two threads shares a core, so every kernel waits for a thread that
runs half the time, and the idle one spins on a core the others need. The batched step at
n = 100, B = 64 lost most of its throughput to one `while True: pass` beside it, where the
serial kernels lose nothing (the one thread keeps its core): see docs/performance.md.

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
import time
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


_torch_cpu_world = False
"""Whether this process built a torch-backend world on the CPU (`note_torch_cpu_world`): its ops
start torch's own OpenMP threads, GNU's libgomp in torch's Linux wheels."""


def note_torch_cpu_world() -> None:
    """Record that a torch-backend world runs on the CPU here, so that a forked child runs torch
    on one thread (`backend="auto"` picks torch for one world on a cold numba cache, and a
    PettingZoo env is often built in the parent of a forked vector env)."""
    global _torch_cpu_world
    _torch_cpu_world = True


def _after_fork_in_child() -> None:
    global _forked_from_gnu_openmp
    if _gnu_openmp_started():
        _forked_from_gnu_openmp = True
        # torch's CPU ops use the same libgomp: one that enters a parallel region in the
        # child deadlocks on the parent's OpenMP team (seen after a TorchRL collector ran in
        # the parent), so the child's torch runs on one thread, as DataLoader workers do
        torch.set_num_threads(1)
    elif _torch_cpu_world:
        # the parent's torch steps started torch's libgomp team: the same deadlock (seen in the
        # path projection of a child's first reset)
        torch.set_num_threads(1)


os.register_at_fork(after_in_child=_after_fork_in_child)


def parallel_allowed() -> bool:
    """Whether this process may launch numba's parallel kernels (module docstring)."""
    return not _forked_from_gnu_openmp


_pool_started = False
_cap = 0
"""numba's thread count as the process set it (numba's default or the user's
`numba.set_num_threads`): the most threads `parallel_threads` gives."""
_chosen = 0
"""The count `parallel_threads` set last (0: none yet)."""

SAMPLE_S = 0.5
"""[s] How often `free_cores` looks at the machine again (between looks it answers from the
last one: a look reads `/proc/stat`, which costs more than a small kernel)."""


class _Sample:
    """The last look at the machine: when, the allowed cores' busy CPU seconds, this
    process's CPU seconds, and the free cores it gave."""

    at = -1.0
    busy = 0.0
    own = 0.0
    free = 0.0


_sample = _Sample()


def _allowed_cores() -> set[int]:
    try:
        return os.sched_getaffinity(0)
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return set(range(os.cpu_count() or 1))


def _busy_seconds(cores: set[int]) -> float | None:
    """CPU seconds the allowed cores spent not idle since boot (`/proc/stat`; steal time
    counts as busy, since it is not ours either), or None where there is no `/proc/stat`."""
    try:
        with open("/proc/stat", "rb") as f:
            lines = f.read().split(b"\n")
    except OSError:  # pragma: no cover - not Linux
        return None
    busy = 0
    for line in lines[1:]:
        if not line.startswith(b"cpu"):
            break
        fields = line.split()
        if int(fields[0][3:]) in cores:
            values = [int(x) for x in fields[1:9]]
            busy += sum(values) - values[3] - values[4]  # all but idle and iowait
    return busy / os.sysconf("SC_CLK_TCK")


def _own_seconds() -> float:
    """CPU seconds of this process, every thread (user and system)."""
    times = os.times()
    return times.user + times.system


def free_cores() -> float:
    """Cores of this process's affinity set that other processes left free over the last
    `SAMPLE_S` seconds or so: the allowed cores minus the CPU time others used on them.

    Why measured this way: this process's own threads, spinning ones included, are not
    load to avoid, so its CPU time (`os.times`) is taken off the cores' busy time. The load
    average would count them, and lags by a minute. Until two looks are `SAMPLE_S` apart
    (the first calls of a process), and where `/proc/stat` is missing, every allowed core
    counts as free.
    """
    now = time.monotonic()
    sample = _sample
    if now - sample.at < SAMPLE_S:
        return sample.free
    cores = _allowed_cores()
    busy = _busy_seconds(cores)
    own = _own_seconds()
    free = float(len(cores))
    if busy is not None and sample.at >= 0.0:
        others = (busy - sample.busy) - (own - sample.own)
        free = min(float(len(cores)), max(0.0, len(cores) - others / (now - sample.at)))
    if busy is not None:
        sample.at, sample.busy, sample.own, sample.free = now, busy, own, free
    return free


def _set_numba_threads(count: int) -> None:
    """numba's thread count for the next parallel kernels, torch's left as it was (they share
    libgomp's setting; `parallel_threads`)."""
    global _chosen
    before = torch.get_num_threads()
    numba.set_num_threads(count)
    if torch.get_num_threads() != before:
        torch.set_num_threads(before)
    _chosen = count


def parallel_threads() -> int:
    """The threads a parallel kernel about to run may use: 1 where `parallel_allowed` says no,
    else as many as the cores other processes leave free (`free_cores`, module docstring), at
    most numba's thread count; numba is set to that count. The dispatchers of the compiled
    kernels (`lidar.py`, `_dynamics_kernels.py`, `_task_kernels.py`) call this before they
    choose a parallel build, and run the serial one when it says 1.

    The first call starts numba's thread pool without changing torch's intra-op thread count.
    Why: numba's OpenMP pool, when it starts, sets the OpenMP thread count of the calling
    thread, and torch's CPU ops on the same libgomp read that setting. A process that chose
    `torch.set_num_threads(1)` (the trainer's `--threads 1`) then ran torch on numba's thread
    count from its first parallel kernel on: a one-world training process used more than its
    one core, its second thread spinning between torch ops.
    """
    global _pool_started, _cap
    if not parallel_allowed():
        return 1
    if not _pool_started:
        before = torch.get_num_threads()
        numba.get_num_threads()  # starts the pool
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
        _pool_started = True
    current = numba.get_num_threads()
    if current != _chosen:  # numba's default, or the user set it since
        _cap = current
    count = max(1, min(_cap, int(free_cores() + 0.5)))
    if count > 1 and count != current:
        _set_numba_threads(count)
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
