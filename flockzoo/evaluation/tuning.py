"""Random search over the boids weights per case, and other policies against the result.

Why this exists: the paper's case for learning is that classical flocking must be re-tuned by
hand for every environment and flock size. This module measures that claim instead of
asserting it. One shared random sample of [`BoidsParams`][flockzoo.baselines.BoidsParams] (the
defaults are always candidate 0) is evaluated on every case (scenario, n) with the same seeds,
so every candidate faces the same spawn layouts (common random numbers: differences between
candidates are differences between settings, not between draws). From the cost matrix
(candidates x cases):

* [`TuningResult.best_per_case`][flockzoo.evaluation.tuning.TuningResult.best_per_case]: the setting
  a hand-tuner would pick for each case (how far the optimum moves between cases is the
  manual-tuning problem);
* [`TuningResult.best_overall`][flockzoo.evaluation.tuning.TuningResult.best_overall]: the one
  setting with the lowest mean cost over all cases, the best a single hand-tuned boids can do on the
  whole suite;
* [`compare`][flockzoo.evaluation.tuning.compare]: default vs best overall vs per-case tuned boids,
  plus any other policies (a trained actor), on *fresh* seeds: the search seeds pick the winners, so
  their own costs are optimistically biased (winner's curse) and are not what a comparison should
  report.

Cost (lower is better, in seconds; [`Objective`][flockzoo.evaluation.tuning.Objective]): per episode
    `T` is the time to the
goal if the flock reached it, else `failure_time` (200 s by default, twice the default
episode length, so any success ranks ahead of any failure); the cost of a seed is
`mean(T) + collision_weight * contacts per robot-minute`. Success comes first, then
navigation time, and each contact per robot-minute costs `collision_weight` seconds (1 s by
default: a flock that bumps 10 times per robot-minute must be 10 s faster to tie).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flockzoo.baselines import BoidsParams, policy_factory
from flockzoo.evaluation.stats import mean_ci95
from flockzoo.evaluation.sweep import (
    ScenarioSpec,
    checkpoint_factory,
    resolve_factories,
    scenario_label,
    sweep_factories,
)
from flockzoo.evaluation.table import METRICS, SweepTable
from flockzoo.figures import fit_labels, legend_in_headroom
from flockzoo.policy import PolicyFactory
from flockzoo.specs import Case, SweepSpec, TuneSpec, to_json_dict

DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "separation_weight": (0.0, 3.0),
    "separation_radius": (0.1, 0.6),
    "cohesion_weight": (0.0, 1.5),
    "cohesion_radius": (0.5, 3.0),
    "alignment_weight": (0.0, 1.5),
    "path_weight": (0.25, 2.0),
}
"""Search ranges (uniform) of the flocking weights and radii. `neighbour_jump` (a perception
threshold, not a flocking weight) and `max_action` (the speed cap) keep their defaults."""

COST = "cost"
"""Name of the cost column added to tables by this module."""

DEFAULT_LABEL = "boids-default"
OVERALL_LABEL = "boids-best-overall"
TUNED_LABEL = "boids-tuned"
"""Policy labels of [`compare`][flockzoo.evaluation.tuning.compare]'s table."""


@dataclass(frozen=True)
class Objective:
    """How a seed's metrics become one cost [s] (module docstring). Lower is better."""

    failure_time: float = 200.0
    """Time [s] charged to an episode that did not reach the goal (> the episode length, so a
    success always ranks first)."""
    collision_weight: float = 1.0
    """Seconds of cost per contact per robot-minute (robot-robot plus robot-wall)."""

    def __post_init__(self) -> None:
        if not self.failure_time > 0:
            raise ValueError(f"Objective.failure_time must be > 0, got {self.failure_time}")
        if not self.collision_weight >= 0:
            raise ValueError(
                f"Objective.collision_weight must be >= 0, got {self.collision_weight}"
            )

    def cost(self, row: Mapping[str, Any]) -> float:
        """Cost of one seed's summary (`success_rate`, `navigation_time` over successful
        episodes, `collisions_per_robot_minute`): `E[T] + w * contacts`."""
        success = float(row["success_rate"])
        time = float(row["navigation_time"]) if success > 0 else 0.0
        expected = success * time + (1.0 - success) * self.failure_time
        return expected + self.collision_weight * float(row["collisions_per_robot_minute"])


