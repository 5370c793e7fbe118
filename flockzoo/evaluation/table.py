"""The tidy sweep table: one row per (policy, scenario, population size), CSV and markdown.

Columns, in order: `policy`, `scenario`, `n_agents`, `seeds` (how many), `episodes`
(in all), then for every metric of [`METRICS`][flockzoo.evaluation.METRICS] its mean over seeds
`<metric>` and the half-width of its 95% t-interval `<metric>_ci95` (`flockzoo.evaluation.stats`;
NaN with one seed). No pandas: rows are plain dicts, `pandas.DataFrame(table.rows)` works if wanted.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

METRICS = (
    "success_rate",
    "navigation_time",
    "alignment",
    "polarization",
    "group_area",
    "cohesion",
    "collisions_per_robot_minute",
    "min_distance",
    "distance_travelled",
)
"""The metrics of a sweep cell (docs/environment.md, "Infos (metrics)"; per episode as in
`flockzoo.evaluation.episodes`)."""

UNITS = {
    "success_rate": "fraction of episodes whose flock centroid reached the goal",
    "navigation_time": "s, time to the goal over successful episodes (NaN: none reached it)",
    "alignment": "mean_i cos(theta_i - phi_path), episode mean, 1 = all along the path",
    "polarization": "|mean_i (cos, sin) theta_i|, episode mean, 1 = one common heading",
    "group_area": "m^2, convex hull of the robots, episode mean",
    "cohesion": "m, mean distance to the flock centroid, episode mean",
    "collisions_per_robot_minute": "robot-robot + robot-wall contacts per robot per minute",
    "min_distance": "m, closest centre-to-centre pair over the episode (2 r = touching)",
    "distance_travelled": "m, mean path length per robot over the episode",
}
"""What each metric means and its unit (the markdown legend)."""

AXIS_LABELS = {
    "success_rate": "success rate",
    "navigation_time": "time to goal [s]",
    "alignment": "alignment A",
    "polarization": "polarization P",
    "group_area": "group area [m²]",
    "cohesion": "mean distance to centroid [m]",
    "collisions_per_robot_minute": "contacts / robot / min",
    "min_distance": "min inter-robot distance [m]",
    "distance_travelled": "distance per robot [m]",
}
"""Short y-axis labels of the bar charts."""

RANGES = {
    "success_rate": (0.0, 1.0),
    "navigation_time": (0.0, math.inf),
    "alignment": (-1.0, 1.0),
    "polarization": (0.0, 1.0),
    "group_area": (0.0, math.inf),
    "cohesion": (0.0, math.inf),
    "collisions_per_robot_minute": (0.0, math.inf),
    "min_distance": (0.0, math.inf),
    "distance_travelled": (0.0, math.inf),
}
"""The values each metric can take (low, high): a chart's interval is clipped to them, since a
t-interval of a few seeds near zero contacts otherwise reaches below zero."""

KEYS = ("policy", "scenario", "n_agents")
"""Columns that identify a cell."""

_INT_COLUMNS = ("n_agents", "seeds", "episodes", "seed")
_TEXT_COLUMNS = ("policy", "scenario")


def columns(metrics: Sequence[str] = METRICS) -> list[str]:
    """The table's columns in order (module docstring)."""
    out = [*KEYS, "seeds", "episodes"]
    for m in metrics:
        out += [m, f"{m}_ci95"]
    return out


def _parse(column: str, text: str) -> Any:
    if column in _TEXT_COLUMNS:
        return text
    if column in _INT_COLUMNS:
        return int(text)
    return float(text)


def _fmt(x: float) -> str:
    return "nan" if math.isnan(x) else f"{x:.4g}"


