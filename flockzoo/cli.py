"""``flockzoo`` command line.

* ``flockzoo train``     DDPG on a scenario (every :class:`~flockzoo.training.TrainConfig`
  field is a flag), ``--resume RUN_DIR`` continues an interrupted run exactly, ``--resume
  RUN_DIR --epochs N`` extends a finished one; one line per epoch as it ends.
* ``flockzoo evaluate``  a checkpoint or a scripted policy -> metrics table (markdown).
* ``flockzoo sweep``     scripted policies (and checkpoints) x scenarios x population sizes
  x seeds -> table.csv / table.md with 95% CIs, bar charts, trajectories, one GIF per policy.
* ``flockzoo tune``      random search over the boids weights per (scenario, n), then default /
  best-overall / per-case tuned boids (and checkpoints) on fresh seeds -> best.md, table.md.
* ``flockzoo upgrade-run`` converts a run folder of an older flockzoo (pickles) to data files.
* ``flockzoo render``    one episode of a checkpoint or scripted policy -> GIF (or MP4),
  per-step metrics CSV and a summary on stdout. ``flockzoo rollout`` is the same command.
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import inspect
import itertools
import json
import math
import sys
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal under each field)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
        ):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def _parse_option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--env-option expects KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _add_env_option(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--env-option KEY=VALUE`` (repeatable): FlockConfig fields, VALUE parsed as JSON."""
    parser.add_argument(
        "--env-option",
        dest="env_options",
        action="append",
        type=_parse_option,
        default=[],
        metavar="KEY=VALUE",
        help=help_text + " (repeatable; VALUE is JSON)",
    )


def _add_checkpoint_option(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--checkpoint LABEL=RUN_DIR`` (repeatable): trained actors to compare by label."""
    parser.add_argument(
        "--checkpoint",
        dest="checkpoints",
        action="append",
        type=_parse_checkpoint,
        default=[],
        metavar="LABEL=RUN_DIR",
        help=help_text + " (repeatable)",
    )


def _add_train_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per TrainConfig field. Defaults are left out of the namespace (SUPPRESS), so
    ``_train`` knows which flags were given (a resumed run accepts only --epochs/--progress)."""
    from flockzoo.training.config import TrainConfig

    docs = field_docs(TrainConfig)
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = docs.get(f.name, "").replace("%", "%%")  # argparse formats help with %
        common = {"dest": f.name, "default": argparse.SUPPRESS}
        if f.name == "env_options":
            _add_env_option(parser, help_text)
            parser._actions[-1].default = argparse.SUPPRESS
        elif isinstance(default, bool):
            parser.add_argument(
                flag,
                action=argparse.BooleanOptionalAction,
                help=f"{help_text} (default: {default})",
                **common,
            )
        elif isinstance(default, tuple):
            shown = " ".join(map(str, default)) or "none"
            parser.add_argument(
                flag, type=int, nargs="*" if not default else "+",
                help=f"{help_text} (default: {shown})", **common,
            )  # fmt: skip
        elif default is None:  # optional fields: buffer_size (int), init_actor (path)
            kind = int if f.name == "buffer_size" else str
            parser.add_argument(flag, type=kind, help=help_text, **common)
        else:
            parser.add_argument(
                flag, type=type(default), help=f"{help_text} (default: {default})", **common
            )
    parser.add_argument(
        "--resume",
        metavar="RUN_DIR",
        default=None,
        help="continue the run in RUN_DIR with its saved config (after Ctrl-C or a crash); "
        "with --epochs N, extend it to N epochs in all",
    )


RESUME_FLAGS = ("epochs", "progress")
"""TrainConfig flags a resumed run accepts (the rest come from the run's config.json)."""


def _train(args: argparse.Namespace) -> int:
    from flockzoo.training import TrainConfig, train
    from flockzoo.training.checkpoint import latest_epoch, load_run_config
    from flockzoo.training.loop import TrainingInterrupted

    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
             if hasattr(args, f.name)}  # fmt: skip
    printer = EpochPrinter()
    try:
        if args.resume:
            other = sorted(set(given) - set(RESUME_FLAGS))
            if other:
                flags = ", ".join("--" + k.replace("_", "-") for k in other)
                raise ValueError(
                    f"--resume continues {args.resume} with its saved config.json; {flags} "
                    "cannot be changed (only --epochs N, to extend the run, and --[no-]progress)"
                )
            saved = load_run_config(Path(args.resume))
            done = (latest_epoch(Path(args.resume)) or -1) + 1
            target = given.get("epochs", saved.epochs)
            if done and done >= target and "epochs" not in given:
                print(
                    f"{args.resume} is complete: {done} of {saved.epochs} epochs trained. To "
                    f"train longer, extend it: flockzoo train --resume {args.resume} --epochs N "
                    f"(N > {done})"
                )
                return 0
            if done and done >= target:
                raise ValueError(
                    f"--epochs {target}: {args.resume} has already trained {done} epochs; "
                    f"give a larger N to extend it"
                )
            result = train(
                saved, resume=args.resume, epochs=given.get("epochs"),
                progress=given.get("progress"), on_epoch=printer,
            )  # fmt: skip
        else:
            values = {**given}
            if "env_options" in values:
                values["env_options"] = dict(values["env_options"])
            for name in ("actor_hidden", "agents_mix"):
                if name in values:
                    values[name] = tuple(values[name])
            result = train(TrainConfig(**values), on_epoch=printer)
    except TrainingInterrupted as stop:
        print(
            f"\nflockzoo: interrupted; {str(stop).split(': ', 1)[1]}. Continue with: "
            f"{stop.resume_command}",
            file=sys.stderr,
        )
        return 130
    best = result.run / "best.json"
    plots = "reward.png, q_value.png" + (", success.png" if best.is_file() else "")
    print(f"run folder: {result.run} (metrics.csv, {plots}, checkpoints/)")
    if best.is_file():
        epoch = json.loads(best.read_text())["epoch"]
        print(f"best evaluated epoch: {epoch} (checkpoints/best.pt, loaded by --checkpoint "
              f"{result.run}; {result.run}:last loads the latest epoch)")  # fmt: skip
    return 0


