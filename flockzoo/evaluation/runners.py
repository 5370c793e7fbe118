"""One policy, one world setting: `flockzoo evaluate`
([`run_evaluation`][flockzoo.evaluation.runners.run_evaluation]) and `flockzoo render`
([`run_render`][flockzoo.evaluation.runners.run_render]), each taking its spec.

The policy is a trained actor (`spec.checkpoint`: its run's population, scenario and env
options are the defaults) or a scripted controller (`spec.policy`, default path).
"""

from __future__ import annotations

import csv
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from flockzoo._threads import torch_threads
from flockzoo.evaluation.episodes import EvalResult, evaluate, format_table
from flockzoo.policy import Policy
from flockzoo.scenarios import fixed_map_options
from flockzoo.specs import EvalSpec, RenderSpec

if TYPE_CHECKING:
    from flockzoo.training.config import TrainConfig


def load_checkpoint_source(
    spec: EvalSpec | RenderSpec, report: Callable[[str], object] | None = None
) -> tuple[TrainConfig, Policy] | None:
    """(run config, policy) of the spec's checkpoint, read once (checksum, weights-only load),
    or None without one; `env_args` and `spec_policy` take it so that a command does not
    read the file twice. `report` is called with what was loaded (file, epoch, critic)."""
    if not spec.checkpoint:
        return None
    from flockzoo.training.sources import load_source

    return load_source(spec.checkpoint, report=report)


MAP_OPTIONS = ("map_seeds", "scenario_seed")
"""A checkpoint's env options that say which maps its own evaluation runs on (held-out maps
of its training family); they apply unless the spec gives them."""


def env_args(
    spec: EvalSpec | RenderSpec, loaded: tuple[TrainConfig, Policy] | None
) -> dict[str, Any]:
    """n_agents, scenario and env options of the episodes: the spec's `env_options`, and from
    the checkpoint (`loaded`, as `load_checkpoint_source` returned it) its population and
    scenario unless the spec gives them, its map options, and its observation and action
    interface (`flockzoo.config.POLICY_INTERFACE`), never its training-only reward options.

    Raises:
        ValueError: the spec's env_options change the checkpoint's interface (the actor
            would read observations it was not trained on).
    """
    from flockzoo.config import POLICY_INTERFACE

    agents, scenario = spec.agents, spec.scenario
    options: dict[str, Any] = dict(spec.env_options)
    if loaded is not None:
        saved = loaded[0]
        agents = agents or saved.agents
        scenario = scenario or saved.scenario
        trained = saved.eval_flock_options()
        for key in MAP_OPTIONS:
            if key in trained:
                options.setdefault(key, trained[key])
        for key in POLICY_INTERFACE:
            if key not in trained:
                continue
            if key in options and options[key] != trained[key]:
                raise ValueError(
                    f"env option {key}={options[key]!r} differs from the checkpoint's "
                    f"{trained[key]!r}: its actor reads the observation it was trained on"
                )
            options[key] = trained[key]
        options = fixed_map_options(scenario, options)
    return {"n_agents": agents or 9, "scenario": scenario or "open", **options}


def spec_policy(
    spec: EvalSpec | RenderSpec, sensing: Any, loaded: tuple[TrainConfig, Policy] | None
) -> tuple[str, Policy]:
    """(name, policy(obs, state)) of the spec's checkpoint (`loaded`, as
    `load_checkpoint_source` returned it) or scripted policy."""
    from flockzoo.baselines import make_policy

    if loaded is not None:
        return f"checkpoint {spec.checkpoint}", loaded[1]
    name = spec.policy or "path"
    return name, make_policy(name, sensing, seed=spec.seed)


@dataclass
class EvalReport:
    """What [`run_evaluation`][flockzoo.evaluation.runners.run_evaluation] measured."""

    name: str
    env: dict[str, Any]
    result: EvalResult
    files: list[Path] = field(default_factory=list)
    loaded: list[str] = field(default_factory=list)
    """What was loaded: `loaded FILE: epoch E, critic C` for a checkpoint."""

    def summary(self) -> str:
        """What was loaded, the metrics table (markdown) and the files written."""
        title = f"{self.name} on {self.env['scenario']}, n={self.env['n_agents']}"
        version = self.env.get("version", 1)
        lines = [*self.loaded, format_table(self.result.summary(), title)]
        lines.append(
            f"reward / return: the team reward of flock_v{version} as evaluated (env options "
            f"{ {k: v for k, v in self.env.items() if k not in ('n_agents', 'scenario')} })"
        )
        lines += [f"wrote {path}" for path in self.files]
        return "\n".join(lines)


