"""Turn a run folder's trained actor into a shipped policy: weights (.npz) + card (.json).

Usage:

    python benchmarks/export_pretrained.py RUN_DIR NAME                  # into flockzoo/pretrained
    python benchmarks/export_pretrained.py /work/exp/local_s7 flock_n9 \\
        --summary "..." --measure 9:16 25:8 100:2
    python benchmarks/export_pretrained.py RUN_DIR:3 NAME --out /tmp/zoo  # epoch 3, elsewhere

`RUN_DIR` is any checkpoint source `flockzoo.training.policy.load_actor` accepts (a run
folder gives its best checkpoint, `checkpoints/best.pt`, else its latest epoch). Needs the
`train` extra (it rebuilds the TorchRL actor to read the checkpoint). Both actor types ship:
`--actor shared` (the decentralized MLP) and `--actor paper` (the paper's centralized CNN,
which only runs at its training population).

What is written (format: `flockzoo.pretrained`):

* `NAME.npz`: the actor network's `state_dict` as little-endian float32 arrays;
* `NAME.json`: the card: the actor's architecture (type; hidden widths and obs_dim for a shared
  actor, n_agents, in_channels and grid_side for a paper one; action_dim, action frame), every
  env option of the run, the training command (rebuilt from the run's config.json: every
  field that differs from `flockzoo train`'s defaults; `--command` overrides it), the full run
  config, which checkpoint was exported and why (its epoch, `best.json` when the run has one),
  the SHA-256 of the weights, and `metrics`.

Metrics: for each `--measure N:EPISODES` the exported policy (loaded back from the files
just written, through `flockzoo.pretrained.load`) runs `EPISODES` deterministic
episodes of `--max-cycles` steps at population N on `--scenario` (default: the run's),
seeded with `--seed` (default 2,000,000,000: never a training seed, and not the
in-training evaluation seed 1,000,000,000 that chose the best epoch), with the run's env
options: exactly what `flockzoo evaluate --checkpoint pretrained:NAME --agents N ...` runs.
Each row stores that command, the mean and 95 % CI half-width of success, navigation time
(over successful episodes), contacts per robot-minute, reward, alignment and polarization.
Default `--measure`: `9:8 25:8 100:2` for a shared actor, `N:2` at its own n for a paper one
(another N is refused).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIR = REPO / "flockzoo" / "pretrained"
HELD_OUT_SEED = 2_000_000_000
METRICS = {
    "success_rate": "share of episodes whose flock centroid reached the goal region",
    "navigation_time": "seconds to the goal, mean over the successful episodes",
    "collisions_per_robot_minute": "robot-robot and robot-wall contacts per robot-minute",
    "reward": "mean team reward per step",
    "alignment": "mean alignment over the episode",
    "polarization": "mean polarization over the episode",
}
SKIP_FIELDS = ("out", "progress", "tensorboard")
"""Run config fields that do not change what is learned, left out of the training command."""


def train_command(config: Any) -> str:
    """``flockzoo train`` with every field of ``config`` that differs from the defaults."""
    from flockzoo.training.config import ACTOR_OPTIONS, TrainConfig

    default = TrainConfig()
    parts = ["flockzoo", "train"]
    for field in dataclasses.fields(config):
        value, base = getattr(config, field.name), getattr(default, field.name)
        if field.name in SKIP_FIELDS or value == base:
            continue
        if field.name in ("env_options", "actor_options"):
            flag = "--" + field.name.removesuffix("s").replace("_", "-")
            defaults = ACTOR_OPTIONS[config.actor] if field.name == "actor_options" else {}
            items = value.items() if defaults else sorted(value.items())
            for key, option in items:
                if key in defaults and option == defaults[key]:
                    continue
                text = json.dumps(option) if not isinstance(option, str) else option
                parts += [flag, f"{key}={text}"]
            continue
        flag = "--" + field.name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + field.name.replace("_", "-"))
        elif isinstance(value, tuple):
            parts += [flag, *map(str, value)]
        else:
            parts += [flag, str(value)]
    return " ".join(parts)


def _float(value: float) -> float | None:
    return None if not np.isfinite(value) else round(float(value), 4)


def measure(name: str, folder: Path, n: int, episodes: int, args, env: dict) -> dict[str, Any]:
    """One card metrics row: the exported policy at population ``n``."""
    from flockzoo import pretrained, scenarios
    from flockzoo.evaluation import evaluate
    from flockzoo.evaluation.stats import mean_ci95

    scenario = args.scenario or env["scenario"]
    policy = pretrained.load(name, folder)
    # as flockzoo evaluate scores a checkpoint: a run on fresh training maps is scored on
    # held-out ones, and a scenario without seeds drops the option
    options = scenarios.fixed_map_options(
        scenario, scenarios.held_out_map_options(env["env_options"])
    )
    start = time.perf_counter()
    result = evaluate(
        policy,
        n_agents=n,
        scenario=scenario,
        episodes=episodes,
        seed=args.seed,
        max_cycles=args.max_cycles,
        **options,
    )
    command = (
        f"flockzoo evaluate --checkpoint pretrained:{name} --agents {n} --scenario {scenario} "
        f"--episodes {episodes} --seed {args.seed} --max-cycles {args.max_cycles}"
    )
    row: dict[str, Any] = {
        "command": command,
        "agents": n,
        "scenario": scenario,
        "episodes": episodes,
        "seed": args.seed,
        "max_cycles": args.max_cycles,
        "deterministic": True,
    }
    success = [r["success"] for r in result.records]
    for key in METRICS:
        values = [r["success" if key == "success_rate" else key] for r in result.records]
        mean, half, m = mean_ci95(values)
        row[key] = {"mean": _float(mean), "ci95": _float(half), "episodes": m}
    row["wall_s"] = round(time.perf_counter() - start, 1)
    print(
        f"n={n:>4} {scenario}: success {np.mean(success):.2f}, time "
        f"{row['navigation_time']['mean']} s, contacts {row['collisions_per_robot_minute']['mean']}"
        f" /robot-min, reward {row['reward']['mean']} ({row['wall_s']} s)",
        flush=True,
    )
    return row


def with_crowd_gate(net: Any, radius: float, parser: argparse.ArgumentParser) -> Any:
    """The residual network `net` with the same weights and its crowd gate at `radius` m."""
    from flockzoo.nets.residual import ResidualBoidsNet

    if not isinstance(net, ResidualBoidsNet):
        parser.error(f"--crowd-radius needs a residual actor, got {type(net).__name__}")
    try:
        gated = ResidualBoidsNet.from_description({**net.describe(), "crowd_radius": radius})
    except ValueError as error:
        parser.error(f"--crowd-radius {radius}: {error}")
    gated.load_state_dict(net.state_dict())
    return gated.eval()


def residual_output(net: Any) -> str:
    """The card's formula of a residual actor, with its mirror and crowd gate when set."""
    correction = (
        "scale * (tanh(mlp(obs)) + S tanh(mlp(M obs))) / 2"
        if net.mirror
        else "scale * tanh(mlp(obs))"
    )
    gate = "gate(obs) * " if net.crowd_radius else ""
    return f"clip(boids(obs; base) + {gate}{correction}, -1, 1)"