class EpochPrinter:
    """Prints one line per finished epoch (through tqdm, so a progress bar stays intact),
    with a header and a legend before the first."""

    HEADER = (
        f"{'epoch':>5} {'n':>4} {'reward':>8} {'q_value':>8} {'align':>6} {'polar':>6} "
        f"{'contacts':>8} {'train_success':>14} {'eval_success':>12} {'eval_t':>6} "
        f"{'eval_c':>6} {'wall_s':>7}"
    )
    LEGEND = (
        "reward: mean team reward per step; q_value: mean critic estimate (discounted return "
        "of the scaled reward, docs/training.md); contacts: robots in contact per robot-step; "
        "train_success: training episodes (with exploration noise) that reached the goal / "
        "episodes that ended this epoch; eval_success, eval_t (mean time to goal, s), eval_c "
        "(contacts per robot-minute): the policy without noise on held-out episodes after the "
        "epoch (as `flockzoo evaluate`), * marks a new best (checkpoints/best.pt)"
    )

    def __init__(self) -> None:
        self.lines = 0

    def __call__(self, row: dict[str, float]) -> None:
        from tqdm import tqdm

        if not self.lines:
            for line in textwrap.wrap(self.LEGEND, 96):
                tqdm.write(line)
            tqdm.write(self.HEADER)
        episodes = int(row["episodes"])
        success = (
            f"{row['train_success']:.2f} ({round(row['train_success'] * episodes)}/{episodes})"
            if episodes
            else "- (0/0)"
        )
        if math.isfinite(row.get("eval_success", math.nan)):
            best = row.get("best_epoch") == row["epoch"]
            eval_success = f"{row['eval_success']:.2f}{'*' if best else ' '}"
            time_to_goal = row["eval_time_to_goal"]
            eval_t = f"{time_to_goal:.1f}" if math.isfinite(time_to_goal) else "-"
            eval_c = f"{row['eval_contacts']:.2f}"
        else:
            eval_success, eval_t, eval_c = "- ", "-", "-"
        tqdm.write(
            f"{int(row['epoch']):>5} {int(row['agents']):>4} {row['reward']:>8.2f} "
            f"{row['q_value']:>8.3f} {row['alignment']:>6.3f} {row['polarization']:>6.3f} "
            f"{row['collisions']:>8.4f} {success:>14} {eval_success:>12} {eval_t:>6} "
            f"{eval_c:>6} {row['wall_time']:>7.1f}"
        )
        self.lines += 1


def _upgrade_run(args: argparse.Namespace) -> int:
    from flockzoo.training.checkpoint import run_lock, upgrade_legacy_run

    with run_lock(Path(args.run)):
        files = upgrade_legacy_run(Path(args.run))
    print(f"converted {len(files)} files in {args.run}")
    return 0