@dataclass(frozen=True)
class SearchSpace:
    """Uniform ranges `name -> (low, high)` over [`BoidsParams`][flockzoo.baselines.BoidsParams]
    fields; the fields not named keep their defaults. An unknown name or an empty/inverted range is
    an error."""

    ranges: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_RANGES))

    def __post_init__(self) -> None:
        known = {f.name for f in dataclasses.fields(BoidsParams)}
        unknown = sorted(set(self.ranges) - known)
        if unknown:
            raise ValueError(f"unknown BoidsParams field(s) {unknown}; known: {sorted(known)}")
        if not self.ranges:
            raise ValueError("SearchSpace needs at least one range")
        for name, (low, high) in self.ranges.items():
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(
                    f"range of {name} must be finite with low <= high, got {low, high}"
                )
            BoidsParams(**{name: low})  # both ends must be valid parameters
            BoidsParams(**{name: high})

    def sample(self, count: int, seed: int = 0) -> list[BoidsParams]:
        """`count` settings: the defaults first, then uniform draws from `seed`'s stream."""
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        rng = np.random.default_rng(seed)
        out = [BoidsParams()]
        for _ in range(count - 1):
            draw = {n: float(rng.uniform(lo, hi)) for n, (lo, hi) in self.ranges.items()}
            out.append(BoidsParams(**draw))
        return out

    def position(self, params: BoidsParams) -> dict[str, float]:
        """Where each searched value sits in its range, 0 = low end, 1 = high end."""
        return {
            name: (getattr(params, name) - lo) / (hi - lo) if hi > lo else 0.5
            for name, (lo, hi) in self.ranges.items()
        }


