"""What the default recipe learns from, and what learning adds to boids: ablations on `bends`.

    python benchmarks/ablations.py --variant gains --seeds 0 1 2 --runs runs/ablations \
        [--out docs/runs/ablations_td3.json]
    python benchmarks/ablations.py --variant default --seeds 0 1 2 --runs runs/ablations
    python benchmarks/ablations.py --variant blind-field --seeds 0 1 2 --score-on u-turn
    python benchmarks/ablations.py --variant gains --algorithm ddpg --lr-actor 3e-4 \
        --out docs/runs/ablations.json   # the rows measured under the paper's DDPG

Each variant trains `flockzoo train`'s default recipe (TD3 with the actor's lr at 1e-4, the
centralized critic, γ = 0.999, the README quickstart budget of 4 epochs x 1,000 steps at n = 9
on the task's training maps) with one thing changed, and scores the run's best and last
checkpoints on the benchmark's held-out episodes of the task (8 episodes x evaluation seeds 0
and 1, those of the references), beside boids at its defaults, the strongest scripted reference
on `bends` and `u-turn`, on the same episodes. `--algorithm` and `--lr-actor` change the recipe
every variant is measured under (`docs/runs/ablations.json` holds the rows of DDPG at 3e-4,
measured before TD3 was the default, under the variants' own names).

* **default**: the default recipe unchanged: the row the others are read against, trained on
  the same seeds.
* **decentralized**, **team**: the default recipe with `--critic decentralized` (each robot's
  own observation and action, no state grid) or `--critic team` (the paper's one Q for the
  flock, from the team reward): what the centralized critic's grid and per-robot credit add.

* **gains**: the paper's framing, "each agent's action as a linear function dynamically
  adjusting the motion". The actor is boids at its defaults whose five gains (separation weight
  and radius, cohesion, alignment and path weights) each robot sets from its own observation,
  every step: `gain = default * span ** tanh(MLP(o))`, bounded within a factor `span` (2) of
  the default. The MLP's last layer starts at zero, so the untrained actor *is* boids; DDPG's
  gradient reaches the gains through the boids law (differentiable in the gains). If learning
  adds anything to the law, it shows as a faster flock than the law's own defaults.
* **gains-nstep**: the same actor with 50-step returns and 2,000 critic-only updates first, so
  the critic has the return's scale (the time to goal) before the actor follows it (`--n-step
  50 --actor-warmup-updates 2000`, 6 epochs).
* **gains-gamma0.95**: the gains actor with the critic's horizon held at 20 steps (γ 0.95)
  and reached early (τ 0.02), 6 epochs: whether a critic that has converged on the next two
  seconds still moves the law away from boids.
* **blind-field**: the default actor and critic with the navigation field's heading error
  (the observation's `heading_error_sin`, `heading_error_cos`) set to 0 in every observation
  they read: the robots see their LiDAR and their own speed only, and the centralized critic
  keeps the state grid. What the field in the observation is worth.

The actors of this script are experiments, not part of the package: they replace
`flockzoo.training.builders.make_actor` (and, for blind-field, `make_critic_module`) in this
process only, so the run folders train, checkpoint and load with the package's own code.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from flockzoo import flock_v1
from flockzoo._threads import SCORING_THREADS
from flockzoo.baselines import policy_factory
from flockzoo.baselines.boids import BoidsParams
from flockzoo.baselines.perception import (
    Sensing,
    clip_norm,
    neighbour_centroid,
    path_tangent,
    ranges,
    repulsion,
)
from flockzoo.bench import paired_difference, run_task
from flockzoo.bench.scoring import as_factory
from flockzoo.bench.tasks import get_task
from flockzoo.models import ACTION_KEY, OBS_KEY
from flockzoo.nets.actor import zero_output_mlp
from flockzoo.policy import PolicyFactory
from flockzoo.task import ObservationLayout
from flockzoo.training import builders
from flockzoo.training.config import TrainConfig
from flockzoo.training.loop import train
from flockzoo.training.policy import as_policy, load_actor

GAINS = ("separation_weight", "separation_radius", "cohesion_weight", "alignment_weight",
         "path_weight")  # fmt: skip
"""The boids gains the gains actor sets per robot (the radius of cohesion stays fixed: it only
selects neighbours, and has no gradient)."""

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {"actor": None, "epochs": 4, "config": {}},
    "decentralized": {"actor": None, "epochs": 4, "config": {"critic": "decentralized"}},
    "team": {"actor": None, "epochs": 4, "config": {"critic": "team"}},
    "gains": {"actor": "gains", "epochs": 4, "config": {}},
    "gains-nstep": {
        "actor": "gains",
        "epochs": 6,
        "config": {"n_step": 50, "actor_warmup_updates": 2000},
    },
    "blind-field": {"actor": "blind", "epochs": 4, "config": {}},
    "gains-gamma0.95": {"actor": "gains", "epochs": 6, "config": {"gamma": 0.95, "tau": 0.02}},
}
"""Each variant: the actor change (None: the package's own networks) and the TrainConfig fields
beside the default recipe."""


class GainsBoidsNet(nn.Module):
    """Boids at `base` with five gains set per robot by an MLP of its observation (module
    docstring): `gain = base * span ** tanh(MLP(o))`."""

    base_gains: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        hidden: Sequence[int] = (256, 256),
        span: float = 2.0,
        base: BoidsParams | None = None,
        sensing: Sensing | None = None,
    ) -> None:
        super().__init__()
        self.sensing = sensing or Sensing()
        self.base = base or BoidsParams()
        self.mlp = zero_output_mlp(obs_dim, hidden, len(GAINS))  # untrained: boids at `base`
        self.log_span = math.log(span)
        gains = torch.tensor([getattr(self.base, g) for g in GAINS])
        self.register_buffer("base_gains", gains, persistent=False)

    def gains(self, rows: torch.Tensor) -> torch.Tensor:
        """(N, obs_dim) -> (N, 5) gains, in the order of GAINS."""
        return self.base_gains.to(rows) * torch.exp(self.log_span * self.mlp(rows))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) -> (..., 2): boids' action with this robot's gains."""
        rows = obs.reshape(-1, obs.shape[-1])
        g = self.gains(rows)
        with torch.no_grad():  # what the robot perceives takes no gradient; only the gains do
            r = ranges(rows, self.sensing)
            tangent = path_tangent(rows, self.sensing)
            centroid, count = neighbour_centroid(
                r, self.sensing, self.base.cohesion_radius, self.base.neighbour_jump
            )
            share = (count / (count + 1.0)).unsqueeze(-1)
        steer = (
            g[:, 0:1] * repulsion(r, self.sensing, g[:, 1:2])
            + g[:, 2:3] * centroid / self.base.cohesion_radius
            + g[:, 3:4] * share * tangent
            + g[:, 4:5] * tangent
        )
        return clip_norm(steer, self.base.max_action).reshape(*obs.shape[:-1], 2)


class FieldBlind(nn.Module):
    """`inner` with the heading error entries of its observation inputs set to 0."""

    def __init__(self, inner: nn.Module, obs_positions: Sequence[int], drop: Sequence[int]):
        super().__init__()
        self.inner = inner
        self.obs_positions = tuple(obs_positions)
        self.drop = list(drop)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The inner module on the inputs, the observation ones blinded."""
        args = list(inputs)
        for i in self.obs_positions:
            blinded = args[i].clone()
            blinded[..., self.drop] = 0.0
            args[i] = blinded
        return self.inner(*args)


def field_blind(module: TensorDictModule, layout: ObservationLayout) -> TensorDictModule:
    """`module` reading observations without the field's heading error (FieldBlind)."""
    keys = [(k,) if isinstance(k, str) else tuple(k) for k in module.in_keys]
    positions = [i for i, k in enumerate(keys) if k == OBS_KEY]
    drop = [layout.heading_error_sin.start, layout.heading_error_cos.start]
    net = FieldBlind(module.module, positions, drop)
    return TensorDictModule(net, in_keys=module.in_keys, out_keys=module.out_keys)


def install(actor: str | None) -> None:
    """Make this process's trainer and checkpoint loader build the variant's networks (None:
    leave the package's own)."""
    if actor is None:
        return
    make_actor = builders.make_actor
    make_critic = builders.make_critic_module

    def layout(config: TrainConfig) -> ObservationLayout:
        return ObservationLayout.from_config(config.flock_config())

    def gains_actor(config: TrainConfig, obs_dim: int) -> TensorDictModule:
        sensing = Sensing.from_config(config.flock_config())
        net = GainsBoidsNet(obs_dim, tuple(config.actor_hidden), sensing=sensing)
        return TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[ACTION_KEY])

    def blind_actor(config: TrainConfig, obs_dim: int) -> TensorDictModule:
        return field_blind(make_actor(config, obs_dim), layout(config))

    def blind_critic(config: TrainConfig, *args: Any, **kwargs: Any) -> TensorDictModule:
        return field_blind(make_critic(config, *args, **kwargs), layout(config))

    if actor == "gains":
        builders.make_actor = gains_actor
    else:
        builders.make_actor = blind_actor
        builders.make_critic_module = blind_critic