def _policy(args: argparse.Namespace, sensing):
    """(name, policy(obs, state)) from --checkpoint or --policy."""
    from flockzoo.baselines import make_policy

    if args.checkpoint:
        from flockzoo.training.policy import as_policy, load_actor

        _, actor = load_actor(args.checkpoint)
        return f"checkpoint {args.checkpoint}", as_policy(actor)
    return args.policy, make_policy(args.policy, sensing, seed=args.seed)


def _env_args(args: argparse.Namespace) -> dict[str, Any]:
    """Agents / scenario: from the checkpoint's config unless given on the command line."""
    agents, scenario, options = args.agents, args.scenario, {}
    if args.checkpoint:
        from flockzoo.training.checkpoint import load_checkpoint
        from flockzoo.training.config import TrainConfig
        from flockzoo.training.policy import checkpoint_path

        saved = TrainConfig.from_json(load_checkpoint(checkpoint_path(args.checkpoint))["config"])
        agents = agents or saved.agents
        scenario = scenario or saved.scenario
        options = dict(saved.env_options)
    return {"n_agents": agents or 9, "scenario": scenario or "open", **options}


def _evaluate(args: argparse.Namespace) -> int:
    from flockzoo.config import FlockConfig
    from flockzoo.evaluation import evaluate, format_table

    env_args = _env_args(args)
    known = FlockConfig.field_names()
    config = FlockConfig.from_options({k: v for k, v in env_args.items() if k in known})
    name, policy = _policy(args, config)
    result = evaluate(
        policy, episodes=args.episodes, seed=args.seed, max_cycles=args.max_cycles, **env_args
    )
    summary = result.summary()
    print(format_table(summary, f"{name} on {env_args['scenario']}, n={env_args['n_agents']}"))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(result.records[0]))
            writer.writeheader()
            writer.writerows(result.records)
        print(f"wrote {out}")
    return 0


