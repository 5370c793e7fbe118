"""How much a boids gain law can win at all: its gains searched directly on training rollouts.

    S="--task bends --score-on bends u-turn generalization-9"; D=docs/runs/gain_search
    python benchmarks/gain_search.py --law constant $S --out $D/bends_constant.json
    python benchmarks/gain_search.py --law constant $S --seed 1 --out $D/bends_constant_seed1.json
    python benchmarks/gain_search.py --law linear $S --out $D/bends_linear.json
    python benchmarks/gain_search.py --law linear $S --sigma 0.03 --lr 0.01 \
        --init $D/bends_constant.json --out $D/bends_linear_from_constant.json
    python benchmarks/gain_search.py --compare $D/bends_linear_from_constant.json \
        $D/bends_constant.json --score-on bends u-turn generalization-9 \
        --out $D/linear_from_constant_vs_constant.json
    python benchmarks/gain_search.py --law constant --task u-turn --score-on u-turn bends \
        --out $D/u-turn_constant.json
    python benchmarks/gain_search.py --law constant --task open --score-on open \
        --out $D/open_constant.json
    for T in bottleneck clutter generalization-25; do   # n = 25: 12 episodes a candidate
        python benchmarks/gain_search.py --law constant --task $T --score-on $T \
            --episodes 12 --out $D/${T}_constant.json; done
    python benchmarks/gain_search.py --law linear --task bottleneck --score-on bottleneck \
        --episodes 12 --generations 15 --sigma 0.03 --lr 0.01 \
        --init $D/bottleneck_constant.json --out $D/bottleneck_linear_from_constant.json
    python benchmarks/gain_search.py --compare $D/bottleneck_linear_from_constant.json \
        $D/bottleneck_constant.json --score-on bottleneck \
        --out $D/bottleneck_linear_from_constant_vs_constant.json

`<task>_constant.json` is what `bench_references.py` turns into the task's `boids_searched`
reference (`boids_params`: the law as boids' own parameters).

Why this exists: the `gains` actor of `benchmarks/ablations.py` (boids whose five gains each
robot sets from its own observation, within a factor 2 of the defaults) comes out of the
default recipe's training slower than boids at its defaults, on every seed. Either the critic
fails to find what the law could win, or there is little to win. This script tells them apart:
it searches the same law with no critic, on the quantity the benchmark scores.

The search is antithetic evolution strategies (Salimans et al. 2017, "Evolution Strategies as a
Scalable Alternative to Reinforcement Learning": Gaussian perturbations in pairs, centred-rank
fitness, Adam on the estimated gradient). A candidate's fitness is its mean score on `--episodes`
episodes of the task's first `--maps` training maps (training spawns), minus 0.01 per contact
event per robot-minute; every candidate of a generation runs the same episodes (common random
numbers), and the generations walk through the training maps. Each generation also scores the
unperturbed law and boids at its defaults on those episodes, so the search's progress reads as
a paired difference with boids on data the search did not choose.

Laws (both `GainsBoidsNet` of the ablations, boids at its defaults when untrained):

* **constant**: the five gains the same for every robot and step (only the output layer's
  bias moves): boids tuned on the training maps, the law's best constant parameters.
* **linear**: the gains a linear function of the robot's own observation (no hidden layer):
  the paper's "each agent's action as a linear function dynamically adjusting the motion".
  With `--init` it starts from another search's law (the constant law's result: what a
  state-dependent law adds to the law's best constants).

At the end the law is scored on the held-out episodes of each `--score-on` task (8 episodes x
evaluation seeds 0 and 1, the references'), paired with boids on the same episodes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ablations import GAINS, GainsBoidsNet, scored

from flockzoo._threads import SCORING_THREADS
from flockzoo.baselines import Sensing, policy_factory
from flockzoo.bench import get_task, paired_difference, run_task
from flockzoo.bench.tasks import training_maps
from flockzoo.config import FlockConfig
from flockzoo.task import ObservationLayout

LAWS = ("constant", "linear")
CONTACT_COST = 0.01
"""Fitness lost per contact event per robot-minute (a score point per 100)."""


def make_net(config: FlockConfig) -> GainsBoidsNet:
    """The untrained law for a task's config: boids at its defaults."""
    obs_dim = ObservationLayout.from_config(config).size
    return GainsBoidsNet(obs_dim, hidden=(), sensing=Sensing.from_config(config))


def free_mask(net: GainsBoidsNet, law: str) -> np.ndarray:
    """1 where the law's search moves the flat parameter vector, 0 where it stays."""
    if law not in LAWS:
        raise ValueError(f"unknown law {law!r}; known: {list(LAWS)}")
    parts = []
    for name, p in net.mlp.named_parameters():
        free = law == "linear" or name.endswith("bias")
        parts.append(np.full(p.numel(), 1.0 if free else 0.0))
    return np.concatenate(parts)