@dataclass
class TuningResult:
    """The search: candidates, cases, the candidate x case table and its cost matrix."""

    candidates: list[BoidsParams]
    cases: list[Case]
    specs: list[ScenarioSpec]
    """The scenario of each case as given (name, file or object), for re-running it."""
    table: SweepTable
    """One row per (candidate label, scenario, n) with a `cost` column; per-seed rows too."""
    costs: np.ndarray
    """(candidates, cases) mean cost over the search seeds."""
    objective: Objective
    space: SearchSpace
    settings: dict[str, Any] = field(default_factory=dict)
    """Search seeds, episodes per seed, max_cycles, search seed and env options."""

    @property
    def labels(self) -> list[str]:
        """Candidate labels in the table: `c000` (the defaults), `c001`, ..."""
        return [candidate_label(i) for i in range(len(self.candidates))]

    def best_per_case(self) -> list[int]:
        """Index of the lowest-cost candidate of each case."""
        return [int(i) for i in np.argmin(self.costs, axis=0)]

    def best_overall(self) -> int:
        """Index of the candidate with the lowest mean cost over all cases."""
        return int(np.argmin(self.costs.mean(axis=1)))

    def regret(self, index: int) -> np.ndarray:
        """(cases,) cost of candidate `index` minus the best cost of each case (>= 0)."""
        return self.costs[index] - self.costs.min(axis=0)

    def near_best(self, tolerance: float = 1.0) -> list[int]:
        """Per case, how many candidates are within `tolerance` seconds of its best: a flat
        optimum (many near-ties) means the search seeds, not the setting, pick the winner."""
        return [int(c) for c in (self.regret_matrix() <= tolerance).sum(axis=0)]

    def regret_matrix(self) -> np.ndarray:
        """(candidates, cases) cost minus each case's best cost."""
        return self.costs - self.costs.min(axis=0, keepdims=True)

    def best_table(self, tolerance: float = 1.0) -> list[dict[str, Any]]:
        """One row per case: its best candidate, cost, every searched value, the regret of the
        defaults and of the best-overall setting there, and the near-tie count."""
        overall, names = self.best_overall(), list(self.space.ranges)
        rows = []
        for k, ((scenario, n), best) in enumerate(
            zip(self.cases, self.best_per_case(), strict=True)
        ):
            params = self.candidates[best]
            rows.append(
                {
                    "scenario": scenario,
                    "n_agents": n,
                    "best": candidate_label(best),
                    "best_cost": float(self.costs[best, k]),
                    **{name: getattr(params, name) for name in names},
                    "default_regret": float(self.regret(0)[k]),
                    "overall_regret": float(self.regret(overall)[k]),
                    "near_best": self.near_best(tolerance)[k],
                }
            )
        return rows

    def best_markdown(self, tolerance: float = 1.0) -> str:
        """[`best_table`][flockzoo.evaluation.tuning.TuningResult.best_table] as markdown, plus the
        defaults and the best-overall setting."""
        names = list(self.space.ranges)
        short = [_SHORT.get(n, n) for n in names]
        head = ["scenario", "n", "best", "cost [s]", *short, "default +s", "overall +s",
                f"within {tolerance:g} s"]  # fmt: skip
        lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
        for row in self.best_table(tolerance):
            cells = [row["scenario"], str(row["n_agents"]), row["best"], f"{row['best_cost']:.1f}"]
            cells += [f"{row[n]:.2f}" for n in names]
            cells += [f"{row['default_regret']:.1f}", f"{row['overall_regret']:.1f}",
                      str(row["near_best"])]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
        overall = self.best_overall()
        mean = self.costs.mean(axis=1)
        for label, index in (("defaults", 0), ("best overall", overall)):
            params = self.candidates[index]
            cells = ["**" + label + "**", "all", candidate_label(index), f"{mean[index]:.1f}"]
            cells += [f"{getattr(params, n):.2f}" for n in names]
            mean_regret = f"{self.regret(index).mean():.1f}"
            cells += [mean_regret, "", ""] if label == "defaults" else ["", mean_regret, ""]
            lines.append("| " + " | ".join(cells) + " |")
        legend = (
            f"\ncost = E[time to goal, {self.objective.failure_time:g} s if not reached] + "
            f"{self.objective.collision_weight:g} s x contacts per robot-minute, mean over the "
            f"search seeds {list(self.settings.get('seeds', []))} x "
            f"{self.settings.get('episodes_per_seed', '?')} episodes. `default +s` / "
            "`overall +s`: extra cost of the defaults / of the best-overall setting in that case "
            "(the bottom rows: mean over cases). Columns: "
            + ", ".join(f"{s} = `{n}`" for s, n in zip(short, names, strict=True))
            + ".\n"
        )
        return "\n".join(lines) + "\n" + legend

    def write(self, out: str | os.PathLike[str], tolerance: float = 1.0) -> list[Path]:
        """`candidates.csv` (label + every parameter), `search.csv` (candidate x case
        table with cost and CIs), `search_seeds.csv`, `best.csv` and `best.md`."""
        root = Path(out)
        root.mkdir(parents=True, exist_ok=True)
        params = [{"candidate": label, **dataclasses.asdict(p)}
                  for label, p in zip(self.labels, self.candidates, strict=True)]  # fmt: skip
        return [
            _write_rows(root / "candidates.csv", params),
            self.table.to_csv(root / "search.csv"),
            self.table.seeds_to_csv(root / "search_seeds.csv"),
            _write_rows(root / "best.csv", self.best_table(tolerance)),
            _write_text(root / "best.md", self.best_markdown(tolerance)),
        ]


_SHORT = {
    "separation_weight": "w_sep",
    "separation_radius": "r_sep",
    "cohesion_weight": "w_coh",
    "cohesion_radius": "r_coh",
    "alignment_weight": "w_ali",
    "path_weight": "w_path",
    "neighbour_jump": "jump",
    "max_action": "a_max",
}


