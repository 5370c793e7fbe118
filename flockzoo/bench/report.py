"""`flockzoo bench`: a [`BenchSpec`][flockzoo.specs.BenchSpec] -> a folder of scores.

The folder holds `tasks/<task>.json` (every episode of one task, written as soon as the task
is done: a rerun into the folder skips it), `scores.csv` (one row per task and the IQM row),
`scores.json` (the spec, the tasks' definitions, every row and episode, the references) and
`scores.png` (score per task with 95 % intervals, the references beside, and the score
distributions).
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flockzoo._threads import SCORING_THREADS, torch_threads
from flockzoo.bench.references import headroom, load_references, reference_rows
from flockzoo.bench.references import reference_scores as stored_reference_scores
from flockzoo.bench.scoring import TaskResult, run_task, score_matrix
from flockzoo.bench.tasks import NO_LEARNING_HEADROOM, TASKS, get_task, task_names
from flockzoo.config import FlockConfig
from flockzoo.figures import fit_labels, legend_in_headroom
from flockzoo.policy import Policy, PolicyFactory
from flockzoo.specs import BenchSpec, to_json_dict

CSV_COLUMNS = (
    "task",
    "score",
    "score_low",
    "score_high",
    "success",
    "time_to_goal",
    "time_bound",
    "contacts_per_robot_min",
)
"""The columns of scores.csv, in order (the last row is the IQM across tasks)."""

LOOKAHEAD_DEFAULT = 4.0
"""`path_lookahead` [m] given to `lookahead_boids` when the spec sets none."""


def list_tasks() -> str:
    """One line per task: name, description, n, and the headroom the references leave."""
    width = max(len(name) for name in TASKS)
    lines = []
    for name, task in TASKS.items():
        room = headroom(name)
        note = "; headroom not measured"
        if math.isfinite(room):
            note = f"; headroom {100 * room:.0f} %"
            if room < NO_LEARNING_HEADROOM:
                note += ": does not need learning"
        lines.append(f"{name:<{width}}  {task.description} (n = {task.n_agents}{note})")
    return "\n".join(lines)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "w") as out:
            out.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def policy_source(
    spec: BenchSpec,
) -> tuple[str, PolicyFactory, dict[str, Any], dict[str, Any]]:
    """(label, factory(config, seed), interface options, source description) of the spec's
    scripted policy or checkpoint."""
    from flockzoo.config import POLICY_INTERFACE

    if spec.policy is None and spec.checkpoint is None:
        raise ValueError("flockzoo bench: give --policy NAME or --checkpoint SRC, or --list")
    interface = dict(spec.env_options)
    other = sorted(set(interface) - set(POLICY_INTERFACE))
    if other:
        raise ValueError(
            f"--env-option {other}: a benchmark task's options are fixed; only a policy's "
            f"interface options {list(POLICY_INTERFACE)} may be given"
        )
    if spec.policy is not None:
        from flockzoo.baselines import make_policy

        name = spec.policy
        if name == "lookahead_boids":
            interface.setdefault("path_lookahead", LOOKAHEAD_DEFAULT)

        def scripted(config: FlockConfig, seed: int) -> Policy:
            return make_policy(name, config, seed=seed)

        return spec.label or name, scripted, interface, {"policy": name}
    from flockzoo.training.sources import load_source

    assert spec.checkpoint is not None
    saved, policy = load_source(spec.checkpoint)
    trained = saved.eval_flock_options()
    for key in POLICY_INTERFACE:
        if key not in trained:
            continue
        if key in interface and interface[key] != trained[key]:
            raise ValueError(
                f"env option {key}={interface[key]!r} differs from the checkpoint's "
                f"{trained[key]!r}: its actor reads the observation it was trained on"
            )
        interface[key] = trained[key]

    def trained_policy(config: FlockConfig, seed: int) -> Policy:
        return policy

    source = {
        "checkpoint": spec.checkpoint,
        "trained_on": {"scenario": saved.scenario, "agents": saved.agents,
                       "version": trained.get("version", 1)},
    }  # fmt: skip
    return spec.label or spec.checkpoint, trained_policy, interface, source


def _identity(
    spec: BenchSpec, task: str, label: str, interface: dict[str, Any], source: dict[str, Any]
) -> dict[str, Any]:
    """What a stored task result must match to be reused by a rerun."""
    return {
        "task": get_task(task).to_dict(),
        "label": label,
        "source": source,
        "interface": interface,
        "episodes": spec.episodes,
        "seeds": list(spec.seeds),
        "threads": spec.threads,
    }


ADDED_LATER = {"threads": SCORING_THREADS}
"""Identity fields newer than some stored results, and the value those results read as (the
thread count was not pinned before: such results were scored at torch's own count and are
read as scored at the default one)."""


def _stored(path: Path, identity: dict[str, Any]) -> TaskResult | None:
    """The task result in `path` if it was made with `identity`; an error if it differs."""
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    saved = {k: data.get(k, ADDED_LATER.get(k)) for k in identity}
    if json.loads(json.dumps(identity)) != saved:
        differ = sorted(k for k in identity if json.loads(json.dumps(identity[k])) != saved[k])
        raise ValueError(
            f"{path} was scored with other {differ}; give another --out (or delete the "
            "file) to score this policy"
        )
    return TaskResult(data["task"]["name"], _records(data))


@dataclass
class BenchReport:
    """What [`run_bench`][flockzoo.bench.run_bench] scored and wrote."""

    label: str
    results: list[TaskResult]
    rows: list[dict[str, Any]]
    """scores.csv's rows (the tasks, then the IQM row)."""
    out: Path
    reused: list[str] = field(default_factory=list)
    """Tasks read back from the folder instead of run."""
    files: list[Path] = field(default_factory=list)

    def summary(self) -> str:
        """The table as markdown, the reused tasks and the files."""
        head = (
            "| task | score [95 % CI] | success | time to goal [s] | bound [s] "
            "| contacts/robot-min |"
        )
        lines = [f"{self.label} on the flockzoo benchmark", head, "|---|---|---:|---:|---:|---:|"]
        for row in self.rows:
            lines.append(
                f"| {row['task']} | {row['score']:.3f} [{row['score_low']:.3f}, "
                f"{row['score_high']:.3f}] | {row['success']:.2f} | {row['time_to_goal']:.1f} | "
                f"{row['time_bound']:.1f} | {row['contacts_per_robot_min']:.2f} |"
            )
        if self.reused:
            lines.append(f"read back from {self.out}: {', '.join(self.reused)}")
        lines.append("wrote " + ", ".join(str(p) for p in self.files))
        return "\n".join(lines)


