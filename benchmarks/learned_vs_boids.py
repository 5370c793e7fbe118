"""Paired comparison of a learned policy with the tuned boids, cell by cell, and the goals of
"learned beats tuned boids" checked on the numbers.

    python benchmarks/learned_vs_boids.py --sweeps docs/runs/flock_vs_boids_builtin \
        docs/runs/flock_vs_boids_maps --learned flock --boids boids \
        --bends corridor corridor_right procedural --out docs/runs/flock_vs_boids.md

Reads the `seeds.csv` of finished `flockzoo sweep` folders (one row per policy, scenario,
size and seed; every policy of a sweep met the same spawns, and with `map_seeds="held_out"` the
same map, on the same seed). Per cell it reports both policies' success, time to goal and
contacts per robot-minute (mean ± 95 % CI over seeds), and the **paired** time difference
learned − boids over the seeds where both reached the goal (mean ± 95 % CI): pairing removes the
spawn-to-spawn and map-to-map spread that dominates unpaired CIs. Then the goals:

* success ≥ boids in every cell;
* mean time to goal ≤ boids over all cells, and lower in every cell of a `--bends` scenario
  (a path that turns; default `corridor`, its mirror image `corridor_right` and `procedural`).
  A bend scenario judged without its mirror image gets a caution in the verdict: a policy that
  leans one way wins one of the pair and loses the other;
* contacts ≤ 0.5 per robot-minute on average over the cells, and ≤ 2 in every cell.

Why a script and not a sweep option: the verdict needs two sweeps side by side (fixed built-in
maps, and fresh held-out maps per seed) and the pairing by seed, which a single sweep table
averages away.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections import defaultdict
from pathlib import Path

from flockzoo.evaluation.stats import mean_ci95

Cell = tuple[str, int]  # (scenario, n)


def read_seeds(folders: list[Path]) -> dict[tuple[str, str, int], dict[int, dict[str, float]]]:
    """(policy, scenario, n) -> seed -> metrics, from every folder's seeds.csv."""
    rows: dict[tuple[str, str, int], dict[int, dict[str, float]]] = defaultdict(dict)
    for folder in folders:
        with open(folder / "seeds.csv", newline="") as handle:
            for row in csv.DictReader(handle):
                key = (row["policy"], row["scenario"], int(row["n_agents"]))
                rows[key][int(row["seed"])] = {
                    "success": float(row["success_rate"]),
                    "time": float(row["navigation_time"]),
                    "contacts": float(row["collisions_per_robot_minute"]),
                }
    return rows


def fmt(mean: float, half: float, digits: int = 1) -> str:
    if not math.isfinite(mean):
        return "–"
    if not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


MIRRORS = {"corridor": "corridor_right"}
"""Built-in bend scenarios and their mirror images: a policy that leans one way wins one of the
pair and loses the other (docs/results.md), so a bend verdict needs both."""


def unpaired_bends(cells: list[tuple[str, int]], bends: tuple[str, ...]) -> list[str]:
    """The `bends` scenarios in `cells` whose mirror image is missing (not swept, or not among
    `bends`)."""
    swept = {scenario for scenario, _ in cells}
    out = []
    for left, right in MIRRORS.items():
        for one, other in ((left, right), (right, left)):
            if one in swept and one in bends and (other not in swept or other not in bends):
                out.append(f"{one} without {other}")
    return out


