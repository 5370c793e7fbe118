"""A sweep written to a folder: tables, bar charts, trajectory images and GIFs.

Layout of ``out/`` (what ``flockzoo sweep`` produces)::

    table.csv, table.md        one row per (policy, scenario, n): means and 95% CIs over seeds
    seeds.csv                  the per-seed values the table was reduced from
    sweep.json                 the arguments, for reproducing the run
    plots/<metric>.png         bar chart per metric (cells on x, a bar per policy)
    trajectories/<policy>_<scenario>_n<n>.png   one episode (first seed) with robot trails
    gifs/<policy>.gif          that episode animated, on the first scenario and population size
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flockzoo.batched import BatchedFlock
from flockzoo.evaluation.sweep import (
    PolicyFactory,
    ScenarioSpec,
    resolve_factories,
    scenario_label,
    split_options,
    sweep,
)
from flockzoo.evaluation.table import SweepTable


@dataclass
class SweepReport:
    """What :func:`run_sweep` computed and the files it wrote."""

    table: SweepTable
    out: Path
    files: list[Path] = field(default_factory=list)


def run_sweep(
    out: str | os.PathLike[str],
    policies: Mapping[str, PolicyFactory | str],
    scenarios: Sequence[ScenarioSpec] = ("open",),
    population_sizes: Sequence[int] = (9,),
    seeds: Sequence[int] = (0, 1, 2),
    episodes_per_seed: int = 4,
    max_cycles: int = 1000,
    *,
    num_envs: int | None = None,
    plots: bool = True,
    media: bool = True,
    gif_every: int = 5,
    progress: bool = True,
    ray_address: str | None = None,
    **options: Any,
) -> SweepReport:
    """:func:`~flockzoo.evaluation.sweep.sweep`, then write everything under ``out``.

    ``plots`` writes the bar charts, ``media`` the trajectory images and GIFs (one extra
    episode per policy x scenario x n at the first seed, in a single-world core).
    ``ray_address`` runs the sweep's cells on Ray (:mod:`flockzoo.evaluation.distributed`);
    figures and media are drawn here.
    """
    factories = resolve_factories(policies)
    table = sweep(
        factories,
        scenarios,
        population_sizes,
        seeds,
        episodes_per_seed,
        max_cycles,
        num_envs=num_envs,
        progress=progress,
        ray_address=ray_address,
        **options,
    )
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    report = SweepReport(table, root)
    labels = [scenario_label(s) for s in scenarios]
    title = (
        f"{', '.join(factories)} on {', '.join(labels)}; n = "
        f"{', '.join(map(str, population_sizes))}; seeds {list(seeds)} x {episodes_per_seed} "
        f"episodes; max_cycles {max_cycles}"
    )
    report.files += [
        table.to_csv(root / "table.csv"),
        table.seeds_to_csv(root / "seeds.csv"),
        table.write_markdown(root / "table.md", title=title),
        _write_args(root / "sweep.json", factories, labels, population_sizes, seeds,
                    episodes_per_seed, max_cycles, options),
    ]  # fmt: skip
    if plots:
        from flockzoo.evaluation.plots import bar_charts

        report.files += bar_charts(table, root / "plots")
    if media:
        report.files += _write_media(
            root, factories, scenarios, labels, population_sizes, seeds[0], max_cycles,
            gif_every, progress, options,
        )  # fmt: skip
    return report


def _write_args(
    path: Path,
    factories: Mapping[str, PolicyFactory],
    labels: Sequence[str],
    population_sizes: Sequence[int],
    seeds: Sequence[int],
    episodes_per_seed: int,
    max_cycles: int,
    options: Mapping[str, Any],
) -> Path:
    config, _ = split_options(options, max_cycles)
    params = {}
    for name, factory in factories.items():
        policy = factory(config, int(seeds[0]))
        params[name] = getattr(policy, "params", None)
    args = {
        "policies": params,
        "scenarios": list(labels),
        "population_sizes": [int(n) for n in population_sizes],
        "seeds": [int(s) for s in seeds],
        "episodes_per_seed": episodes_per_seed,
        "max_cycles": max_cycles,
        "options": {k: v if isinstance(v, (int, float, str, bool)) else repr(v)
                    for k, v in options.items()},
    }  # fmt: skip
    path.write_text(json.dumps(args, indent=2) + "\n", encoding="utf-8")
    return path


def _write_media(
    root: Path,
    factories: Mapping[str, PolicyFactory],
    scenarios: Sequence[ScenarioSpec],
    labels: Sequence[str],
    population_sizes: Sequence[int],
    seed: int,
    max_cycles: int,
    gif_every: int,
    progress: bool,
    options: Mapping[str, Any],
) -> list[Path]:
    """Trajectory PNG per (policy, scenario, n); GIF per policy on the first (scenario, n)."""
    from tqdm.auto import tqdm

    from flockzoo.evaluation.plots import episode_frames, record_episode, save_png, trajectory_image
    from flockzoo.render import save_gif

    config, core_options = split_options(options, max_cycles)
    files = []
    cells = list(itertools.product(zip(scenarios, labels, strict=True), population_sizes))
    total = len(cells) * len(factories)
    with tqdm(total=total, desc="media", unit="episode", disable=not progress) as bar:
        for index, ((scenario, label), n) in enumerate(cells):
            core = BatchedFlock(
                num_envs=1, n_agents=int(n), scenario=scenario, config=config, **core_options
            )
            for name, factory in factories.items():
                episode = record_episode(core, factory(core.config, int(seed)), int(seed))
                stem = f"{_safe(name)}_{_safe(label)}_n{int(n)}"
                files.append(
                    save_png(trajectory_image(core, episode), root / "trajectories" / f"{stem}.png")
                )
                if index == 0:
                    frames = episode_frames(core, episode, every=gif_every)
                    files.append(save_gif(frames, root / "gifs" / f"{_safe(name)}.gif"))
                bar.update(1)
    return files


def _safe(text: str) -> str:
    """A file-name-safe version of a label."""
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)