def run_bench(spec: BenchSpec) -> BenchReport:
    """Score the spec's policy on its tasks into `spec.out` (tasks already there are read
    back, not rerun), then write scores.csv, scores.json and scores.png."""
    from tqdm import tqdm

    from flockzoo.bench.scoring import Scores, rliable

    rliable()  # the statistics' dependency, checked before any episode runs
    names = list(spec.tasks) or task_names()
    tasks = [get_task(n) for n in names]
    label, factory, interface, source = policy_source(spec)
    out = Path(spec.out)
    results: list[TaskResult] = []
    reused: list[str] = []
    todo: list[tuple[str, Path, dict[str, Any]]] = []
    for task in tasks:
        path = out / "tasks" / f"{task.name}.json"
        identity = _identity(spec, task.name, label, interface, source)
        stored = _stored(path, identity)
        if stored is not None:
            reused.append(task.name)
        todo.append((task.name, path, identity))
    done = {name for name in reused}
    total = len(spec.seeds) * spec.episodes * (len(tasks) - len(done))
    with tqdm(total=total, desc=f"bench {label}", unit="ep", disable=not spec.progress) as bar:
        for name, path, identity in todo:
            if name in done:
                data = json.loads(path.read_text())
                results.append(TaskResult(name, _records(data)))
                continue
            bar.set_postfix_str(name)
            with torch_threads(spec.threads):
                result = run_task(name, factory, spec.episodes, spec.seeds, interface, bar.update)
            payload = finite_json({**identity, "records": result.episodes})
            _write_atomic(path, json.dumps(payload, allow_nan=False))
            results.append(result)
    rows = Scores(results).table()
    report = BenchReport(label, results, rows, out, reused)
    csv_path = out / "scores.csv"
    with open(csv_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    json_path = out / "scores.json"
    payload = {
        "spec": to_json_dict(spec),
        "label": label,
        "source": source,
        "interface": interface,
        "tasks": {t.name: t.to_dict() for t in tasks},
        "rows": rows,
        "records": {r.task: r.episodes for r in results},
        "references": {t.name: reference_rows(t.name) for t in tasks},
        "references_command": load_references().get("command"),
    }
    _write_atomic(json_path, json.dumps(finite_json(payload), indent=1, allow_nan=False))
    report.files += [csv_path, json_path]
    if spec.plots:
        report.files.append(plot_scores(label, results, rows, out / "scores.png"))
    return report


def _records(data: dict[str, Any]) -> list[dict[str, float]]:
    """A stored task's episode records, null read back as NaN."""
    return [
        {k: math.nan if v is None else float(v) for k, v in record.items()}
        for record in data["records"]
    ]


def finite_json(value: Any) -> Any:
    """`value` with every NaN or infinite float as None (null: strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def plot_scores(
    label: str,
    results: list[TaskResult],
    rows: list[dict[str, Any]],
    path: Path,
    references: Callable[[str], dict[str, dict[str, float]]] = reference_rows,
) -> Path:
    """scores.png: per task, the policy's mean score with its 95 % interval and each
    reference's mean beside it; on the right, the score distributions (rliable performance
    profiles) of the policy and the references over these tasks. A bare Agg figure (pyplot's
    backend is left alone), labels fitted and legends above the data
    ([`flockzoo.figures`][flockzoo.figures])."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from flockzoo.bench.scoring import performance_profile

    tasks = [r.task for r in results]
    task_rows = rows[: len(tasks)]
    fig = Figure(figsize=(4 + 1.1 * len(tasks) + 4, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax, prof = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2, 1]})
    x = np.arange(len(tasks))
    labels = sorted({k for t in tasks for k in references(t)})
    shown = {ref: f"{ref} (reference)" if ref == label else ref for ref in labels}
    markers = "os^vDP*Xh<>"
    palette = colormaps["tab10"]
    for j, ref in enumerate(labels):
        values = [references(t).get(ref, {}).get("score", math.nan) for t in tasks]
        ax.plot(x + 0.12, values, markers[j % len(markers)], ms=4, alpha=0.7, label=shown[ref],
                color=palette(j % 10))  # fmt: skip
    mean = np.array([r["score"] for r in task_rows])
    low = mean - np.array([r["score_low"] for r in task_rows])
    high = np.array([r["score_high"] for r in task_rows]) - mean
    ax.errorbar(x - 0.12, mean, yerr=[low, high], fmt="o", color="black", capsize=3, label=label)
    ax.set_xticks(x, tasks, rotation=30, ha="right")
    ax.set_xlim(-0.5, len(tasks) - 0.5)
    ax.set_ylim(-0.02, 1.02)
    ax.set_yticks(np.linspace(0.0, 1.0, 6))  # the headroom above 1 holds the legend, not data
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_ylabel("score (1 = the physical bound)")
    ax.set_title("mean score per task, 95 % CI")
    score_dict = {label: score_matrix(results)}
    for ref in labels:
        per_task = [stored_reference_scores(t).get(ref) for t in tasks]
        if all(p for p in per_task):
            runs = min(len(p) for p in per_task if p)
            score_dict[shown[ref]] = np.stack([np.array(p[:runs]) for p in per_task if p], axis=1)
    taus = np.linspace(0.0, 1.0, 41)
    profiles, intervals = performance_profile(score_dict, taus)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rliable import plot_utils
    colors = {shown[name]: palette(i % 10) for i, name in enumerate(labels)}
    colors[label] = (0.0, 0.0, 0.0, 1.0)
    plot_utils.plot_performance_profiles(
        profiles, taus, performance_profile_cis=intervals, ax=prof, colors=colors,
        xlabel="score tau", ylabel="episodes with score > tau", labelsize="small",
        ticklabelsize="small",
    )  # fmt: skip
    prof.set_title("score distribution (all tasks)", fontsize="medium")
    fit_labels(fig)
    legend_in_headroom(ax, fontsize=7)
    legend_in_headroom(prof, fontsize=6)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