@dataclass
class SweepTable:
    """Rows (dicts keyed by `columns`) plus the per-seed rows they were reduced from.

    `seed_rows` hold one dict per (policy, scenario, n_agents, seed) with `episodes` and
    every metric: the raw material for other statistics (tuning, generalization studies).
    """

    rows: list[dict[str, Any]]
    seed_rows: list[dict[str, Any]] = field(default_factory=list)
    metrics: tuple[str, ...] = METRICS

    @property
    def columns(self) -> list[str]:
        return columns(self.metrics)

    def __len__(self) -> int:
        return len(self.rows)

    def cell(self, policy: str, scenario: str, n_agents: int) -> dict[str, Any]:
        """The row of one cell; `KeyError` if the sweep did not run it."""
        for row in self.rows:
            if (row["policy"], row["scenario"], row["n_agents"]) == (policy, scenario, n_agents):
                return row
        raise KeyError(f"no cell policy={policy!r} scenario={scenario!r} n_agents={n_agents}")

    # --- CSV ---------------------------------------------------------------------------------
    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write `rows` as CSV (floats with `repr` precision, so reading back is exact)."""
        return _write_csv(path, self.columns, self.rows)

    def seeds_to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write `seed_rows` as CSV."""
        cols = [*KEYS, "seed", "episodes", *self.metrics]
        return _write_csv(path, cols, self.seed_rows)

    @classmethod
    def read_csv(
        cls, path: str | os.PathLike[str], seeds_path: str | os.PathLike[str] | None = None
    ) -> SweepTable:
        """Read what [`to_csv`][flockzoo.evaluation.SweepTable.to_csv] (and optionally
        [`seeds_to_csv`][flockzoo.evaluation.SweepTable.seeds_to_csv]) wrote."""
        rows = _read_csv(path)
        metrics = tuple(c for c in (rows[0] if rows else {}) if f"{c}_ci95" in rows[0])
        seed_rows = _read_csv(seeds_path) if seeds_path is not None else []
        return cls(rows, seed_rows, metrics or METRICS)

    # --- markdown ----------------------------------------------------------------------------
    def to_markdown(self, title: str | None = None, legend: bool = True) -> str:
        """A markdown table, each metric as `mean ± ci95` (4 significant digits)."""
        head = [*KEYS, "seeds", "episodes", *self.metrics]
        lines = [f"## {title}", ""] if title else []
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|")
        for row in self.rows:
            cells = [str(row[k]) for k in (*KEYS, "seeds", "episodes")]
            cells += [f"{_fmt(row[m])} ± {_fmt(row[f'{m}_ci95'])}" for m in self.metrics]
            lines.append("| " + " | ".join(cells) + " |")
        if legend:
            lines += [
                "",
                "Each cell: mean over seeds ± half-width of the 95% Student t-interval over "
                "seeds (each seed's value is the mean over its episodes; ± nan with one seed).",
                "",
            ]
            lines += [f"- `{m}`: {UNITS.get(m, '')}" for m in self.metrics]
        return "\n".join(lines) + "\n"

    def write_markdown(self, path: str | os.PathLike[str], title: str | None = None) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_markdown(title), encoding="utf-8")
        return path

    @classmethod
    def from_markdown(cls, text: str) -> SweepTable:
        """Parse the table of [`to_markdown`][flockzoo.evaluation.SweepTable.to_markdown] back
        (values to its 4 significant digits)."""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
        if len(lines) < 2:
            raise ValueError("no markdown table found")
        head = [c.strip() for c in lines[0].strip("|").split("|")]
        n_fixed = len(KEYS) + 2
        metrics = tuple(head[n_fixed:])
        rows = []
        for line in lines[2:]:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) != len(head):
                raise ValueError(f"row has {len(cells)} cells, header has {len(head)}: {line}")
            row: dict[str, Any] = {
                k: _parse(k, v) for k, v in zip(head[:n_fixed], cells[:n_fixed], strict=True)
            }
            for m, cell in zip(metrics, cells[n_fixed:], strict=True):
                mean, _, ci = cell.partition("±")
                row[m], row[f"{m}_ci95"] = float(mean), float(ci)
            rows.append(row)
        return cls(rows, [], metrics)

    @classmethod
    def read_markdown(cls, path: str | os.PathLike[str]) -> SweepTable:
        return cls.from_markdown(Path(path).read_text(encoding="utf-8"))


def _write_csv(
    path: str | os.PathLike[str], cols: Sequence[str], rows: Iterable[dict[str, Any]]
) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(cols), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    return path


def _read_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return [{k: _parse(k, v) for k, v in row.items()} for row in csv.DictReader(handle)]