def scored(factory: PolicyFactory, task: str) -> dict[str, Any]:
    """Score, success, time to goal, contacts and the per-episode scores of the policy
    `factory(config, seed)` builds on `task`'s held-out episodes (the references' 8 x
    evaluation seeds 0 and 1)."""
    result = run_task(task, factory, episodes=8, seeds=(0, 1))
    summary = {k: float(v) for k, v in result.summary().items()}
    summary["episode_scores"] = [float(e["score"]) for e in result.episodes]
    return summary


@torch.no_grad()
def mean_gains(net: GainsBoidsNet, task: str, steps: int = 300) -> list[float]:
    """Each gain's mean over the robots and the first `steps` steps of the first scored
    episode (the task's first held-out map, its first spawn), as a multiple of its default
    (1: the law as it is)."""
    t = get_task(task)
    kwargs = t.env_kwargs()
    if t.maps[0] is not None:
        kwargs["scenario_seed"] = t.maps[0]
    env = flock_v1.parallel_env(**kwargs)
    observations, _ = env.reset(seed=t.spawn_seed(0, 0))
    ratios = []
    for _ in range(steps):
        if not env.agents:
            break
        obs = torch.as_tensor(np.stack([observations[a] for a in env.agents]))
        ratios.append(net.gains(obs) / net.base_gains)
        action = net(obs).numpy()
        observations, *_ = env.step(dict(zip(env.agents, action, strict=True)))
    return [float(x) for x in torch.cat(ratios).mean(0)]


