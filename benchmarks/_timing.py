"""Shared timing helpers for the environment benchmarks.

What is measured: the wall-clock time of ``n_steps`` consecutive calls of a step function,
divided by ``n_steps``, once per repeat, after ``warmup`` untimed calls. The reported figure is
the median over repeats, so one repeat disturbed by another process on the machine does not
move it. Everything a step function does is counted: anything to be excluded (action sampling,
environment construction, the first reset) must happen before timing starts.

A *robot-step* is one robot advanced by one step in one world, so
``robot_steps_per_s = steps_per_s * num_envs * n_agents``: it is the figure that compares a
batched simulator with a single-world one fairly.

On a shared machine the load changes from one minute to the next, so ``measure_interleaved``
runs the repeats of several cases round-robin: every case then sees the same mix of quiet and
busy moments, and the ratio of two cases is steadier than either number alone.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import torch


def time_steps(
    step_fn: Callable[[], object], n_steps: int, repeats: int, warmup: int
) -> list[float]:
    """Seconds per step of ``step_fn``, one figure per repeat.

    ``step_fn`` is called ``warmup`` times untimed, then ``repeats`` times ``n_steps`` times with
    a ``time.perf_counter`` reading around each block of ``n_steps`` calls (not around each
    call, so the clock's own cost is negligible).
    """
    if n_steps < 1 or repeats < 1 or warmup < 0:
        raise ValueError(
            f"need n_steps >= 1, repeats >= 1, warmup >= 0; got {n_steps=}, {repeats=}, {warmup=}"
        )
    for _ in range(warmup):
        step_fn()
    per_step: list[float] = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n_steps):
            step_fn()
        per_step.append((time.perf_counter() - start) / n_steps)
    return per_step


def median(values: Sequence[float]) -> float:
    """Median of ``values`` (the figure every benchmark reports)."""
    return statistics.median(values)


def calibrate(
    step_fn: Callable[[], object], target_s: float, min_steps: int = 2, max_steps: int = 100_000
) -> int:
    """Steps per repeat so that one repeat lasts about ``target_s`` seconds.

    Times single calls of ``step_fn`` until ``target_s / 5`` has passed (three calls at
    least) and sizes the repeat on the median call, so one call slowed down by another process
    does not shrink every repeat of the case. Call it after the warm-up: a first call that
    compiles would inflate the estimate. Returns a count in ``[min_steps, max_steps]``.
    """
    calls: list[float] = []
    while len(calls) < 3 or sum(calls) < target_s / 5:
        start = time.perf_counter()
        step_fn()
        calls.append(time.perf_counter() - start)
        if len(calls) >= max_steps:
            break
    return max(min_steps, min(max_steps, math.ceil(target_s / max(median(calls), 1e-9))))


@dataclass(frozen=True)
class Result:
    """One benchmark case: throughput of one simulator at one (n_agents, num_envs)."""

    name: str
    """Simulator and API, e.g. ``"MPE2 simple_spread (PZ)"``."""
    n_agents: int
    """Robots per world (n, or N for MPE)."""
    num_envs: int
    """Worlds stepped together (B); 1 for a single-world API."""
    steps_per_s: float
    """Environment steps per second (median over repeats)."""
    robot_steps_per_s: float
    """``steps_per_s * num_envs * n_agents``."""
    seconds_per_step: tuple[float, ...] = field(default=(), compare=False)
    """The per-repeat figures the median came from, to judge the noise."""
    n_steps: int = 0
    """Steps per repeat."""
    resets: int = 0
    """Episode resets done inside the timed steps (warm-up included)."""

    @property
    def key(self) -> str:
        """Unique label of the case, used to name baselines."""
        return case_key(self.name, self.n_agents, self.num_envs)

    @property
    def best_robot_steps_per_s(self) -> float:
        """Robot-steps/s of the fastest repeat: the least disturbed one on a busy machine."""
        if not self.seconds_per_step:
            return self.robot_steps_per_s
        return self.num_envs * self.n_agents / min(self.seconds_per_step)

    @property
    def spread(self) -> float:
        """(max - min) / median of the per-repeat times; 0 when unknown."""
        s = self.seconds_per_step
        if len(s) < 2:
            return 0.0
        return (max(s) - min(s)) / median(s)


def case_key(name: str, n_agents: int, num_envs: int) -> str:
    """The label ``Result.key`` gives a case."""
    return f"{name} n={n_agents} B={num_envs}"


def make_result(
    name: str,
    n_agents: int,
    num_envs: int,
    per_step_s: Sequence[float],
    n_steps: int = 0,
    resets: int = 0,
) -> Result:
    """Build a ``Result`` from the per-repeat seconds per step of ``time_steps``."""
    steps_per_s = 1.0 / median(per_step_s)
    return Result(
        name=name,
        n_agents=n_agents,
        num_envs=num_envs,
        steps_per_s=steps_per_s,
        robot_steps_per_s=steps_per_s * num_envs * n_agents,
        seconds_per_step=tuple(per_step_s),
        n_steps=n_steps,
        resets=resets,
    )


class Stepper(Protocol):
    """A built and reset environment with its actions drawn, ready to be timed."""

    name: str
    n_agents: int
    num_envs: int
    resets: int
    """Resets its ``step`` has done so far."""

    def step(self) -> None:
        """Advance every world by one step with the next pre-drawn action."""
        ...

    def close(self) -> None: ...


def measure(stepper: Stepper, n_steps: int, repeats: int, warmup: int) -> Result:
    """Time one ``stepper`` on its own and close it."""
    try:
        per_step = time_steps(stepper.step, n_steps=n_steps, repeats=repeats, warmup=warmup)
    finally:
        stepper.close()
    return make_result(
        stepper.name,
        stepper.n_agents,
        stepper.num_envs,
        per_step,
        n_steps=n_steps,
        resets=stepper.resets,
    )


def measure_interleaved(
    steppers: Sequence[Stepper],
    n_steps: Sequence[int],
    repeats: int,
    on_block: Callable[[Stepper], None] | None = None,
) -> list[Result]:
    """Time ``steppers`` round-robin: repeat r of every case before repeat r + 1 of any.

    The steppers must be warmed up already (see ``calibrate``). ``on_block`` is called after
    every timed block, e.g. to advance a progress bar. Closes every stepper.
    """
    if len(n_steps) != len(steppers):
        raise ValueError(f"{len(steppers)} steppers but {len(n_steps)} step counts")
    per_step: list[list[float]] = [[] for _ in steppers]
    try:
        for _ in range(repeats):
            for times, stepper, steps in zip(per_step, steppers, n_steps, strict=True):
                times += time_steps(stepper.step, n_steps=steps, repeats=1, warmup=0)
                if on_block is not None:
                    on_block(stepper)
    finally:
        for stepper in steppers:
            stepper.close()
    return [
        make_result(s.name, s.n_agents, s.num_envs, times, n_steps=steps, resets=s.resets)
        for s, times, steps in zip(steppers, per_step, n_steps, strict=True)
    ]


def _fmt(x: float) -> str:
    """Throughput with thousands separators, three significant figures below 100."""
    return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


def format_table(results: Sequence[Result], baselines: dict[str, str] | None = None) -> str:
    """Markdown table of ``results``.

    ``baselines`` maps a result's ``key`` to the ``key`` of another result of the same run;
    such rows get a ratio column (robot-steps/s of the row over that of its baseline). A
    baseline missing from ``results`` shows as ``n/a``. ``steps/s`` and ``robot-steps/s`` are
    medians over repeats; ``best`` is the robot-steps/s of the fastest repeat; ``spread`` is
    (slowest - fastest repeat) / median: large values mean the machine was busy.
    """
    baselines = baselines or {}
    by_key = {r.key: r for r in results}
    lines = [
        "| simulator | n | B | steps/s | robot-steps/s | best | spread | resets | ratio |",
        "|---|--:|--:|--:|--:|--:|--:|--:|---|",
    ]
    for r in results:
        ratio = ""
        if r.key in baselines:
            base = by_key.get(baselines[r.key])
            ratio = (
                f"{r.robot_steps_per_s / base.robot_steps_per_s:,.1f}× {base.key}"
                if base is not None
                else f"n/a ({baselines[r.key]} not measured)"
            )
        lines.append(
            f"| {r.name} | {r.n_agents} | {r.num_envs} | {_fmt(r.steps_per_s)} "
            f"| {_fmt(r.robot_steps_per_s)} | {_fmt(r.best_robot_steps_per_s)} "
            f"| {r.spread:.0%} | {r.resets} | {ratio} |"
        )
    return "\n".join(lines)


def set_threads(n: int) -> int:
    """Fix torch's intra-op thread count for every benchmark of a run; returns it."""
    torch.set_num_threads(n)
    return torch.get_num_threads()


def load_average() -> str:
    """1-, 5- and 15-minute load averages (``n/a`` where the OS has none)."""
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def _cpu_model() -> str:
    """CPU model name from /proc/cpuinfo on Linux, else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, str]:
    """What a reader needs to compare numbers across machines."""
    env = (
        "OMP_NUM_THREADS",
        "OMP_WAIT_POLICY",
        "OPENBLAS_NUM_THREADS",
        "MKL_NUM_THREADS",
        "NUMBA_NUM_THREADS",
        "NUMBA_THREADING_LAYER",
    )
    thread_env = ", ".join(f"{k}={os.environ[k]}" for k in env if k in os.environ)
    return {
        "cpu": _cpu_model(),
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch threads": str(torch.get_num_threads()),
        "thread env": thread_env or "unset",
        "load average": load_average(),
    }
