"""Cold start: what a fresh process pays to import, build a 9-robot env, reset and step 100 times.

Usage::

    python benchmarks/bench_cold_start.py               # 3 runs of each case
    python benchmarks/bench_cold_start.py --runs 5 --out results.json

Each run is a fresh Python process (``sys.executable``) timing, with ``time.perf_counter``,
``import`` of the simulator, building the env and its first reset, and 100 steps of random
in-space actions. Cases, interleaved run by run so that load falls on all alike:

- ``auto cold``: ``flockzoo.parallel_env(n_agents=9)`` (backend auto, the default
  ``FLOCKZOO_COLD_START=background``) with ``NUMBA_CACHE_DIR`` an empty temporary folder (a
  fresh CI runner): it runs torch and starts the background warm-up, which this script then
  waits for (``warm-up`` column: from the end of that process to the warm-up's marker);
- ``auto warm``: the same, next, with the folder the warm-up filled: numba, nothing compiles;
- ``compile cold``: ``FLOCKZOO_COLD_START=compile`` (what ``backend="numba"`` pays) with
  another empty folder: every kernel the job calls compiles in the foreground;
- ``torch cold``: ``backend="torch"`` with another empty folder: nothing compiles;
- ``MPE2``: ``simple_spread`` (v4, or v3 on mpe2 < 1.2) with N = 9 through the same API.

Reported: the median over runs of each part and of the total, the backend flockzoo's env ran
on, and the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

FLOCKZOO_JOB = """
import time
t0 = time.perf_counter()
import numpy as np
import flockzoo
t1 = time.perf_counter()
env = flockzoo.parallel_env(n_agents=9, backend=BACKEND)
env.reset(seed=0)
t2 = time.perf_counter()
rng = np.random.default_rng(0)
for _ in range(100):
    env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
t3 = time.perf_counter()
import json
print(json.dumps({"import": t1 - t0, "build_reset": t2 - t1, "steps": t3 - t2,
                  "backend": env.backend}))
"""

MPE2_JOB = """
import time
t0 = time.perf_counter()
import numpy as np
try:
    from mpe2 import simple_spread_v4 as spread
except ImportError:
    from mpe2 import simple_spread_v3 as spread
t1 = time.perf_counter()
env = spread.parallel_env(N=9, continuous_actions=True, max_cycles=10**9)
env.reset(seed=0)
t2 = time.perf_counter()
rng = np.random.default_rng(0)
for _ in range(100):
    env.step({a: rng.uniform(0, 1, 5).astype(np.float32) for a in env.agents})
t3 = time.perf_counter()
import json
print(json.dumps({"import": t1 - t0, "build_reset": t2 - t1, "steps": t3 - t2, "backend": "-"}))
"""


def flockzoo_job(backend: str) -> str:
    """The flockzoo job on `backend`."""
    return FLOCKZOO_JOB.replace("BACKEND", repr(backend))


def run_job(code: str, cache_dir: str | None, mode: str | None = None) -> dict[str, float | str]:
    """One fresh process (`FLOCKZOO_COLD_START` = `mode`, unset if None): its timings (the
    job's last printed line)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("FLOCKZOO_COLD_START", None)
    if mode is not None:
        env["FLOCKZOO_COLD_START"] = mode
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    row: dict[str, float | str] = json.loads(out.stdout.strip().splitlines()[-1])
    row["total"] = sum(float(row[k]) for k in ("import", "build_reset", "steps"))
    return row


def wait_for_warm_up(cache_dir: str, timeout: float = 1800.0) -> float:
    """Seconds until the background warm-up's marker is in `cache_dir`."""
    start = time.perf_counter()
    folder = Path(cache_dir)
    while not list(folder.rglob("flockzoo-warm-*.json")):
        failed = list(folder.rglob("flockzoo-warm-*.failed"))
        if failed:
            raise RuntimeError(f"the background warm-up failed:\n{failed[0].read_text()}")
        if time.perf_counter() - start > timeout:
            raise RuntimeError(f"no warm-up marker in {cache_dir} after {timeout:.0f} s")
        time.sleep(0.25)
    return time.perf_counter() - start


def load() -> str:
    return " / ".join(Path("/proc/loadavg").read_text().split()[:3])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per case")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    rows: dict[str, list[dict[str, float | str]]] = {
        case: [] for case in ("auto cold", "auto warm", "compile cold", "torch cold", "MPE2")
    }
    start_load = load()
    for _ in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            rows["auto cold"].append(run_job(flockzoo_job("auto"), cache))
            rows["auto cold"][-1]["warm-up"] = wait_for_warm_up(cache)
            rows["auto warm"].append(run_job(flockzoo_job("auto"), cache))
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            rows["compile cold"].append(run_job(flockzoo_job("auto"), cache, "compile"))
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            rows["torch cold"].append(run_job(flockzoo_job("torch"), cache))
        try:
            rows["MPE2"].append(run_job(MPE2_JOB, None))
        except subprocess.CalledProcessError as error:
            print(f"MPE2 skipped: {error.stderr.strip().splitlines()[-1]}")
    print(f"load average (1/5/15 min) at start {start_load}, at end {load()}")
    print(f"median of {args.runs} fresh processes [s]; python {sys.version.split()[0]}\n")
    print("| case | import | build + reset | 100 steps | total | backend |")
    print("|---|--:|--:|--:|--:|---|")
    mpe2 = statistics.median(float(r["total"]) for r in rows["MPE2"]) if rows["MPE2"] else None
    for case, runs in rows.items():
        if not runs:
            continue
        med = {k: statistics.median(float(r[k]) for r in runs) for k in ("import", "build_reset")}
        med |= {k: statistics.median(float(r[k]) for r in runs) for k in ("steps", "total")}
        ratio = f" ({med['total'] / mpe2:.1f}x MPE2)" if mpe2 and case != "MPE2" else ""
        backends = "/".join(sorted({str(r["backend"]) for r in runs}))
        warm_up = [float(r["warm-up"]) for r in runs if "warm-up" in r]
        note = f"; background warm-up {statistics.median(warm_up):.1f} s" if warm_up else ""
        print(
            f"| {case} | {med['import']:.2f} | {med['build_reset']:.2f} | {med['steps']:.2f} "
            f"| {med['total']:.2f}{ratio} | {backends}{note} |"
        )
    if args.out:
        args.out.write_text(json.dumps({"load": [start_load, load()], "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