DEFAULT = TrainConfig()
"""The default recipe's algorithm and the actor's learning rate."""


def run_name(variant: str, task: str, algorithm: str, lr_actor: float) -> str:
    """The run folder's name under --runs (and the JSON key) of a variant measured under a
    recipe: the variant's own name for the default recipe on `bends`, the variant, the task,
    the algorithm and learning rate otherwise (cached folders keep their meaning)."""
    parts = [variant]
    if task != "bends":
        parts.append(task)
    if (algorithm, lr_actor) != (DEFAULT.algorithm, DEFAULT.lr_actor):
        parts.append(f"{algorithm}-lr{lr_actor:g}")
    return "-".join(parts)


RECIPE_FIELDS = ("algorithm", "lr_actor", "critic", "epochs", "n_step", "actor_warmup_updates",
                 "gamma", "tau")  # fmt: skip
"""The TrainConfig fields a cached run folder must share with the variant to be read back."""


def check_same_recipe(saved: dict[str, Any], config: TrainConfig, run: Path) -> None:
    """Refuse to read back a run folder trained with another recipe than `config`'s (e.g. one
    of the rows measured under DDPG, in a folder of the same name)."""
    differ = [f for f in RECIPE_FIELDS if f in saved and saved[f] != getattr(config, f)]
    if differ:
        found = ", ".join(f"{f}={saved[f]!r} (wanted {getattr(config, f)!r})" for f in differ)
        raise SystemExit(f"{run} was trained with another recipe: {found}; move it or use --runs")


