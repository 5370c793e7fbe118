"""Run an exported flockzoo policy with torch alone, as a robot would.

What it shows: a trained shared actor, exported by ``flockzoo.export.export_actor``, is a
self-contained ``torch.export`` archive (export_actor's default format): a stack of
observations (N, obs_dim) -> actions (N, 2), N = 1 for one robot. Running it needs
``torch.export.load`` and nothing else: no flockzoo training code, no TorchRL, no tensordict.
Here flockzoo's PettingZoo env (``flockzoo.flock_v0``) only stands in for the robots' sensors
(it produces the observations) and the inference part is plain torch. The file's metadata
(``flockzoo_actor.json``, written at export) is read with the same ``torch.export.load`` call
and checked against the observations before the first step.

Two steps, kept apart on purpose:

1. export (only when ``--policy`` is not given): a trained actor
   (``--checkpoint``: a run folder, a checkpoint or a shipped ``pretrained:NAME``; default
   ``pretrained:paper_n9``, the paper's n = 9 run, trained with 9 robots on ``open``) is
   written to ``--out``/actor.pt2; this step imports ``flockzoo.training``;
2. inference: an episode where every robot acts from its own observation through the loaded
   file. It never imports ``flockzoo.training``; the last printed line says whether anything
   did (``training_imported=0`` when ``--policy`` is given).

Run it::

    python examples/exported_policy_inference.py --out runs/examples     # export + 1,000 steps
    python examples/exported_policy_inference.py --policy runs/examples/actor.pt2 --agents 25
    python examples/exported_policy_inference.py --tiny --out /tmp/ex      # 100 steps: seconds

``flockzoo.export.load_exported`` does the same loading with friendlier errors for a wrong
file; this example shows that nothing beyond torch is required.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from flockzoo import flock_v0

DEFAULT_CHECKPOINT = "pretrained:paper_n9"
"""The policy exported by default: shipped in the package (``flockzoo.pretrained``)."""
METADATA_FILE = "flockzoo_actor.json"
"""Name of the metadata entry flockzoo.export writes into the archive (its METADATA_FILE)."""


def export_checkpoint(checkpoint: str, path: Path) -> Path:
    """Export the trained actor of ``checkpoint`` to a torch.export archive at ``path``.

    The only place this example touches flockzoo's training code, imported here rather than
    at the top so the inference part demonstrably runs without it.
    """
    from flockzoo.export import export_actor
    from flockzoo.task import ObservationLayout
    from flockzoo.training.policy import load_actor

    config, actor = load_actor(checkpoint)
    obs_dim = ObservationLayout(config.env_options.get("lidar_beams", 36)).size
    return export_actor(actor, path, obs_dim=obs_dim, format="torch.export")


def load_policy(path: Path) -> tuple[torch.nn.Module, dict]:
    """``torch.export.load`` the file and return (module, the metadata written at export).

    The module takes a batch (N, obs_dim) -> (N, 2) (the batch size is dynamic).
    """
    extra = {METADATA_FILE: ""}
    program = torch.export.load(str(path), extra_files=extra)
    if not extra[METADATA_FILE]:
        raise ValueError(f"{path} is a torch.export archive but not a flockzoo actor export")
    return program.module(), json.loads(extra[METADATA_FILE])


def run_episode(module: torch.nn.Module, env, seed: int) -> dict[str, float]:
    """One episode; each step stacks the robots' observations and acts for all in one call."""
    observations, _ = env.reset(seed=seed)
    alignment, seconds = [], 0.0
    while env.agents:
        obs = torch.as_tensor(np.stack([observations[a] for a in env.agents]))  # (n, obs_dim)
        start = time.perf_counter()
        with torch.inference_mode():
            action = module(obs)  # (n, 2) in [-1, 1]
        seconds += time.perf_counter() - start
        observations, _, terminations, _, infos = env.step(
            dict(zip(env.agents, action.numpy(), strict=True))
        )
        alignment.append(next(iter(infos.values()))["alignment"])
    reached = bool(next(iter(terminations.values())))
    return {
        "steps": len(alignment),
        "reached": int(reached),
        "navigation_time": next(iter(infos.values()))["time"] if reached else math.nan,
        "mean_alignment": float(np.mean(alignment)),
        "us_per_step": 1e6 * seconds / len(alignment),
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", type=Path, default=None, help="exported actor (.pt2)")
    parser.add_argument(
        "--checkpoint",
        default=DEFAULT_CHECKPOINT,
        help="run folder, checkpoint or pretrained:NAME to export when --policy is not given",
    )
    parser.add_argument("--agents", type=int, default=9, help="robots (any n: shared actor)")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--max-cycles", type=int, default=None, help="steps before truncation")
    parser.add_argument("--seed", type=int, default=0, help="reset seed")
    parser.add_argument("--tiny", action="store_true", help="100 steps: seconds")
    parser.add_argument(
        "--out", type=Path, default=Path("runs/examples"), help="folder for the exported actor.pt2"
    )
    args = parser.parse_args(argv)
    args.max_cycles = args.max_cycles or (100 if args.tiny else 1000)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    path = args.policy
    if path is None:
        path = export_checkpoint(args.checkpoint, args.out / "actor.pt2")
        print(f"exported {args.checkpoint} -> {path} ({path.stat().st_size / 1024:.0f} KiB)")

    # --- inference: torch only from here on ----------------------------------------------
    module, meta = load_policy(path)
    env = flock_v0.parallel_env(
        n_agents=args.agents, scenario=args.scenario, max_cycles=args.max_cycles
    )
    obs_dim = env.observation_space(env.possible_agents[0]).shape[0]
    if meta["obs_dim"] != obs_dim:
        print(f"{path} expects obs_dim={meta['obs_dim']}, this env gives {obs_dim}")
        return 1
    print(f"loaded {path}: {meta}")

    # The actor is decentralized: robot 0 alone gets the same action as in the stacked call.
    observations, _ = env.reset(seed=args.seed)
    stacked = torch.as_tensor(np.stack([observations[a] for a in env.possible_agents]))
    with torch.inference_mode():
        gap = (module(stacked[:1])[0] - module(stacked)[0]).abs().max().item()
    print(f"one robot vs stacked call, max |difference| = {gap:.2e}")

    summary = run_episode(module, env, args.seed)
    env.close()
    verdict = (
        f"reached the goal in {summary['navigation_time']:.1f} s"
        if summary["reached"]
        else "did not reach the goal"
    )
    print(f"{args.agents} robots on {args.scenario!r}: {verdict} ({summary['steps']} steps)")
    summary["training_imported"] = int("flockzoo.training" in sys.modules)
    print(" ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    return 0 if gap < 1e-5 else 1


if __name__ == "__main__":
    raise SystemExit(main())