def _render(args: argparse.Namespace) -> int:
    import torch

    from flockzoo.batched import INFO_KEYS, BatchedFlock
    from flockzoo.render import render_frame, save_gif, save_mp4

    env_args = _env_args(args)
    core = BatchedFlock(num_envs=1, max_cycles=args.max_cycles, **env_args)
    name, policy = _policy(args, core.config)
    obs = core.reset(seed=args.seed)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def frame() -> np.ndarray:
        return render_frame(
            core.scenario, core.world.poses[0].double().numpy(), core.config.robot_radius
        )

    frames, rows = [frame()], []
    from tqdm import tqdm

    start = time.perf_counter()
    with torch.no_grad(), tqdm(total=args.max_cycles, desc="render", unit="step") as bar:
        while True:
            result = core.step(policy(obs, core.state()))
            obs = result.obs
            info = {k: float(v[0]) for k, v in result.info.items()}
            rows.append({"step": len(rows) + 1, "reward": float(result.reward.mean()), **info})
            done = bool(result.terminated[0] | result.truncated[0])
            if len(rows) % args.frame_every == 0 or done:
                frames.append(frame())
            bar.update(1)
            if done:
                break
    elapsed = time.perf_counter() - start
    video = (
        save_mp4(frames, out, fps=args.fps)
        if out.suffix == ".mp4"
        else save_gif(frames, out, fps=args.fps)
    )
    metrics_path = out.with_suffix(".csv")
    with open(metrics_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    last = rows[-1]
    print(
        f"policy={name} scenario={env_args['scenario']} agents={env_args['n_agents']} "
        f"seed={args.seed}"
    )
    print(f"steps={len(rows)} wall={elapsed:.2f}s ({len(rows) / elapsed:.0f} steps/s)")
    print(f"{'metric':<20}{'final':>12}{'mean':>12}")
    for key in ("reward", *(k for k in INFO_KEYS if k not in ("goal_reached", "time"))):
        mean = float(np.mean([r[key] for r in rows]))
        print(f"{key:<20}{last[key]:>12.3f}{mean:>12.3f}")
    print(f"goal_reached={bool(last['goal_reached'])} time={last['time']:.1f}s")
    print(f"wrote {video} and {metrics_path}")
    return 0


def _add_policy_flags(parser: argparse.ArgumentParser, default_out: str | None) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", help="run folder or checkpoint file of a trained actor")
    source.add_argument(
        "--policy",
        choices=list(SCRIPTED),
        default="path",
        help="scripted policy: path = follow the path tangent, zero = wild motion, boids, "
        "vicsek, random (seeded by --seed), align = face the path tangent and stop",
    )
    parser.add_argument(
        "--agents", type=int, default=None, help="robots (default: the checkpoint's, else 9)"
    )
    parser.add_argument(
        "--scenario",
        default=None,
        help="scenario name or GeoJSON file (default: the checkpoint's, else open)",
    )
    parser.add_argument("--max-cycles", type=int, default=1000, help="episode length limit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=default_out, help="output file")


SCRIPTED = ("path", "zero", "boids", "vicsek", "random", "align")
"""Scripted policy names on the command line (:data:`flockzoo.baselines.NAMES`)."""


def _parse_policy_option(text: str) -> tuple[str, str, Any]:
    name, value = _parse_option(text)
    policy, dot, field = name.partition(".")
    if not dot or not field:
        raise argparse.ArgumentTypeError(
            f"--policy-option expects POLICY.FIELD=VALUE (e.g. boids.cohesion_weight=0.8), "
            f"got {text!r}"
        )
    return policy, field, value


def _parse_checkpoint(text: str) -> tuple[str, str]:
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"--checkpoint expects LABEL=RUN_DIR, got {text!r}")
    return label, path


def _checkpoint_factory(path: str):
    """A sweep factory for a trained actor: loaded once, the same for every cell and seed."""
    from flockzoo.training.policy import as_policy, load_actor

    _, actor = load_actor(path)
    policy = as_policy(actor)
    return lambda config, seed: policy


def _sweep(args: argparse.Namespace) -> int:
    from flockzoo.baselines import policy_factory
    from flockzoo.evaluation import run_sweep

    params: dict[str, dict[str, Any]] = {}
    for policy, field, value in args.policy_options:
        if policy not in args.policies:
            raise SystemExit(f"--policy-option {policy}.{field}: {policy!r} is not in --policies")
        params.setdefault(policy, {})[field] = value
    try:
        factories: dict[str, Any] = {
            p: policy_factory(p, **params.get(p, {})) for p in args.policies
        }
    except (TypeError, ValueError) as error:
        raise SystemExit(f"flockzoo sweep: {error}") from error
    for label, path in args.checkpoints:
        if label in factories:
            raise SystemExit(f"--checkpoint label {label!r} clashes with a policy name")
        factories[label] = _checkpoint_factory(path)
    report = run_sweep(
        args.out,
        factories,
        args.scenarios,
        args.agents,
        args.seeds,
        args.episodes,
        args.max_cycles,
        num_envs=args.num_envs,
        plots=args.plots,
        media=args.media,
        gif_every=args.gif_every,
        ray_address=args.ray_address,
        **dict(args.env_options),
    )
    print(report.table.to_markdown(legend=False))
    print(f"wrote {len(report.files)} files under {report.out} (table.csv, table.md, plots/, ...)")
    return 0


def _add_sweep_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policies",
        nargs="+",
        choices=list(SCRIPTED),
        default=list(SCRIPTED),
        help="scripted policies to compare (default: all)",
    )
    _add_checkpoint_option(parser, "also evaluate a trained actor under LABEL")
    parser.add_argument(
        "--policy-option",
        dest="policy_options",
        action="append",
        type=_parse_policy_option,
        default=[],
        metavar="POLICY.FIELD=VALUE",
        help="a controller parameter, e.g. boids.cohesion_weight=0.8 (repeatable; JSON value)",
    )
    parser.add_argument("--scenarios", nargs="+", default=["open"], help="names or GeoJSON files")
    parser.add_argument("--agents", nargs="+", type=int, default=[9], help="population sizes")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds (CI over)")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per seed")
    parser.add_argument("--max-cycles", type=int, default=1000, help="episode length limit")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel worlds per core")
    _add_env_option(parser, "a FlockConfig field for every cell")
    parser.add_argument("--out", default="runs/sweep", help="output folder")
    parser.add_argument(
        "--plots", action=argparse.BooleanOptionalAction, default=True, help="bar charts"
    )
    parser.add_argument(
        "--media",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="trajectory images and one GIF per policy",
    )
    parser.add_argument("--gif-every", type=int, default=5, help="GIF frame every k steps")
    parser.add_argument(
        "--ray-address",
        default=None,
        help="run the cells as Ray tasks (one per scenario x n x seed) on this cluster: auto, "
        "HOST:PORT or local; same table (needs the distributed extra, docs/distributed.md)",
    )