class GainLaw:
    """A policy (`policy(obs, state=None) -> action`) of the law at a parameter vector."""

    def __init__(self, theta: np.ndarray, config: FlockConfig) -> None:
        self.net = make_net(config)
        vector_to_parameters(torch.as_tensor(theta, dtype=torch.float32), self.net.mlp.parameters())

    def __call__(self, obs: Any, state: object = None) -> Any:
        with torch.no_grad():
            rows = torch.as_tensor(obs)
            action = self.net(rows.float()).to(rows.dtype)
        return action if isinstance(obs, torch.Tensor) else action.numpy()


def boids_params(theta: np.ndarray, config: FlockConfig) -> dict[str, float]:
    """The constant law at theta as boids' own parameters (`make_policy("boids", config,
    **params)` acts as the law does): how a search's result becomes a scripted reference that
    needs neither this script nor torch modules to run."""
    net = GainLaw(theta, config).net
    weight = net.mlp[-2].weight
    if weight.abs().max() > 0:
        raise ValueError("the law at theta depends on the observation: not a constant law")
    with torch.no_grad():
        gains = net.gains(torch.zeros(1, weight.shape[1]))[0]
    return {name: float(g) for name, g in zip(GAINS, gains, strict=True)}


def law_factory(theta: np.ndarray) -> Any:
    def build(config: FlockConfig, seed: int) -> GainLaw:
        return GainLaw(theta, config)

    return build


def rollout(theta: np.ndarray | None, task: str, episodes: int, seed: int, maps: int) -> dict:
    """Score, contacts and success of the law at theta (None: boids at its defaults) on
    `episodes` training episodes of spawn seed `seed`."""
    torch.set_num_threads(SCORING_THREADS)
    factory = policy_factory("boids") if theta is None else law_factory(theta)
    summary = run_task(task, factory, episodes, (seed,), training_maps=maps).summary()
    return {k: float(summary[k]) for k in ("score", "contacts_per_robot_min", "success")}


def fitness(row: dict) -> float:
    return row["score"] - CONTACT_COST * row["contacts_per_robot_min"]


def es_step(
    theta: np.ndarray,
    eps: np.ndarray,
    fit_plus: np.ndarray,
    fit_minus: np.ndarray,
    sigma: float,
) -> np.ndarray:
    """The centred-rank ES gradient estimate (ascent direction) from antithetic pairs."""
    ranks = np.argsort(np.argsort(np.concatenate([fit_plus, fit_minus])))
    util = ranks / max(1, len(ranks) - 1) - 0.5
    pairs = len(fit_plus)
    return ((util[:pairs] - util[pairs:])[:, None] * eps).sum(0) / (pairs * sigma)


class Adam:
    """Adam (Kingma & Ba) on a numpy vector, for the ES gradient."""

    def __init__(self, size: int, lr: float, beta1: float = 0.9, beta2: float = 0.999) -> None:
        self.m, self.v, self.t = np.zeros(size), np.zeros(size), 0
        self.lr, self.beta1, self.beta2 = lr, beta1, beta2

    def step(self, grad: np.ndarray) -> np.ndarray:
        self.t += 1
        self.m = self.beta1 * self.m + (1 - self.beta1) * grad
        self.v = self.beta2 * self.v + (1 - self.beta2) * grad**2
        m = self.m / (1 - self.beta1**self.t)
        v = self.v / (1 - self.beta2**self.t)
        return self.lr * m / (np.sqrt(v) + 1e-8)


def search(args: argparse.Namespace, pool: Any) -> tuple[np.ndarray, list[dict]]:
    """The ES loop: (final parameters, one log row per generation)."""
    task = get_task(args.task)
    config = task.config()
    net = make_net(config)
    theta = parameters_to_vector(net.mlp.parameters()).detach().double().numpy()
    if args.init is not None:
        start = np.asarray(json.loads(args.init.read_text())["theta"], dtype=float)
        if start.shape != theta.shape:
            raise SystemExit(
                f"--init {args.init}: {start.size} parameters, the law has {theta.size}"
            )
        theta = start
    mask = free_mask(net, args.law)
    rng = np.random.default_rng(args.seed)
    adam = Adam(theta.size, args.lr)
    log: list[dict] = []
    for gen in tqdm(range(args.generations), desc=f"{args.law} on {args.task}", unit="gen"):
        start = time.perf_counter()
        eps = rng.standard_normal((args.pairs, theta.size)) * mask
        candidates: list[np.ndarray | None] = [None, theta]
        candidates += [theta + args.sigma * e for e in eps] + [theta - args.sigma * e for e in eps]
        run = partial(rollout, task=args.task, episodes=args.episodes, seed=gen, maps=args.maps)
        rows = pool.map(run, candidates)
        fits = np.array([fitness(r) for r in rows[2:]])
        grad = es_step(theta, eps, fits[: args.pairs], fits[args.pairs :], args.sigma)
        theta = theta + adam.step(grad) * mask
        log.append({"generation": gen, "boids": rows[0], "law": rows[1],
                    "law_minus_boids": rows[1]["score"] - rows[0]["score"],
                    "population_mean_score": float(np.mean([r["score"] for r in rows[2:]])),
                    "wall_s": round(time.perf_counter() - start, 1)})  # fmt: skip
    return theta, log