def compare(rows, learned: str, boids: str, bends: tuple[str, ...]) -> tuple[list[str], dict]:
    """Markdown lines of the per-cell table, and the goal verdicts."""
    cells = sorted({(s, n) for (p, s, n) in rows if p == learned and (boids, s, n) in rows})
    lines = [
        f"| scenario | n | success {boids} / {learned} | time {boids} [s] | time {learned} [s] "
        f"| paired Δt [s] | contacts {boids} | contacts {learned} |",
        "|---|--:|---|---|---|---|---|---|",
    ]
    verdict: dict = {"success": [], "bend_slower": [], "contact_cells": []}
    times: dict[str, list[float]] = {learned: [], boids: []}
    contacts: list[float] = []
    for scenario, n in cells:
        a, b = rows[(learned, scenario, n)], rows[(boids, scenario, n)]
        seeds = sorted(set(a) & set(b))
        sa = mean_ci95(a[s]["success"] for s in seeds)
        sb = mean_ci95(b[s]["success"] for s in seeds)
        ta = mean_ci95(a[s]["time"] for s in seeds)
        tb = mean_ci95(b[s]["time"] for s in seeds)
        ca = mean_ci95(a[s]["contacts"] for s in seeds)
        cb = mean_ci95(b[s]["contacts"] for s in seeds)
        diff = mean_ci95(a[s]["time"] - b[s]["time"] for s in seeds)
        times[learned].append(ta[0])
        times[boids].append(tb[0])
        contacts.append(ca[0])
        if sa[0] < sb[0]:
            verdict["success"].append((scenario, n, sb[0], sa[0]))
        if scenario in bends and not diff[0] < 0:
            verdict["bend_slower"].append((scenario, n, diff[0], diff[1]))
        if ca[0] > 2.0:
            verdict["contact_cells"].append((scenario, n, ca[0]))
        lines.append(
            f"| {scenario} | {n} | {sb[0]:.2f} / {sa[0]:.2f} | {fmt(*tb[:2])} | {fmt(*ta[:2])} "
            f"| {fmt(*diff[:2], digits=2)} | {fmt(*cb[:2], digits=2)} | {fmt(*ca[:2], digits=2)} |"
        )
    finite = [
        (x, y) for x, y in zip(times[learned], times[boids], strict=True) if math.isfinite(x + y)
    ]
    verdict["cells"] = len(cells)
    verdict["unpaired"] = unpaired_bends(cells, bends)
    verdict["mean_time"] = (
        math.fsum(x for x, _ in finite) / max(len(finite), 1),
        math.fsum(y for _, y in finite) / max(len(finite), 1),
    )
    verdict["mean_contacts"] = math.fsum(contacts) / max(len(contacts), 1)
    return lines, verdict


def summary(verdict: dict, learned: str, boids: str) -> list[str]:
    t_learned, t_boids = verdict["mean_time"]
    ok = "met" if not verdict["success"] else "NOT met"
    out = [
        f"Over {verdict['cells']} cells:",
        "",
        f"- success ≥ {boids} in every cell: **{ok}**"
        + "".join(f"; {s} n={n}: {b:.2f} vs {a:.2f}" for s, n, b, a in verdict["success"]),
        f"- mean time to goal {t_learned:.2f} s vs {t_boids:.2f} s: **"
        + ("met" if t_learned <= t_boids else "NOT met")
        + "**",
        "- lower in every cell where the path bends: **"
        + ("met" if not verdict["bend_slower"] else "NOT met")
        + "**"
        + "".join(f"; {s} n={n}: Δt {d:+.2f} ± {h:.2f} s" for s, n, d, h in verdict["bend_slower"])
        + "".join(
            f" (caution: {pair}, so a policy that leans one way can pass)"
            for pair in verdict["unpaired"]
        ),
        f"- contacts {verdict['mean_contacts']:.2f} per robot-minute on average (goal ≤ 0.5): **"
        + ("met" if verdict["mean_contacts"] <= 0.5 else "NOT met")
        + "**",
        "- never above 2 in a cell: **"
        + ("met" if not verdict["contact_cells"] else "NOT met")
        + "**"
        + "".join(f"; {s} n={n}: {c:.2f}" for s, n, c in verdict["contact_cells"]),
    ]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sweeps", type=Path, nargs="+", required=True)
    parser.add_argument("--learned", required=True, help="policy label of the learned policy")
    parser.add_argument("--boids", default="boids", help="policy label of the tuned boids")
    parser.add_argument("--bends", nargs="*", default=["corridor", "corridor_right", "procedural"])
    parser.add_argument("--out", type=Path, help="also write the markdown here")
    args = parser.parse_args(argv)
    rows = read_seeds(args.sweeps)
    lines, verdict = compare(rows, args.learned, args.boids, tuple(args.bends))
    text = "\n".join([*lines, "", *summary(verdict, args.learned, args.boids)]) + "\n"
    print(text, end="")
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