def candidate_label(index: int) -> str:
    """The table label of candidate `index` (`c000` is the defaults)."""
    return f"c{index:03d}"


def with_cost(table: SweepTable, objective: Objective) -> SweepTable:
    """A copy of a sweep table with a `cost` metric: per seed from
    [`Objective`][flockzoo.evaluation.tuning.Objective], per cell the mean and 95% t-interval over
    seeds, like every other metric."""
    seed_rows = [{**r, COST: objective.cost(r)} for r in table.seed_rows]
    rows = []
    for row in table.rows:
        key = (row["policy"], row["scenario"], row["n_agents"])
        values = [r[COST] for r in seed_rows if (r["policy"], r["scenario"], r["n_agents"]) == key]
        mean, half, _ = mean_ci95(values)
        rows.append({**row, COST: mean, f"{COST}_ci95": half})
    metrics = table.metrics if COST in table.metrics else (*table.metrics, COST)
    return SweepTable(rows, seed_rows, metrics)


def tune_boids(
    cases: Sequence[tuple[ScenarioSpec, int]],
    candidates: int = 32,
    seeds: Sequence[int] = (0, 1),
    episodes_per_seed: int = 4,
    max_cycles: int = 1000,
    *,
    space: SearchSpace | None = None,
    objective: Objective | None = None,
    search_seed: int = 0,
    num_envs: int | None = None,
    progress: bool = True,
    **options: Any,
) -> TuningResult:
    """Evaluate `candidates` boids settings on every case (module docstring).

    Args:
        cases: (scenario, n) pairs; scenario is a registered name, a GeoJSON/WKT file or a
            [`Scenario`][flockzoo.geometry.Scenario].
        candidates: settings to try, the defaults included (`space.sample`).
        seeds: search seeds (the same for every candidate and case).
        episodes_per_seed: parallel episodes per seed.
        max_cycles: episode length limit [steps].
        space: the ranges (default [`DEFAULT_RANGES`][flockzoo.evaluation.tuning.DEFAULT_RANGES]).
        objective: the cost (default [`Objective`][flockzoo.evaluation.tuning.Objective]).
        search_seed: seeds the random sample of settings.
        num_envs: parallel worlds per core (default `episodes_per_seed`).
        progress: a tqdm bar per case.
        **options: env options for every case, as in [`sweep`][flockzoo.evaluation.sweep].
    """
    if not cases:
        raise ValueError("tune_boids needs at least one (scenario, n) case")
    space = space or SearchSpace()
    objective = objective or Objective()
    params = space.sample(candidates, search_seed)
    labels = [candidate_label(i) for i in range(len(params))]
    factories = {
        label: policy_factory("boids", **dataclasses.asdict(p))
        for label, p in zip(labels, params, strict=True)
    }
    keys = [(scenario_label(s), int(n)) for s, n in cases]
    if len(set(keys)) != len(keys):
        raise ValueError(f"cases must be distinct, got {keys}")
    rows, seed_rows = [], []
    for scenario, n in cases:
        part = sweep_factories(
            _case_spec(scenario, n, seeds, episodes_per_seed, max_cycles, num_envs, progress,
                       options),
            factories,
        )  # fmt: skip
        rows += part.rows
        seed_rows += part.seed_rows
    table = with_cost(SweepTable(rows, seed_rows, METRICS), objective)
    costs = np.array([[table.cell(label, s, n)[COST] for s, n in keys] for label in labels])
    settings = {
        "seeds": [int(s) for s in seeds],
        "episodes_per_seed": episodes_per_seed,
        "max_cycles": max_cycles,
        "search_seed": search_seed,
        "num_envs": num_envs,
        "options": dict(options),
    }
    return TuningResult(params, keys, [s for s, _ in cases], table, costs, objective, space,
                        settings)  # fmt: skip


