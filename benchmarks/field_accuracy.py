"""Accuracy and build time of the navigation field, for docs/navigation-field.md.

    python benchmarks/field_accuracy.py --agents 9 100 --seeds 20 --points 300

For every built-in scenario (seed 0) and ``--seeds`` held-out ``procedural`` maps
(``procedural.eval_seeds``), at each population in ``--agents``: the raster size and cell, the
cold build time of `build_field` (cache cleared; the median of ``--repeats`` builds), and the
error of the fast-marching D against `exact_distance` (the visibility-graph reference) at
``--points`` uniform random points of the shrunk free space: median, p95 and max of |error|
[m], and the max of |error| / D where the exact D exceeds 1 m. Prints one row per map, then a
markdown summary (per map family) to paste into the page.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import shapely

from flockzoo import scenarios
from flockzoo.geometry.field import build_field, clear_cache, exact_distance, shrunk_free_space
from flockzoo.scenarios import procedural

ROBOT_RADIUS = 0.105


def free_points(scenario, count: int, seed: int) -> np.ndarray:
    shrunk = shrunk_free_space(scenario, ROBOT_RADIUS)
    x0, y0, x1, y1 = shrunk.bounds
    rng = np.random.default_rng(seed)
    out = np.zeros((0, 2))
    while len(out) < count:
        pts = rng.uniform([x0, y0], [x1, y1], (4 * count, 2))
        out = np.concatenate([out, pts[shapely.contains_xy(shrunk, pts[:, 0], pts[:, 1])]])
    return out[:count]


def measure(label: str, scenario, points: int, repeats: int) -> dict[str, object]:
    times = []
    for _ in range(repeats):
        clear_cache()
        t0 = time.perf_counter()
        field = build_field(scenario, ROBOT_RADIUS)
        times.append(time.perf_counter() - t0)
    pts = free_points(scenario, points, seed=0)
    t0 = time.perf_counter()
    exact = exact_distance(scenario, ROBOT_RADIUS, pts)
    exact_s = time.perf_counter() - t0
    ok = np.isfinite(exact)
    err = np.abs(field.distance_at(pts) - exact)[ok]
    far = exact[ok] > 1.0
    h, w = field.shape
    return {
        "map": label,
        "cells": h * w,
        "cell": field.cell,
        "build_s": statistics.median(times),
        "exact_s": exact_s,
        "median": float(np.median(err)),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
        "rel_max": float((err[far] / exact[ok][far]).max()) if far.any() else 0.0,
        "unreached": int((~ok).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[9, 100])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows = []
    print(
        f"{'map':32s} {'n':>4s} {'cells':>7s} {'build s':>8s} {'exact s':>8s} "
        f"{'med m':>7s} {'p95 m':>7s} {'max m':>7s} {'max rel':>8s}"
    )
    for n in args.agents:
        maps = [(name, scenarios.make(name, n, 0, ROBOT_RADIUS)) for name in scenarios.names()]
        maps += [
            (f"procedural@{s}", scenarios.make("procedural", n, s, ROBOT_RADIUS))
            for s in procedural.eval_seeds(args.seeds)
        ]
        for label, scenario in maps:
            row = measure(label, scenario, args.points, args.repeats) | {"n": n}
            rows.append(row)
            print(
                f"{label:32s} {n:4d} {row['cells']:7d} {row['build_s']:8.3f} "
                f"{row['exact_s']:8.2f} {row['median']:7.4f} {row['p95']:7.4f} "
                f"{row['max']:7.4f} {row['rel_max']:8.4f}"
                + (f"  ({row['unreached']} points unreachable)" if row["unreached"] else "")
            )
    print()
    print(
        "| maps | n | maps | cells (max) | build s (median / max) | |err| median / p95 / max [m]"
        " | max |err|/D (D > 1 m) |"
    )
    print("|---|---|---|---|---|---|---|")
    for n in args.agents:
        for family, test in (
            ("built-in", lambda m: not m.startswith("procedural@")),
            ("held-out procedural", lambda m: m.startswith("procedural@")),
        ):
            sel = [r for r in rows if r["n"] == n and test(r["map"])]
            if not sel:
                continue
            builds = [r["build_s"] for r in sel]
            print(
                f"| {family} | {n} | {len(sel)} | {max(r['cells'] for r in sel):,} | "
                f"{statistics.median(builds):.3f} / {max(builds):.3f} | "
                f"{statistics.median(r['median'] for r in sel):.4f} / "
                f"{max(r['p95'] for r in sel):.4f} / {max(r['max'] for r in sel):.4f} | "
                f"{100 * max(r['rel_max'] for r in sel):.2f} % |"
            )


if __name__ == "__main__":
    main()