def parse_case(text: str) -> tuple[str, int]:
    """``SCENARIO:N`` (e.g. ``open:100``) -> (scenario, n); an argparse ``type``."""
    scenario, sep, n = text.rpartition(":")
    if not sep or not scenario or not n.isdigit():
        raise argparse.ArgumentTypeError(f"expected SCENARIO:N (e.g. open:100), got {text!r}")
    return scenario, int(n)


def _parse_range(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, bounds = text.partition("=")
    low, comma, high = bounds.partition(",")
    try:
        if not sep or not comma:
            raise ValueError
        return name, (float(low), float(high))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--range expects FIELD=LOW,HIGH (e.g. cohesion_weight=0,2), got {text!r}"
        ) from None


def _tune(args: argparse.Namespace) -> int:
    from flockzoo.evaluation.plots import bar_charts
    from flockzoo.evaluation.tuning import (
        DEFAULT_RANGES,
        Objective,
        SearchSpace,
        compare,
        plot_best_params,
        suite_markdown,
        tune_boids,
    )

    cases = [(s, n) for s in args.scenarios for n in args.agents] + list(args.cases)
    try:
        space = SearchSpace({**DEFAULT_RANGES, **dict(args.ranges)})
        objective = Objective(args.failure_time, args.collision_weight)
    except ValueError as error:
        raise SystemExit(f"flockzoo tune: {error}") from error
    extra: dict[str, Any] = {}
    for label, path in args.checkpoints:
        extra[label] = _checkpoint_factory(path)
    out = Path(args.out)
    start = time.perf_counter()
    result = tune_boids(
        cases, args.candidates, args.seeds, args.episodes, args.max_cycles, space=space,
        objective=objective, search_seed=args.search_seed, num_envs=args.num_envs,
        **dict(args.env_options),
    )  # fmt: skip
    search_s = time.perf_counter() - start
    files = result.write(out, args.tolerance)
    print(result.best_markdown(args.tolerance))
    compare_s = 0.0
    if args.confirm_seeds:
        start = time.perf_counter()
        table = compare(result, extra, args.confirm_seeds, args.episodes)
        compare_s = time.perf_counter() - start
        title = (f"held-out seeds {list(args.confirm_seeds)} x {args.episodes} episodes; "
                 f"max_cycles {args.max_cycles}")  # fmt: skip
        files += [
            table.to_csv(out / "table.csv"),
            table.seeds_to_csv(out / "seeds.csv"),
            table.write_markdown(out / "table.md", title=title),
        ]
        (out / "suite.md").write_text(suite_markdown(table), encoding="utf-8")
        files.append(out / "suite.md")
        print(suite_markdown(table))
        if args.plots:
            metrics = ("cost", "navigation_time", "success_rate", "collisions_per_robot_minute")
            files += bar_charts(table, out / "plots", metrics)
    if args.plots:
        files.append(plot_best_params(result, out / "plots" / "best_params.png"))
    meta = {
        "cases": [list(c) for c in result.cases],
        "candidates": args.candidates,
        "search_seeds": list(args.seeds),
        "confirm_seeds": list(args.confirm_seeds),
        "episodes_per_seed": args.episodes,
        "max_cycles": args.max_cycles,
        "search_seed": args.search_seed,
        "ranges": {k: list(v) for k, v in space.ranges.items()},
        "objective": dataclasses.asdict(objective),
        "checkpoints": dict(args.checkpoints),
        "env_options": dict(args.env_options),
        "wall_s": {"search": round(search_s, 1), "compare": round(compare_s, 1)},
    }
    (out / "tune.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    files.append(out / "tune.json")
    print(
        f"search {search_s:.0f} s, compare {compare_s:.0f} s; wrote {len(files)} files under {out}"
    )
    return 0


def _add_tune_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenarios", nargs="+", default=["open"], help="names or GeoJSON files (x --agents)"
    )
    parser.add_argument("--agents", nargs="+", type=int, default=[9], help="population sizes")
    parser.add_argument(
        "--case",
        dest="cases",
        action="append",
        type=parse_case,
        default=[],
        metavar="SCENARIO:N",
        help="an extra case beyond scenarios x agents, e.g. open:100 (repeatable)",
    )
    parser.add_argument("--candidates", type=int, default=32, help="settings, defaults included")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="search seeds")
    parser.add_argument(
        "--confirm-seeds",
        nargs="*",
        type=int,
        default=[100, 101, 102],
        help="fresh seeds for the default/overall/tuned comparison (none: skip it)",
    )
    parser.add_argument("--episodes", type=int, default=4, help="episodes per seed")
    parser.add_argument("--max-cycles", type=int, default=1000, help="episode length limit")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel worlds per core")
    parser.add_argument("--search-seed", type=int, default=0, help="seeds the random sample")
    parser.add_argument(
        "--range",
        dest="ranges",
        action="append",
        type=_parse_range,
        default=[],
        metavar="FIELD=LOW,HIGH",
        help="override or add a BoidsParams search range (repeatable)",
    )
    parser.add_argument(
        "--failure-time", type=float, default=200.0, help="cost [s] of an episode that fails"
    )
    parser.add_argument(
        "--collision-weight", type=float, default=1.0, help="cost [s] per contact/robot/min"
    )
    parser.add_argument(
        "--tolerance", type=float, default=1.0, help="cost gap [s] counted as a near-tie"
    )
    _add_checkpoint_option(parser, "also compare a trained actor under LABEL")
    _add_env_option(parser, "a FlockConfig field for every case")
    parser.add_argument("--out", default="runs/tune", help="output folder")
    parser.add_argument(
        "--plots", action=argparse.BooleanOptionalAction, default=True, help="PNG figures"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flockzoo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--traceback",
        action="store_true",
        help="show the full traceback of an error (accepted anywhere on the command line)",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train DDPG (paper defaults); --resume RUN_DIR")
    _add_train_flags(train)
    train.set_defaults(func=_train)

    evaluate = sub.add_parser("evaluate", help="metrics of a checkpoint or scripted policy")
    _add_policy_flags(evaluate, default_out=None)
    evaluate.add_argument("--episodes", type=int, default=8, help="episodes (parallel worlds)")
    evaluate.set_defaults(func=_evaluate)

    sweep = sub.add_parser(
        "sweep", help="policies x scenarios x sizes x seeds -> table.csv/md, plots, GIFs"
    )
    _add_sweep_flags(sweep)
    sweep.set_defaults(func=_sweep)

    tune = sub.add_parser(
        "tune", help="random search of boids weights per case; tuned vs default vs checkpoints"
    )
    _add_tune_flags(tune)
    tune.set_defaults(func=_tune)

    upgrade = sub.add_parser(
        "upgrade-run",
        help="convert a run folder of an older flockzoo (pickled checkpoints) to data files",
        description="Rewrite the pickled checkpoints and replay chunks of a run folder written "
        "by an older flockzoo in the current data-only format. This unpickles them, which can "
        "run code: only for runs you trust.",
    )
    upgrade.add_argument("run", metavar="RUN_DIR", help="run folder")
    upgrade.add_argument(
        "--trust-pickle", action="store_true", required=True, help="I trust these files"
    )
    upgrade.set_defaults(func=_upgrade_run)

    for name in ("render", "rollout"):
        render = sub.add_parser(name, help="record one episode as GIF/MP4 and print its metrics")
        _add_policy_flags(render, default_out="runs/rollout/rollout.gif")
        render.add_argument("--frame-every", type=int, default=4, help="record every k-th step")
        render.add_argument("--fps", type=int, default=10)
        render.set_defaults(func=_render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command. Errors flockzoo raises about its input print one line
    (``flockzoo: error: ...``) and return 2; ``--traceback`` (anywhere) shows the full one."""
    argv = list(sys.argv[1:] if argv is None else argv)
    traceback = "--traceback" in argv
    argv = [a for a in argv if a != "--traceback"]
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except Exception as error:
        if traceback or not _is_input_error(error):
            raise
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"flockzoo: error: {message} (--traceback shows where)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if traceback:
            raise
        print("\nflockzoo: interrupted", file=sys.stderr)
        return 130


def _is_input_error(error: BaseException) -> bool:
    """A CheckpointError, or a ValueError / TypeError / OSError / ImportError raised by
    flockzoo's own code (a bad argument, file or missing extra: the message names it), as
    opposed to a failure deep inside a dependency, which keeps its traceback."""
    from flockzoo.training.checkpoint import CheckpointError

    if isinstance(error, CheckpointError):
        return True
    if not isinstance(error, (ValueError, TypeError, OSError, ImportError)):
        return False
    tb = error.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    package = str(Path(__file__).resolve().parent)
    return tb is not None and str(Path(tb.tb_frame.f_code.co_filename).resolve()).startswith(
        package
    )


if __name__ == "__main__":
    sys.exit(main())