def compare(
    result: TuningResult,
    policies: Mapping[str, PolicyFactory | str] | None = None,
    seeds: Sequence[int] = (100, 101, 102),
    episodes_per_seed: int = 4,
    *,
    progress: bool = True,
) -> SweepTable:
    """Default, best-overall and per-case tuned boids, plus `policies`, on every case of the
    search, with fresh `seeds` (module docstring: the search seeds are biased).

    The env options and `max_cycles` are the search's. Rows are ordered case by case, then
    `DEFAULT_LABEL`, `OVERALL_LABEL`, [`TUNED_LABEL`][flockzoo.evaluation.tuning.TUNED_LABEL], then
    `policies`; the table has a `cost` column ([`with_cost`][flockzoo.evaluation.tuning.with_cost]).
    """
    extra = dict(policies or {})
    clash = {DEFAULT_LABEL, OVERALL_LABEL, TUNED_LABEL} & set(extra)
    if clash:
        raise ValueError(f"policy label(s) {sorted(clash)} are reserved by compare")
    if set(seeds) & set(result.settings.get("seeds", [])):
        raise ValueError(f"compare seeds {list(seeds)} overlap the search seeds")
    best, overall = result.best_per_case(), result.best_overall()
    options = dict(result.settings.get("options", {}))
    max_cycles = int(result.settings.get("max_cycles", 1000))
    rows, seed_rows = [], []
    for k, (spec, (_, n)) in enumerate(zip(result.specs, result.cases, strict=True)):
        chosen = {
            DEFAULT_LABEL: result.candidates[0],
            OVERALL_LABEL: result.candidates[overall],
            TUNED_LABEL: result.candidates[best[k]],
        }
        factories: dict[str, PolicyFactory | str] = {
            label: policy_factory("boids", **dataclasses.asdict(p)) for label, p in chosen.items()
        }
        factories.update(extra)
        part = sweep_factories(
            _case_spec(spec, n, seeds, episodes_per_seed, max_cycles,
                       result.settings.get("num_envs"), progress, options),
            resolve_factories(factories),
        )  # fmt: skip
        rows += part.rows
        seed_rows += part.seed_rows
    return with_cost(SweepTable(rows, seed_rows, METRICS), result.objective)


def _case_spec(
    scenario: ScenarioSpec,
    n: int,
    seeds: Sequence[int],
    episodes: int,
    max_cycles: int,
    num_envs: int | None,
    progress: bool,
    options: Mapping[str, Any],
) -> SweepSpec:
    """The sweep of one case (its policies are passed to it separately)."""
    return SweepSpec(
        policies=(), scenarios=(scenario,), agents=(int(n),), seeds=tuple(int(s) for s in seeds),  # type: ignore[arg-type]
        episodes=episodes, max_cycles=max_cycles, num_envs=num_envs, env_options=dict(options),
        plots=False, media=False, progress=progress,
    )  # fmt: skip


def suite_summary(table: SweepTable) -> list[dict[str, Any]]:
    """Per policy of a [`compare`][flockzoo.evaluation.tuning.compare] table, means over all its
    cases: the suite-level numbers a learned policy is judged on (mean navigation time over
    cases where it is defined, mean contacts, mean success, mean cost, and in how many cases the
    policy never succeeded)."""
    out = []
    for policy in dict.fromkeys(r["policy"] for r in table.rows):
        cells = [r for r in table.rows if r["policy"] == policy]
        times = [r["navigation_time"] for r in cells if math.isfinite(r["navigation_time"])]
        out.append(
            {
                "policy": policy,
                "cases": len(cells),
                "success_rate": float(np.mean([r["success_rate"] for r in cells])),
                "navigation_time": float(np.mean(times)) if times else math.nan,
                "cases_without_success": len(cells) - len(times),
                "collisions_per_robot_minute": float(
                    np.mean([r["collisions_per_robot_minute"] for r in cells])
                ),
                COST: float(np.mean([r[COST] for r in cells])),
            }
        )
    return out


