"""Learned vs hand-tuned on a sweep's cases, read against the navigation-time bound.

    python benchmarks/suite_vs_bound.py docs/runs/suite_mixed/table.csv \
        [--cases open:9 open:25 ... ] [--out docs/runs/suite_mixed/suite.md]

For each policy of a ``flockzoo sweep`` table: mean success, mean time to goal over the cases
where it arrived, mean contacts per robot-minute, and the time over
:func:`flockzoo.evaluation.navigation_time_bound` (1.00 = as fast as physics allows). Then,
for each pair of policies, the cases where both always arrived and who was faster there,
so the comparison of times is over the same cases.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from flockzoo.evaluation import SweepTable, navigation_time_bound
from flockzoo.specs import parse_case

SCENARIOS = ("open", "corridor", "obstacles", "warehouse", "doorway")
# the 12 cases of docs/runs/tuning: every scenario at n = 9 and 25, open and corridor at 100
DEFAULT_CASES = [*((s, n) for s in SCENARIOS for n in (9, 25)), ("open", 100), ("corridor", 100)]


def summary(table: SweepTable, cases: list[tuple[str, int]]) -> str:
    policies = list(dict.fromkeys(r["policy"] for r in table.rows))
    bounds = {case: navigation_time_bound(*case) for case in cases}
    lines = [
        f"Suite of {len(cases)} cases: " + ", ".join(f"{s} n={n}" for s, n in cases) + ".",
        "",
        "| policy | mean success | cases always reached | mean time to goal [s] | "
        "time / bound | mean contacts / robot / min |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    cells = {p: [table.cell(p, s, n) for s, n in cases] for p in policies}
    for policy in policies:
        rows = cells[policy]
        arrived = [(r, c) for r, c in zip(rows, cases, strict=True) if r["success_rate"] == 1.0]
        times = [r["navigation_time"] for r in rows if math.isfinite(r["navigation_time"])]
        ratio = [r["navigation_time"] / bounds[c] for r, c in arrived]
        lines.append(
            f"| {policy} | {np.mean([r['success_rate'] for r in rows]):.3f} | "
            f"{len(arrived)} / {len(cases)} | {np.mean(times) if times else math.nan:.1f} | "
            f"{np.mean(ratio) if ratio else math.nan:.3f} | "
            f"{np.mean([r['collisions_per_robot_minute'] for r in rows]):.2f} |"
        )
    lines += ["", "| case | bound [s] | " + " | ".join(f"{p} time [s]" for p in policies) + " |"]
    lines.append("|---|---:|" + "---:|" * len(policies))
    for i, (s, n) in enumerate(cases):
        times = [cells[p][i]["navigation_time"] for p in policies]
        lines.append(
            f"| {s} n={n} | {bounds[(s, n)]:.1f} | " + " | ".join(f"{t:.1f}" for t in times) + " |"
        )
    for a in policies:
        for b in policies:
            if a >= b:
                continue
            both = [
                i
                for i in range(len(cases))
                if cells[a][i]["success_rate"] == 1.0 and cells[b][i]["success_rate"] == 1.0
            ]
            if not both:
                continue
            ta = np.mean([cells[a][i]["navigation_time"] for i in both])
            tb = np.mean([cells[b][i]["navigation_time"] for i in both])
            faster = sum(
                cells[a][i]["navigation_time"] < cells[b][i]["navigation_time"] for i in both
            )
            lines.append("")
            lines.append(
                f"On the {len(both)} cases both {a} and {b} always reached: mean time "
                f"{ta:.1f} s vs {tb:.1f} s; {a} faster in {faster} of them."
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("table", type=Path, help="table.csv of a flockzoo sweep")
    parser.add_argument(
        "--cases", nargs="+", type=parse_case, default=DEFAULT_CASES, help="SCENARIO:N"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = parser.parse_args()
    text = summary(SweepTable.read_csv(args.table), args.cases)
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