def actor_fields(net: Any) -> dict[str, Any]:
    """The card's `actor` sizes of a trained network (`SharedActorNet`, `ResidualBoidsNet`
    or `PaperActor`)."""
    from flockzoo.nets.paper import PaperActor
    from flockzoo.nets.residual import ResidualBoidsNet

    if isinstance(net, ResidualBoidsNet):
        return {
            "type": "residual",
            **net.describe(),
            "activation": "relu",
            "output": residual_output(net),
        }

    if isinstance(net, PaperActor):
        return {
            "type": "paper",
            "n_agents": net.n_agents,
            "in_channels": net.in_channels,
            "grid_side": net.k,
            "padded_side": net.side,
            "action_dim": 2,
            "input": "state",
            "trunk": "conv5x5 20 same, relu, maxpool2, conv5x5 50 same, relu, maxpool2",
            "dense": 500,
            "activation": "relu",
            "output": "sigmoid, mapped to 2y - 1",
        }
    return {
        "type": "shared",
        "hidden": list(net.hidden),
        "obs_dim": net.obs_dim,
        "action_dim": net.action_dim,
        "activation": "relu",
        "output": "tanh",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="run folder or checkpoint source (RUN:best, RUN:3, a .pt)")
    parser.add_argument("name", help="policy name (letters, digits, _ and -)")
    parser.add_argument("--out", type=Path, default=PACKAGE_DIR, help="folder (default: package)")
    parser.add_argument("--summary", default="", help="one line: what the policy is for")
    parser.add_argument("--command", help="the training command (default: from config.json)")
    parser.add_argument(
        "--measure",
        nargs="*",
        default=None,
        metavar="N:EPISODES",
        help="populations and episodes of the card metrics (default 9:8 25:8 100:2; for a "
        "paper actor N:2 at its own population N)",
    )
    parser.add_argument("--scenario", help="scenario of the metrics (default: the run's)")
    parser.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="evaluation seed")
    parser.add_argument("--max-cycles", type=int, default=None, help="default: the run's")
    parser.add_argument("--force", action="store_true", help="replace an existing policy")
    parser.add_argument(
        "--crowd-radius",
        type=float,
        default=None,
        metavar="R",
        help="residual actors: ship the trained weights with the crowd gate set to R m "
        "(flockzoo.nets.residual; the card records that it was set at export, not trained)",
    )
    args = parser.parse_args(argv)

    import flockzoo
    from flockzoo import pretrained
    from flockzoo.training.checkpoint import load_checkpoint
    from flockzoo.training.policy import load_actor
    from flockzoo.training.resolve import best_file, checkpoint_path

    if not args.name.replace("_", "").replace("-", "").isalnum():
        parser.error(f"name {args.name!r}: use letters, digits, _ and -")
    out: Path = args.out
    weights_path, card_path = out / f"{args.name}.npz", out / f"{args.name}.json"
    if not args.force and (weights_path.exists() or card_path.exists()):
        parser.error(f"{card_path} exists; pass --force to replace it")

    file = checkpoint_path(args.run)
    payload = load_checkpoint(file)
    config, actor = load_actor(args.run)
    if config.actor not in pretrained.ACTOR_TYPES:
        parser.error(
            f"{file}: actor {config.actor!r} cannot be shipped (only {pretrained.ACTOR_TYPES})"
        )
    paper = config.actor == "paper"
    if args.measure is None:
        args.measure = [f"{config.agents}:2"] if paper else ["9:8", "25:8", "100:2"]
    measured = []
    for item in args.measure:
        n, _, episodes = item.partition(":")
        if not (n.isdigit() and episodes.isdigit()):
            parser.error(f"--measure expects N:EPISODES, got {item!r}")
        if paper and int(n) != config.agents:
            parser.error(
                f"--measure {item}: {file} holds the paper's centralized actor, which acts for "
                f"n={config.agents} only"
            )
        measured.append((int(n), int(episodes)))
    args.max_cycles = args.max_cycles or config.max_cycles
    net = actor.module
    if args.crowd_radius is not None:
        net = with_crowd_gate(net, args.crowd_radius, parser)
    arrays = {k: v.detach().cpu().numpy().astype("<f4") for k, v in net.state_dict().items()}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()

    run = file.parent.parent
    saved_fields = (
        set(json.loads((run / "config.json").read_text()))
        if (run / "config.json").is_file()
        else set()
    )
    defaulted = sorted(f.name for f in dataclasses.fields(config) if f.name not in saved_fields)
    best_json = run / "best.json"
    best = (
        json.loads(best_json.read_text())
        if file == best_file(run) and best_json.is_file()
        else None
    )
    selected = (
        "the run's best checkpoint (checkpoints/best.pt: best in-training deterministic "
        "evaluation, see best)"
        if best is not None
        else f"the checkpoint {file.name} (epoch {payload['epoch']}); "
        + (
            "the run has no best checkpoint (trained without in-training evaluations), so "
            "the latest epoch"
            if file.name.startswith("epoch_")
            else "as named"
        )
    )
    options = dict(config.env_options)
    env = {
        "agents": config.agents,
        "agents_mix": list(config.agents_mix),
        "scenario": config.scenario,
        "max_cycles": config.max_cycles,
        "env_options": options,
    }
    card = {
        "name": args.name,
        "format": pretrained.CARD_FORMAT,
        "summary": args.summary,
        "weights": {
            "file": weights_path.name,
            "sha256": hashlib.sha256(data).hexdigest(),
            "bytes": len(data),
            "encoding": "numpy .npz (np.savez), little-endian float32, keys of "
            f"{type(net).__name__}.state_dict(); load with numpy.load(allow_pickle=False)",
        },
        "actor": {
            **actor_fields(net),
            "lidar_beams": options.get("lidar_beams", flockzoo.FlockConfig().lidar_beams),
            "action_frame": options.get("action_frame", flockzoo.FlockConfig().action_frame),
            "parameters": int(sum(a.size for a in arrays.values())),
        },
        "env": env,
        "training": {
            "command": args.command or train_command(config),
            "config": json.loads(config.to_json()),
            "config_fields_defaulted": defaulted,
            "exported_from": str(file),
            "epoch": payload["epoch"],
            "selected": selected,
            "best": best,
            "crowd_radius_set_at_export": args.crowd_radius,
            "flockzoo_version": flockzoo.__version__,
        },
        "metrics_note": (
            "each row: the exported policy, deterministic (no exploration noise), "
            f"EPISODES parallel episodes seeded with seed (held out: training drew from seed "
            f"{config.seed}'s generators, in-training evaluations and best-epoch selection use "
            f"seed {config.eval_seed}), "
            "the run's env options; measured by the row's command. Means with 95 % CI "
            "half-widths (Student t over episodes; null with fewer than 2 finite values). "
            + "; ".join(f"{k}: {v}" for k, v in METRICS.items())
        ),
        "metrics": [],
    }
    out.mkdir(parents=True, exist_ok=True)
    weights_path.write_bytes(data)
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    print(f"wrote {weights_path} ({len(data)} bytes) and {card_path}", flush=True)
    for n, episodes in measured:
        card["metrics"].append(measure(args.name, out, n, episodes, args, env))
        card_path.write_text(json.dumps(card, indent=2) + "\n")
    pretrained.load(args.name, out)  # the files load back (checksum, architecture)
    print(f"card metrics: {len(card['metrics'])} rows in {card_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
