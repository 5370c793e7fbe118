"""Environment throughput: flockzoo against its peers, measured in one run on one machine.

Usage::

    python benchmarks/bench_env.py                 # full run, prints the markdown tables
    python benchmarks/bench_env.py --quick         # smoke run: ~0.1 s repeats, 3 of them
    python benchmarks/bench_env.py --out results.json --write-docs

Cases (n robots per world, B worlds):

- flockzoo through the PettingZoo ParallelEnv API, scenario ``open``, n in {9, 100}, B = 1;
- flockzoo's batched core ``flockzoo.batched.BatchedFlock``, (n, B) in {(100, 64), (100, 256),
  (9, 1024)};
- MPE2 ``simple_spread`` through the ParallelEnv API, N in {9, 100} (``simple_spread_v4`` on
  mpe2 >= 1.2, ``simple_spread_v3`` before; the report names the one that ran);
- VMAS ``flocking`` on CPU, (n, B) in {(9, 1), (100, 64), (9, 1024)}.

Every case is built first (construction, first reset and action sampling untimed: actions
are drawn into a pool the steps cycle through), warmed up for a few steps and calibrated to
about ``--target-s`` seconds per repeat. Then the repeats run round-robin over the cases, so
that load from other processes falls on all cases alike; each case reports the median over
its repeats of the seconds per step (``_timing``).
Resets caused by episode ends happen inside the timed step and are counted (every env is built
with a horizon of 10**9 steps, so normally there are none; the ``resets`` column says).
torch runs with a fixed intra-op thread count (``--threads``, default 2) for all cases.

The ratios compare robot-steps/s (steps/s x B x n) of a flockzoo case with the peer case of
the same n and B, measured in the same run: targets are >= 25x MPE2 at n = 9, >= 100x MPE2 at
n = 100 and >= 100x VMAS at n = 100, B = 64 (docs/performance.md). The batched
n = 9, B = 1024 case is compared with VMAS at the same n and B, without a target.

flockzoo or a peer that fails to import is reported and skipped, so either half runs alone.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import itertools
import json
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from _timing import (
    Result,
    Stepper,
    calibrate,
    case_key,
    format_table,
    load_average,
    machine_info,
    measure_interleaved,
    set_threads,
)
from peers import (
    ACTION_POOL,
    WARMUP,
    MPE2SimpleSpread,
    ParallelEnvCase,
    VMASFlocking,
    peer_versions,
)
from tqdm import tqdm

DOCS = Path(__file__).resolve().parent.parent / "docs" / "performance.md"
START, END = "<!-- bench:start -->", "<!-- bench:end -->"

FZ_PZ = "flockzoo open (PZ)"
FZ_BATCHED = "flockzoo open (batched)"
MPE2 = MPE2SimpleSpread.name
VMAS = VMASFlocking.name
FLOCKZOO_HINT = (
    "flockzoo's benchmark API (flockzoo.parallel_env, flockzoo.batched.BatchedFlock) is not "
    "available; --only peers times the peers alone"
)


# --------------------------------------------------------------------------- flockzoo cases


class FlockzooParallel(ParallelEnvCase):
    """flockzoo ``open`` scenario through the PettingZoo ParallelEnv API (B = 1)."""

    name = FZ_PZ

    def __init__(self, n_agents: int, seed: int = 0) -> None:
        import flockzoo

        self.n_agents, self.num_envs, self.resets = n_agents, 1, 0
        self.env = flockzoo.parallel_env(n_agents=n_agents, scenario="open", max_cycles=10**9)
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        pool = [
            {
                agent: rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
                for agent in self.env.possible_agents
            }
            for _ in range(ACTION_POOL)
        ]
        self._actions = itertools.cycle(pool)


class FlockzooBatched:
    """flockzoo's batched core, ``open`` scenario, actions a tensor [B, n, 2] in [-1, 1]."""

    name = FZ_BATCHED

    def __init__(self, n_agents: int, num_envs: int, seed: int = 0) -> None:
        from flockzoo.batched import BatchedFlock

        self.n_agents, self.num_envs, self.resets = n_agents, num_envs, 0
        self.env = BatchedFlock(
            num_envs=num_envs, n_agents=n_agents, scenario="open", seed=seed, max_cycles=10**9
        )
        self.env.reset()
        gen = torch.Generator().manual_seed(seed)
        pool = [
            torch.rand(num_envs, n_agents, 2, generator=gen) * 2 - 1  # [B, n, 2]
            for _ in range(ACTION_POOL)
        ]
        self._actions = itertools.cycle(pool)

    def step(self) -> None:
        self.env.step(next(self._actions))

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class Case:
    """One benchmark case: ``build()`` returns its stepper, built, reset, actions drawn."""

    name: str
    n_agents: int
    num_envs: int
    build: Callable[[], Stepper]
    group: str
    """``"flockzoo"`` or ``"peers"``."""

    @property
    def key(self) -> str:
        return case_key(self.name, self.n_agents, self.num_envs)