def held_out(
    theta: np.ndarray, tasks: Sequence[str], reference: np.ndarray | None = None
) -> dict[str, Any]:
    """The law and a reference (boids at its defaults, or the law at `reference`'s
    parameters) on each task's held-out episodes (the references', `ablations.scored`),
    paired."""
    torch.set_num_threads(SCORING_THREADS)
    label = "boids" if reference is None else "reference"
    against = policy_factory("boids") if reference is None else law_factory(reference)
    out: dict[str, Any] = {}
    for name in tasks:
        law, other = scored(law_factory(theta), name), scored(against, name)
        scores = {"law": law.pop("episode_scores"), label: other.pop("episode_scores")}
        diff = paired_difference({name: scores["law"]}, {name: scores[label]})
        paired = {"mean": diff[0], "low": diff[1], "high": diff[2]}
        out[name] = {"law": law, label: other, f"law_minus_{label}": paired, "scores": scores}
    return out


def report(result: dict[str, Any], label: str, out: Path) -> None:
    """Write the result's JSON to `out` and print each held-out task's paired row."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    for name, row in result["held_out"].items():
        d = row[f"law_minus_{label}"]
        print(f"{name}: law {row['law']['score']:.4f} ({row['law']['time_to_goal']:.1f} s), "
              f"{label} {row[label]['score']:.4f} ({row[label]['time_to_goal']:.1f} s), "
              f"paired {d['mean']:+.4f} [{d['low']:+.4f}, {d['high']:+.4f}]")  # fmt: skip
    print(f"wrote {out}")


def compare(law: Path, reference: Path, tasks: Sequence[str], out: Path, command: str) -> int:
    """`--compare LAW REFERENCE`: two searches' laws on the held-out episodes, paired."""
    thetas = [np.asarray(json.loads(p.read_text())["theta"], dtype=float) for p in (law, reference)]
    result = {"command": command, "law": str(law), "reference": str(reference),
              "held_out": held_out(thetas[0], tasks, thetas[1])}  # fmt: skip
    report(result, "reference", out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--law", choices=LAWS, default="constant")
    parser.add_argument("--task", default="bends", help="the task whose training maps it searches")
    parser.add_argument("--score-on", nargs="+", default=["bends"], help="held-out tasks")
    parser.add_argument("--generations", type=int, default=25)
    parser.add_argument("--pairs", type=int, default=8, help="antithetic pairs per generation")
    parser.add_argument("--sigma", type=float, default=0.15, help="perturbation std")
    parser.add_argument("--lr", type=float, default=0.05, help="Adam's step")
    parser.add_argument("--episodes", type=int, default=16, help="training episodes per candidate")
    parser.add_argument("--maps", type=int, default=64, help="training maps walked through")
    parser.add_argument("--seed", type=int, default=0, help="the search's own seed")
    parser.add_argument("--init", type=Path, help="start from this search's result (its JSON; "
                        "e.g. the linear law from the constant law's best constants)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="candidates scored side by side")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("LAW", "REFERENCE"),
                        help="search nothing: score two searches' laws on the held-out "
                        "episodes of --score-on, paired (LAW minus REFERENCE)")  # fmt: skip
    args = parser.parse_args(argv)
    command = "python benchmarks/gain_search.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.compare:
        return compare(*args.compare, args.score_on, args.out, command)
    task = get_task(args.task)
    for name in args.score_on:
        get_task(name)
    start = time.perf_counter()
    training_maps(task, args.maps)  # the route filter's answers, forked along
    with mp.get_context("fork").Pool(args.workers) as pool:
        theta, log = search(args, pool)
    result = {"command": command, "args": {k: str(v) if isinstance(v, Path) else v
                                           for k, v in vars(args).items()},
              "generations": log, "held_out": held_out(theta, args.score_on),
              "theta": theta.tolist(), "wall_s": round(time.perf_counter() - start, 1)}  # fmt: skip
    report(result, "boids", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
