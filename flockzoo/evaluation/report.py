"""A sweep written to a folder: tables, bar charts, trajectory images and GIFs.

Layout of `out/` (what `flockzoo sweep` produces):

```text
table.csv, table.md        one row per (policy, scenario, n): means and 95% CIs over seeds
seeds.csv                  the per-seed values the table was reduced from
sweep.json                 the spec (flockzoo sweep --config sweep.json reruns it) and
                           every policy's resolved parameters
plots/<metric>.png         bar chart per metric (cells on x, a bar per policy)
trajectories/<policy>_<scenario>_n<n>.png   one episode (first seed) with robot trails
gifs/<policy>.gif          that episode animated, on the first scenario and population size
```"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from flockzoo.batched import BatchedFlock
from flockzoo.evaluation.cells import cell_core
from flockzoo.evaluation.sweep import (
    scenario_label,
    spec_factories,
    split_options,
    sweep_factories,
    sweep_jobs,
)
from flockzoo.evaluation.table import SweepTable
from flockzoo.policy import PolicyFactory
from flockzoo.specs import SweepSpec, to_json_dict


@dataclass
class SweepReport:
    """What [`run_sweep`][flockzoo.evaluation.run_sweep] computed and the files it wrote."""

    table: SweepTable
    out: Path
    files: list[Path] = field(default_factory=list)


def run_sweep(
    spec: SweepSpec, policies: Mapping[str, PolicyFactory | str] | None = None
) -> SweepReport:
    """[`sweep`][flockzoo.evaluation.sweep.sweep], then write everything under `spec.out`.

    `spec.plots` writes the bar charts, `spec.media` the trajectory images and GIFs (one
    extra episode per policy x scenario x n at the first seed, in a single-world core).
    `spec.ray_address` runs the sweep's cells on Ray
    ([`flockzoo.evaluation.distributed`][flockzoo.evaluation.distributed]); figures and media are
    drawn here. `policies` adds label -> factory beside the spec's
    ([`spec_factories`][flockzoo.evaluation.sweep.spec_factories]).
    """
    factories = spec_factories(spec, policies)
    table = sweep_factories(spec, factories)
    root = Path(spec.out)
    root.mkdir(parents=True, exist_ok=True)
    report = SweepReport(table, root)
    labels = [scenario_label(s) for s in spec.scenarios]
    title = (
        f"{', '.join(factories)} on {', '.join(labels)}; n = "
        f"{', '.join(map(str, spec.agents))}; seeds {list(spec.seeds)} x {spec.episodes} "
        f"episodes; max_cycles {spec.max_cycles}"
    )
    report.files += [
        table.to_csv(root / "table.csv"),
        table.seeds_to_csv(root / "seeds.csv"),
        table.write_markdown(root / "table.md", title=title),
        _write_args(root / "sweep.json", spec, factories),
    ]
    if spec.plots:
        from flockzoo.evaluation.plots import bar_charts

        report.files += bar_charts(table, root / "plots")
    if spec.media:
        report.files += _write_media(root, spec, factories)
    return report


def _write_args(path: Path, spec: SweepSpec, factories: Mapping[str, PolicyFactory]) -> Path:
    """sweep.json: the spec (`flockzoo sweep --config sweep.json` runs it again) and every
    policy's resolved parameters."""
    config, _ = split_options(spec.env_options, spec.max_cycles)
    params = {}
    for name, factory in factories.items():
        policy = factory(config, int(spec.seeds[0]))
        params[name] = getattr(policy, "params", None)
    data = dict(to_json_dict(spec))
    data["scenarios"] = [
        s if isinstance(s, (str, os.PathLike)) else scenario_label(s) for s in spec.scenarios
    ]
    args = {
        "spec": data,
        "policies": params,
        "scenarios": [scenario_label(s) for s in spec.scenarios],
        "population_sizes": [int(n) for n in spec.agents],
        "seeds": [int(s) for s in spec.seeds],
        "episodes_per_seed": spec.episodes,
        "max_cycles": spec.max_cycles,
        "options": {k: v if isinstance(v, (int, float, str, bool)) else repr(v)
                    for k, v in spec.env_options.items()},
    }  # fmt: skip
    path.write_text(json.dumps(args, indent=2, default=str) + "\n", encoding="utf-8")
    return path


def _write_media(root: Path, spec: SweepSpec, factories: Mapping[str, PolicyFactory]) -> list[Path]:
    """Trajectory PNG per (policy, scenario, n); GIF per policy on the first (scenario, n)."""
    from tqdm.auto import tqdm

    from flockzoo.evaluation.plots import episode_frames, record_episode, save_png, trajectory_image
    from flockzoo.render import save_gif

    seed = int(spec.seeds[0])
    files = []
    jobs = sweep_jobs(spec)
    total = len(jobs) * len(factories)
    with tqdm(total=total, desc="media", unit="episode", disable=not spec.progress) as bar:
        for index, job in enumerate(jobs):
            _, label, n = job
            cores: dict[str, BatchedFlock] = {}
            for name, factory in factories.items():
                core = cell_core(spec, job, 1, factory, cores)
                episode = record_episode(core, factory(core.config, seed), seed)
                stem = f"{_safe(name)}_{_safe(label)}_n{int(n)}"
                files.append(
                    save_png(trajectory_image(core, episode), root / "trajectories" / f"{stem}.png")
                )
                if index == 0:
                    frames = episode_frames(core, episode, every=spec.gif_every)
                    files.append(save_gif(frames, root / "gifs" / f"{_safe(name)}.gif"))
                bar.update(1)
    return files


def _safe(text: str) -> str:
    """A file-name-safe version of a label."""
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)