def cases() -> list[Case]:
    """Every case, flockzoo first."""
    return [
        Case(FZ_PZ, 9, 1, lambda: FlockzooParallel(9), "flockzoo"),
        Case(FZ_PZ, 100, 1, lambda: FlockzooParallel(100), "flockzoo"),
        Case(FZ_BATCHED, 100, 64, lambda: FlockzooBatched(100, 64), "flockzoo"),
        Case(FZ_BATCHED, 100, 256, lambda: FlockzooBatched(100, 256), "flockzoo"),
        Case(FZ_BATCHED, 9, 1024, lambda: FlockzooBatched(9, 1024), "flockzoo"),
        Case(MPE2, 9, 1, lambda: MPE2SimpleSpread(9), "peers"),
        Case(MPE2, 100, 1, lambda: MPE2SimpleSpread(100), "peers"),
        Case(VMAS, 9, 1, lambda: VMASFlocking(9, 1), "peers"),
        Case(VMAS, 100, 64, lambda: VMASFlocking(100, 64), "peers"),
        Case(VMAS, 9, 1024, lambda: VMASFlocking(9, 1024), "peers"),
    ]


@dataclass(frozen=True)
class Target:
    """A required speed-up of one case over another of the same run."""

    case: str
    baseline: str
    at_least: float


TARGETS = (
    Target(case_key(FZ_PZ, 9, 1), case_key(MPE2, 9, 1), 25.0),
    Target(case_key(FZ_PZ, 100, 1), case_key(MPE2, 100, 1), 100.0),
    Target(case_key(FZ_BATCHED, 100, 64), case_key(VMAS, 100, 64), 100.0),
)

BUSY_TARGETS = (
    Target(case_key(FZ_PZ, 9, 1), case_key(MPE2, 9, 1), 20.0),
    Target(case_key(FZ_BATCHED, 100, 64), case_key(VMAS, 100, 64), 80.0),
)
"""The targets of a run with busy processes beside it (``--busy``)."""


def targets(busy: int) -> tuple[Target, ...]:
    """The targets a run with ``busy`` busy processes beside it is judged by."""
    return TARGETS if busy == 0 else BUSY_TARGETS


BUSY_LOOP = "while True: pass"
"""What each ``--busy`` process runs: one core's worth of load, as a user's other job."""