def suite_markdown(table: SweepTable) -> str:
    """[`suite_summary`][flockzoo.evaluation.tuning.suite_summary] as a markdown table."""
    lines = [
        "| policy | cases | mean success | mean time to goal [s] | cases with no success "
        "| mean contacts / robot / min | mean cost [s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in suite_summary(table):
        lines.append(
            f"| {r['policy']} | {r['cases']} | {r['success_rate']:.3f} | "
            f"{r['navigation_time']:.1f} | {r['cases_without_success']} | "
            f"{r['collisions_per_robot_minute']:.2f} | {r[COST]:.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot_best_params(result: TuningResult, path: str | os.PathLike[str]) -> Path:
    """One PNG: for each searched parameter (x), where each case's best value sits in its
    search range (y, 0 = low end); the defaults and the best-overall setting as lines.

    Why this picture: if the best settings of different cases scatter over the whole range,
    one hand-tuned setting cannot be best everywhere (the paper's manual-tuning argument); if
    they cluster, it can.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(result.space.ranges)
    fig = Figure(figsize=(7.5, 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(len(names))
    scenarios = list(dict.fromkeys(s for s, _ in result.cases))
    sizes = sorted({n for _, n in result.cases})
    markers = "osD^v<>p"
    best = result.best_per_case()
    for k, (scenario, n) in enumerate(result.cases):
        pos = result.space.position(result.candidates[best[k]])
        j = scenarios.index(scenario)
        jitter = (j - (len(scenarios) - 1) / 2) * 0.07
        ax.scatter(
            x + jitter,
            [pos[name] for name in names],
            color=f"C{j % 10}",
            marker=markers[sizes.index(n) % len(markers)],
            s=28,
            label=f"{scenario} n={n}",
            zorder=3,
        )
    for index, style, label in (
        (0, "k--", "defaults"),
        (result.best_overall(), "k-", "best overall"),
    ):
        pos = result.space.position(result.candidates[index])
        ax.plot(x, [pos[name] for name in names], style, lw=1.2, label=label, zorder=2)
    ticks = [f"{_SHORT.get(n, n)}\n[{lo:g}, {hi:g}]" for n, (lo, hi) in result.space.ranges.items()]
    ax.set_xticks(x, ticks)
    ax.set_ylim(-0.05, 1.05)
    ax.set_yticks(np.linspace(0.0, 1.0, 5))  # the headroom above 1 holds the legend, not data
    ax.set_ylabel("position in search range")
    ax.set_title("best boids setting per case")
    ax.grid(axis="y", alpha=0.3)
    fit_labels(fig)
    legend_in_headroom(ax, fontsize="x-small")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    return out


@dataclass
class TuneReport:
    """What [`run_tuning`][flockzoo.evaluation.tuning.run_tuning] computed and the files it
    wrote."""

    spec: TuneSpec
    result: TuningResult
    table: SweepTable | None
    """The held-out comparison (None when `spec.confirm_seeds` is empty)."""
    out: Path
    files: list[Path] = field(default_factory=list)
    wall_s: dict[str, float] = field(default_factory=dict)
    """Seconds spent in the search and in the comparison."""

    def summary(self) -> str:
        """best.md, then suite.md (when there is a comparison) and the timings."""
        parts = [self.result.best_markdown(self.spec.tolerance)]
        if self.table is not None:
            parts.append(suite_markdown(self.table))
        parts.append(
            f"search {self.wall_s['search']:.0f} s, compare {self.wall_s['compare']:.0f} s; "
            f"wrote {len(self.files)} files under {self.out}"
        )
        return "\n".join(parts)


def run_tuning(
    spec: TuneSpec, policies: Mapping[str, PolicyFactory | str] | None = None
) -> TuneReport:
    """`flockzoo tune`: [`tune_boids`][flockzoo.evaluation.tuning.tune_boids] over `spec.all_cases`,
    then (with confirm seeds) [`compare`][flockzoo.evaluation.tuning.compare] against the spec's
    checkpoints and `policies` on fresh seeds, and the files under `spec.out`.

    Files: candidates.csv, search.csv, search_seeds.csv, best.csv, best.md (the search);
    table.csv, seeds.csv, table.md, suite.md (the comparison); plots/ (bar charts and
    best_params.png, with `spec.plots`); tune.json (the spec under "spec", so
    `flockzoo tune --config tune.json` runs it again, plus the settings and wall times).
    """
    space = SearchSpace({**DEFAULT_RANGES, **dict(spec.ranges)})
    objective = Objective(spec.failure_time, spec.collision_weight)
    extra: dict[str, PolicyFactory | str] = {
        label: checkpoint_factory(path) for label, path in spec.checkpoints.items()
    }
    for label, factory in (policies or {}).items():
        if label in extra:
            raise ValueError(f"policy label {label!r} is given twice (spec and policies)")
        extra[label] = factory
    out = Path(spec.out)
    start = time.perf_counter()
    result = tune_boids(
        spec.all_cases, spec.candidates, spec.seeds, spec.episodes, spec.max_cycles,
        space=space, objective=objective, search_seed=spec.search_seed,
        num_envs=spec.num_envs, progress=spec.progress, **dict(spec.env_options),
    )  # fmt: skip
    wall = {"search": time.perf_counter() - start, "compare": 0.0}
    files = result.write(out, spec.tolerance)
    table = None
    if spec.confirm_seeds:
        start = time.perf_counter()
        table = compare(result, extra, spec.confirm_seeds, spec.episodes, progress=spec.progress)
        wall["compare"] = time.perf_counter() - start
        title = (f"held-out seeds {list(spec.confirm_seeds)} x {spec.episodes} episodes; "
                 f"max_cycles {spec.max_cycles}")  # fmt: skip
        files += [
            table.to_csv(out / "table.csv"),
            table.seeds_to_csv(out / "seeds.csv"),
            table.write_markdown(out / "table.md", title=title),
            _write_text(out / "suite.md", suite_markdown(table)),
        ]
        if spec.plots:
            from flockzoo.evaluation.plots import bar_charts

            metrics = ("cost", "navigation_time", "success_rate", "collisions_per_robot_minute")
            files += bar_charts(table, out / "plots", metrics)
    if spec.plots:
        files.append(plot_best_params(result, out / "plots" / "best_params.png"))
    meta = {
        "spec": to_json_dict(spec),
        "cases": [list(c) for c in result.cases],
        "candidates": spec.candidates,
        "search_seeds": list(spec.seeds),
        "confirm_seeds": list(spec.confirm_seeds),
        "episodes_per_seed": spec.episodes,
        "max_cycles": spec.max_cycles,
        "search_seed": spec.search_seed,
        "ranges": {k: list(v) for k, v in space.ranges.items()},
        "objective": dataclasses.asdict(objective),
        "checkpoints": dict(spec.checkpoints),
        "env_options": dict(spec.env_options),
        "wall_s": {k: round(v, 1) for k, v in wall.items()},
    }
    files.append(_write_text(out / "tune.json", json.dumps(meta, indent=2) + "\n"))
    return TuneReport(spec, result, table, out, files, wall)


def _write_rows(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]) if rows else [])
        writer.writeheader()
        writer.writerows(rows)
    return path


def _write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


__all__ = [
    "COST",
    "DEFAULT_LABEL",
    "DEFAULT_RANGES",
    "OVERALL_LABEL",
    "TUNED_LABEL",
    "Case",
    "Objective",
    "SearchSpace",
    "TuneReport",
    "TuningResult",
    "candidate_label",
    "compare",
    "plot_best_params",
    "run_tuning",
    "suite_markdown",
    "suite_summary",
    "tune_boids",
    "with_cost",
]