def one_seed(
    variant: str,
    seed: int,
    runs: Path,
    task: str,
    base: dict[str, Any],
    algorithm: str = DEFAULT.algorithm,
    lr_actor: float = DEFAULT.lr_actor,
    also: dict[str, dict[str, Any]] | None = None,
) -> dict:
    """Train the variant's seed into RUNS/NAME/seedK (NAME: run_name) and score its best and
    last epochs on `task`, and on each task of `also` (task -> boids' scores there), held-out
    tasks of the same map family the run never trained for (`u-turn`: the U-turns among the
    held-out corridors)."""
    spec = VARIANTS[variant]
    run = runs / run_name(variant, task, algorithm, lr_actor) / f"seed{seed}"
    t = get_task(task)
    config = TrainConfig(
        agents=t.n_agents,
        scenario=t.scenario,
        max_cycles=t.max_cycles,
        env_options={"version": t.version, "map_seeds": "train"},
        epochs=spec["epochs"],
        steps_per_epoch=1000,
        seed=seed,
        out=str(run),
        progress=False,
        algorithm=algorithm,
        lr_actor=lr_actor,
        **spec["config"],
    )
    # a finished run folder is read back, not trained again (its wall time is its own), but
    # only if it was trained with this recipe: a folder of another one is refused
    saved = run / "config.json"
    if saved.is_file():
        check_same_recipe(json.loads(saved.read_text()), config, run)
    result = train(config, resume=run if saved.is_file() else None)
    out: dict[str, Any] = {"seed": seed, "wall_s": float(result.rows[-1]["wall_time"])}
    for which in ("best", "last"):
        _, actor = load_actor(f"{run}:{which}")  # the package's RUN:best / RUN:last
        row = against_boids(actor, task, base)
        if isinstance(actor.module, GainsBoidsNet):
            row["mean_gains"] = dict(zip(GAINS, mean_gains(actor.module, task), strict=True))
        if also:
            row["other_tasks"] = {k: against_boids(actor, k, b) for k, b in also.items()}
        out[which] = row
    return out


def against_boids(actor: TensorDictModule, task: str, base: dict[str, Any]) -> dict[str, Any]:
    """`actor`'s scores on `task` (scored) with its paired difference from boids' `base`."""
    row = scored(as_factory(as_policy(actor)), task)
    row["vs_boids"] = list(
        paired_difference({task: row["episode_scores"]}, {task: base["episode_scores"]})
    )
    return row


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--task", default="bends", help="the task whose training maps it trains on")
    parser.add_argument("--score-on", nargs="*", default=[], metavar="TASK",
                        help="more held-out tasks to score the runs on (e.g. u-turn)")  # fmt: skip
    parser.add_argument("--runs", type=Path, default=Path("runs/ablations"))
    parser.add_argument("--algorithm", choices=("td3", "ddpg"), default=DEFAULT.algorithm)
    parser.add_argument("--lr-actor", type=float, default=DEFAULT.lr_actor)
    parser.add_argument("--out", type=Path, help="JSON file to add this variant's rows to")
    args = parser.parse_args(argv)
    if get_task(args.task).min_route_ratio > 1.0:  # as benchmarks/leaderboard.py's check_task
        raise SystemExit(f"--task {args.task}: its training maps are filtered by route, which "
                         "map_seeds='train' does not apply; train on the family's own task "
                         f"(e.g. bends) and --score-on {args.task}")  # fmt: skip
    name = run_name(args.variant, args.task, args.algorithm, args.lr_actor)
    # one torch thread, as the trainer runs: the actors' float sums (and so the chaotic
    # episodes they steer) depend on the thread count, and a run read back is scored anew
    torch.set_num_threads(SCORING_THREADS)
    install(VARIANTS[args.variant]["actor"])
    base = scored(policy_factory("boids"), args.task)
    also = {k: scored(policy_factory("boids"), k) for k in args.score_on if k != args.task}
    rows = [
        one_seed(args.variant, s, args.runs, args.task, base, args.algorithm, args.lr_actor, also)
        for s in args.seeds
    ]
    print(f"boids (defaults): score {base['score']:.3f}, time {base['time_to_goal']:.1f} s")
    print(
        "| variant | seed | epoch | score | time [s] | contacts | vs boids [95 % CI] | wall [s] |"
    )
    print("|---|--:|---|--:|--:|--:|---|--:|")
    for task in (args.task, *also):
        for row in rows:
            for which in ("best", "last"):
                r = row[which] if task == args.task else row[which]["other_tasks"][task]
                d, wall = r["vs_boids"], row["wall_s"]
                print(f"| {name} ({task}) | {row['seed']} | {which} | {r['score']:.3f} | "
                      f"{r['time_to_goal']:.1f} | {r['contacts_per_robot_min']:.2f} | "
                      f"{d[0]:+.3f} [{d[1]:+.3f}, {d[2]:+.3f}] | {wall:.0f} |")  # fmt: skip
    if args.out is not None:
        data = json.loads(args.out.read_text()) if args.out.is_file() else {}
        command = " ".join(["python benchmarks/ablations.py", *(argv or sys.argv[1:])])
        for task, b in {args.task: base, **also}.items():
            data["boids" if task == "bends" else f"boids-{task}"] = b
        data[name] = {"command": command, "task": args.task, "algorithm": args.algorithm,
                      "lr_actor": args.lr_actor, "rows": rows}  # fmt: skip
        args.out.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