@contextlib.contextmanager
def busy_processes(count: int) -> Iterator[None]:
    """``count`` processes spinning beside the measurement, killed when it ends (also on an
    error or Ctrl-C)."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(count)]
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


RATIOS_ONLY = {case_key(FZ_BATCHED, 9, 1024): case_key(VMAS, 9, 1024)}
"""Pairs of the same run whose ratio the results table shows, without a target."""


def format_targets(results: Sequence[Result], busy: int = 0) -> str:
    """Markdown table of the target ratios; a side not measured shows as ``n/a``.

    A target is met on the ratio of medians; the ratio of best repeats is shown beside it,
    since on a busy machine the two sides may suffer unequally from the load.
    """
    by_key = {r.key: r for r in results}
    lines = [
        "| flockzoo case | baseline | ratio (median) | ratio (best) | target | met |",
        "|---|---|--:|--:|--:|:-:|",
    ]
    for t in targets(busy):
        case, base = by_key.get(t.case), by_key.get(t.baseline)
        if case is None or base is None:
            ratio, best, met = "n/a", "n/a", "n/a"
        else:
            r = case.robot_steps_per_s / base.robot_steps_per_s
            ratio = f"{r:,.1f}×"
            best = f"{case.best_robot_steps_per_s / base.best_robot_steps_per_s:,.1f}×"
            met = "yes" if r >= t.at_least else "**no**"
        lines.append(f"| {t.case} | {t.baseline} | {ratio} | {best} | ≥ {t.at_least:g}× | {met} |")
    return "\n".join(lines)


def build_cases(
    selected: Sequence[Case], target_s: float
) -> tuple[list[Stepper], list[int], list[str]]:
    """Build, warm up and calibrate every case; returns steppers, steps per repeat, skips.

    A peer that does not import is skipped with the reason. When flockzoo's API is missing
    (``ImportError`` or ``AttributeError`` while building), its other cases are skipped
    without trying again; any other error is a bug and propagates.
    """
    steppers: list[Stepper] = []
    n_steps: list[int] = []
    skipped: list[str] = []
    flockzoo_failed = False
    bar = tqdm(selected, unit="case", file=sys.stderr, desc="build")
    for case in bar:
        bar.set_postfix_str(case.key)
        if case.group == "flockzoo" and flockzoo_failed:
            skipped.append(f"{case.key}: skipped, as above")
            continue
        try:
            stepper = case.build()
        except (ImportError, AttributeError) as e:
            if case.group == "peers" and not isinstance(e, ImportError):
                raise
            reason = f"{e}" if case.group == "peers" else f"{FLOCKZOO_HINT} ({e!r})"
            flockzoo_failed = flockzoo_failed or case.group == "flockzoo"
            skipped.append(f"{case.key}: {reason}")
            tqdm.write(f"SKIP {case.key}: {reason}", file=sys.stderr)
            continue
        for _ in range(WARMUP):
            stepper.step()
        steppers.append(stepper)
        n_steps.append(calibrate(stepper.step, target_s))
    return steppers, n_steps, skipped


def report(
    results: Sequence[Result],
    skipped: Sequence[str],
    info: dict[str, str],
    run: dict,
) -> str:
    """The markdown block: provenance, the results table, the targets table, skips."""
    baselines = {t.case: t.baseline for t in TARGETS} | RATIOS_ONLY
    busy = int(run.get("busy", 0))
    measured = {r.name for r in results}
    has_fz, has_peers = bool(measured & {FZ_PZ, FZ_BATCHED}), bool(measured & {MPE2, VMAS})
    scope = (
        "nothing (every case was skipped)"
        if not results
        else "flockzoo and peers, interleaved in one run"
        if has_fz and has_peers
        else "**peers only** (flockzoo not measured in this run)"
        if has_peers
        else "**flockzoo only** (peers not measured in this run)"
    )
    lines = [
        f"Measured: {scope}.",
        "",
        f"- command: `{run['command']}`",
        f"- date: {run['date']}; median of {run['repeats']} repeats of about "
        f"{run['target_s']} s each{' (quick: not for reporting)' if run['quick'] else ''}",
        f"- machine: {info['cpu']}, {info['cores']} cores; python {info['python']}, "
        f"torch {info['torch']} with {info['torch threads']} threads; "
        f"thread env vars: {info['thread env']}",
        f"- peers: mpe2 {run['peers']['mpe2']} (`{run['peers']['mpe2 spread env']}`), "
        f"vmas {run['peers']['vmas']}",
        f"- load average (1/5/15 min) at start {run['load_start']}, at end {run['load_end']}",
        f"- busy processes beside the measurement (`--busy`): {busy}",
        "",
        format_table(results, baselines),
        "",
        format_targets(results, busy),
    ]
    if skipped:
        lines += ["", "Skipped:", "", *(f"- {s}" for s in skipped)]
    return "\n".join(lines)


def write_docs(block: str, path: Path = DOCS) -> None:
    """Replace what lies between the bench markers of ``path`` with ``block``."""
    text = path.read_text(encoding="utf-8")
    pattern = re.compile(re.escape(START) + r".*?" + re.escape(END), flags=re.DOTALL)
    if not pattern.search(text):
        raise SystemExit(f"{path}: markers {START} ... {END} not found")
    new = pattern.sub(lambda _: f"{START}\n{block}\n{END}", text, count=1)
    path.write_text(new, encoding="utf-8")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Environment throughput of flockzoo against MPE2 and VMAS, in one run."
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: repeats of about 0.1 s, 3 of them (numbers not reportable)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed repeats per case; the median is reported (default 5, quick 3)",
    )
    p.add_argument(
        "--target-s",
        type=float,
        default=None,
        help="seconds one repeat of one case should last (default 1.5, quick 0.1)",
    )
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    p.add_argument(
        "--only",
        choices=("all", "flockzoo", "peers"),
        default="all",
        help="run one half only (the ratios then show n/a)",
    )
    p.add_argument(
        "--case",
        action="append",
        default=None,
        metavar="TEXT",
        help="run only the cases whose key contains TEXT (repeatable; e.g. --case 'n=9 B=1')",
    )
    p.add_argument(
        "--busy",
        type=int,
        default=0,
        metavar="K",
        help=f"run K processes of `{BUSY_LOOP}` beside the timing (after the cases are built), "
        "killed at the end; the targets are then the busy ones",
    )
    p.add_argument("--out", type=Path, default=None, help="also write the results as JSON")
    p.add_argument(
        "--write-docs",
        action="store_true",
        help=f"rewrite the block between the bench markers in docs/{DOCS.name}",
    )
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 5)
    target_s = args.target_s or (0.1 if args.quick else 1.5)
    threads = set_threads(args.threads)
    selected = [c for c in cases() if args.only in ("all", c.group)]
    if args.case:
        selected = [c for c in selected if any(text in c.key for text in args.case)]
        if not selected:
            raise SystemExit(f"--case {args.case}: no case key contains it")
    load_start = load_average()
    print(
        f"torch {torch.__version__}, {threads} threads; {len(selected)} cases; median of "
        f"{repeats} repeats of ~{target_s} s; load average {load_start}",
        file=sys.stderr,
    )

    steppers, n_steps, skipped = build_cases(selected, target_s)
    bar = tqdm(total=repeats * len(steppers), unit="block", file=sys.stderr, desc="time")
    with busy_processes(args.busy):
        busy_load = load_average()
        results = measure_interleaved(steppers, n_steps, repeats, on_block=lambda _: bar.update())
    bar.close()

    info = machine_info()
    run = {
        "command": "python benchmarks/bench_env.py "
        + shlex.join(sys.argv[1:] if argv is None else list(argv)),
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "repeats": str(repeats),
        "target_s": f"{target_s:g}",
        "quick": "yes" if args.quick else "",
        "load_start": load_start if not args.busy else busy_load,
        "load_end": load_average(),
        "peers": peer_versions(),
        "busy": str(args.busy),
    }
    run["command"] = run["command"].strip()
    block = report(results, skipped, info, run)
    print(block)

    if args.out is not None:
        payload = {
            **run,
            "machine": info,
            "skipped": list(skipped),
            "results": [asdict(r) | {"key": r.key} for r in results],
            "targets": [asdict(t) for t in targets(args.busy)],
        }
        args.out.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    if not results:
        raise SystemExit("no case could be measured")
    if args.write_docs:
        write_docs(block)
        print(f"wrote {DOCS}", file=sys.stderr)


if __name__ == "__main__":
    main()