def run_evaluation(spec: EvalSpec) -> EvalReport:
    """`spec.episodes` parallel episodes; the per-episode records go to `spec.out` (CSV)
    when it is given."""
    from flockzoo.config import FlockConfig

    said: list[str] = []
    loaded = load_checkpoint_source(spec, report=said.append)
    args = env_args(spec, loaded)
    known = FlockConfig.field_names()
    config = FlockConfig.from_options({k: v for k, v in args.items() if k in known})
    name, policy = spec_policy(spec, config, loaded)
    with torch_threads(spec.threads):
        result = evaluate(
            policy, episodes=spec.episodes, seed=spec.seed, max_cycles=spec.max_cycles, **args
        )
    report = EvalReport(name, args, result, loaded=said)
    if spec.out:
        out = Path(spec.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(result.records[0]))
            writer.writeheader()
            writer.writerows(result.records)
        report.files.append(out)
    return report


@dataclass
class RenderReport:
    """What [`run_render`][flockzoo.evaluation.runners.run_render] recorded."""

    spec: RenderSpec
    name: str
    env: dict[str, Any]
    rows: list[dict[str, float]]
    """One row per step: step, mean reward and every info metric of the world."""
    wall_s: float
    files: list[Path] = field(default_factory=list)

    def summary(self) -> str:
        """Policy, steps and speed, final and mean value of each metric, the files."""
        rows, last = self.rows, self.rows[-1]
        lines = [
            f"policy={self.name} scenario={self.env['scenario']} "
            f"agents={self.env['n_agents']} seed={self.spec.seed}",
            f"steps={len(rows)} wall={self.wall_s:.2f}s ({len(rows) / self.wall_s:.0f} steps/s)",
            f"{'metric':<20}{'final':>12}{'mean':>12}",
        ]
        keys = [k for k in last if k not in ("step", "goal_reached", "time")]
        for key in keys:
            mean = float(np.mean([r[key] for r in rows]))
            lines.append(f"{key:<20}{last[key]:>12.3f}{mean:>12.3f}")
        lines.append(f"goal_reached={bool(last['goal_reached'])} time={last['time']:.1f}s")
        lines.append("wrote " + " and ".join(str(p) for p in self.files))
        return "\n".join(lines)


def _show_bar(progress: bool) -> bool:
    """Whether to draw a progress bar: asked for, and its stream (stderr) is a terminal, so a
    log file does not fill with redrawn bars."""
    return progress and sys.stderr.isatty()


def run_render(spec: RenderSpec) -> RenderReport:
    """One episode in a single-world core, a frame every `spec.frame_every` steps (and the
    last) -> `spec.out` (GIF, or MP4 by suffix) and its per-step metrics beside it (.csv).
    Every frame carries the key strip: the simulation clock, a scale bar and the legend."""
    from tqdm import tqdm

    from flockzoo.batched import BatchedFlock
    from flockzoo.render import check_video_path, render_frame, save_video

    out = check_video_path(spec.out)  # before anything is simulated
    loaded = load_checkpoint_source(spec)
    args = env_args(spec, loaded)
    core = BatchedFlock(num_envs=1, max_cycles=spec.max_cycles, **args)
    name, policy = spec_policy(spec, core.config, loaded)
    obs = core.reset(seed=spec.seed)
    out.parent.mkdir(parents=True, exist_ok=True)

    def frame(clock: float) -> np.ndarray:
        return render_frame(
            core.scenario,
            core.world.poses[0].double().numpy(),
            core.config.robot_radius,
            field=core.field if core.config.render_field else None,
            legend=True,
            clock=clock,
        )

    frames = [frame(0.0)]
    rows: list[dict[str, float]] = []
    start = time.perf_counter()
    with (
        torch.no_grad(),
        tqdm(
            total=spec.max_cycles, desc="render", unit="step", disable=not _show_bar(spec.progress)
        ) as bar,
    ):
        while True:
            result = core.step(policy(obs, core.state()))
            obs = result.obs
            info = {k: float(v[0]) for k, v in result.info.items()}
            rows.append({"step": len(rows) + 1, "reward": float(result.reward.mean()), **info})
            done = bool(result.terminated[0] | result.truncated[0])
            if len(rows) % spec.frame_every == 0 or done:
                frames.append(frame(len(rows) * core.config.dt))
            bar.update(1)
            if done:
                bar.total = len(rows)  # the episode's length: it may end before max_cycles
                bar.refresh()
                break
    elapsed = time.perf_counter() - start
    video = save_video(frames, out, fps=spec.fps)
    metrics_path = out.with_suffix(".csv")
    with open(metrics_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return RenderReport(spec, name, args, rows, elapsed, [Path(video), metrics_path])
