"""One typed spec per job: what a command line, a library call and a Ray task all take.

Each spec is a frozen dataclass whose field docstrings are the command line's help text
(plain text: `flockzoo sweep --help` prints them as they are). The CLI (`flockzoo.cli`)
is generated from them with tyro; the library runs them:

* [`SweepSpec`][flockzoo.specs.SweepSpec] ->
  [`flockzoo.evaluation.run_sweep`][flockzoo.evaluation.run_sweep] (`flockzoo sweep`);
* [`TuneSpec`][flockzoo.specs.TuneSpec] ->
  [`flockzoo.evaluation.run_tuning`][flockzoo.evaluation.run_tuning] (`flockzoo tune`);
* [`EvalSpec`][flockzoo.specs.EvalSpec] ->
  [`flockzoo.evaluation.run_evaluation`][flockzoo.evaluation.run_evaluation] (`flockzoo evaluate`);
* [`RenderSpec`][flockzoo.specs.RenderSpec] ->
  [`flockzoo.evaluation.run_render`][flockzoo.evaluation.run_render] (`flockzoo render`);
* [`BenchSpec`][flockzoo.specs.BenchSpec] ->
  [`flockzoo.bench.run_bench`][flockzoo.bench.run_bench] (`flockzoo bench`);
* [`flockzoo.training.TrainConfig`][flockzoo.training.TrainConfig] ->
  [`flockzoo.training.train`][flockzoo.training.train] (`flockzoo train`).

The option types below ([`EnvOptions`][flockzoo.specs.EnvOptions],
[`ActorOptions`][flockzoo.specs.ActorOptions],
[`Checkpoints`][flockzoo.specs.Checkpoints], ...) carry how a field is spelled on the command line
(`--env-option KEY=VALUE`, repeatable); to Python they are plain dicts and tuples.
[`spec_from_dict`][flockzoo.specs.spec_from_dict] builds a spec from a JSON or YAML mapping (what
`--config FILE` reads). This module imports nothing of flockzoo, so every layer can import it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TypeVar

import tyro

from flockzoo._threads import SCORING_THREADS

ScriptedName = Literal[
    "path",
    "field",
    "zero",
    "boids",
    "tuned_boids",
    "lookahead_boids",
    "vicsek",
    "random",
    "align",
]

SCRIPTED: tuple[ScriptedName, ...] = ("path", "zero", "boids", "vicsek", "random", "align")
"""The scripted policies a sweep compares by default (every name of flockzoo.baselines.NAMES
but `tuned_boids`, which is `boids` with other defaults, and `lookahead_boids`, which needs the
env option `path_lookahead`)."""
NAMED: tuple[ScriptedName, ...] = (*SCRIPTED, "field", "tuned_boids", "lookahead_boids")
"""Scripted policy names a spec accepts (the same as flockzoo.baselines.NAMES)."""

Case = tuple[str, int]
"""(scenario, population size n): one case of a tuning run."""


def parse_option(text: str, flag: str = "--env-option") -> tuple[str, Any]:
    """`KEY=VALUE` -> (key, value), VALUE parsed as JSON where it is JSON, else a string."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"{flag} expects KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def parse_checkpoint(text: str) -> tuple[str, str]:
    """`LABEL=RUN_DIR` -> (label, run folder)."""
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        raise ValueError(f"--checkpoint expects LABEL=RUN_DIR, got {text!r}")
    return label, path


def parse_policy_option(text: str) -> tuple[str, str, Any]:
    """`POLICY.FIELD=VALUE` -> (policy, field, value)."""
    name, value = parse_option(text, "--policy-option")
    policy, dot, name_of_field = name.partition(".")
    if not dot or not policy or not name_of_field:
        raise ValueError(
            f"--policy-option expects POLICY.FIELD=VALUE (e.g. boids.cohesion_weight=0.8), "
            f"got {text!r}"
        )
    return policy, name_of_field, value


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """`FIELD=LOW,HIGH` -> (field, (low, high))."""
    name, sep, bounds = text.partition("=")
    low, comma, high = bounds.partition(",")
    try:
        if not sep or not comma or not name:
            raise ValueError
        return name, (float(low), float(high))
    except ValueError:
        raise ValueError(
            f"--range expects FIELD=LOW,HIGH (e.g. cohesion_weight=0,2), got {text!r}"
        ) from None


def parse_case(text: str) -> Case:
    """`SCENARIO:N` (e.g. `open:100`) -> (scenario, n); also an argparse `type`."""
    scenario, sep, n = text.rpartition(":")
    if not sep or not scenario or not n.isdigit():
        raise ValueError(f"expected SCENARIO:N (e.g. open:100), got {text!r}")
    return scenario, int(n)


def _repeated(
    metavar: str,
    parse: Callable[[str], Any],
    to_text: Callable[[Any], list[str]],
    merge: Callable[[list[Any]], Any] | None,
    kind: type,
) -> tyro.constructors.PrimitiveConstructorSpec:
    """A repeatable flag, one `metavar` token each. tyro merges the values of a dict field
    (`merge` builds a one-entry dict) and appends those of a tuple field (`merge` is None:
    the item itself)."""

    def from_tokens(tokens: list[str]) -> Any:
        item = parse(tokens[0])
        return item if merge is None else merge([item])

    return tyro.constructors.PrimitiveConstructorSpec(
        nargs=1,
        metavar=metavar,
        instance_from_str=from_tokens,
        is_instance=lambda value: isinstance(value, kind),
        str_from_instance=to_text,
        _action="append",
    )


def _flat(pairs: list[tuple[str, str, Any]]) -> dict[str, Any]:
    """One `--policy-option` as `{"POLICY.FIELD": value}`: tyro merges the flags' dicts
    shallowly (`dict.update`), so a nested `{policy: {field: value}}` per flag would keep only
    the last field of each policy; [`nest_policy_options`][flockzoo.specs.nest_policy_options]
    folds the flat keys back."""
    return {f"{policy}.{name}": value for policy, name, value in pairs}


def nest_policy_options(options: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """`{policy: {field: value}}` from nested entries (a JSON or YAML config) and flat
    `"POLICY.FIELD"` ones (the command line), merged field by field."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in options.items():
        if isinstance(value, Mapping):
            out.setdefault(key, {}).update(value)
            continue
        policy, dot, name = key.partition(".")
        if not dot or not policy or not name:
            raise ValueError(
                f"policy_options: {key!r}={value!r} is neither POLICY: {{FIELD: VALUE}} nor "
                "POLICY.FIELD: VALUE"
            )
        out.setdefault(policy, {})[name] = value
    return out


EnvOptions = Annotated[
    dict[str, Any],
    _repeated("KEY=VALUE", parse_option, lambda d: [f"{k}={json.dumps(v)}" for k, v in d.items()],
              dict, dict),
    tyro.conf.arg(name="env-option"),
]  # fmt: skip
"""FlockConfig fields (and scenario_seed, backend, device, dtype): `--env-option KEY=VALUE`,
repeatable, VALUE read as JSON."""

ActorOptions = Annotated[
    dict[str, Any],
    _repeated("KEY=VALUE", functools.partial(parse_option, flag="--actor-option"),
              lambda d: [f"{k}={json.dumps(v)}" for k, v in d.items()], dict, dict),
    tyro.conf.arg(name="actor-option"),
]  # fmt: skip
"""Options of the chosen actor (e.g. the residual actor's scale): `--actor-option KEY=VALUE`,
repeatable, VALUE read as JSON."""

Checkpoints = Annotated[
    dict[str, str],
    _repeated("LABEL=RUN_DIR", parse_checkpoint, lambda d: [f"{k}={v}" for k, v in d.items()],
              dict, dict),
    tyro.conf.arg(name="checkpoint"),
]  # fmt: skip
"""Trained actors by label: `--checkpoint LABEL=RUN_DIR`, repeatable."""

PolicyOptions = Annotated[
    dict[str, dict[str, Any]],
    _repeated("POLICY.FIELD=VALUE", parse_policy_option,
              lambda d: [f"{p}.{k}={json.dumps(v)}" for p, kv in d.items() for k, v in kv.items()],
              _flat, dict),
    tyro.conf.arg(name="policy-option"),
]  # fmt: skip
"""Controller parameters by policy: `--policy-option boids.cohesion_weight=0.8`."""

Ranges = Annotated[
    dict[str, tuple[float, float]],
    _repeated("FIELD=LOW,HIGH", parse_range,
              lambda d: [f"{k}={lo},{hi}" for k, (lo, hi) in d.items()], dict, dict),
    tyro.conf.arg(name="range"),
]  # fmt: skip
"""Search ranges by BoidsParams field: `--range cohesion_weight=0,2`."""

Cases = Annotated[
    tuple[Case, ...],
    _repeated("SCENARIO:N", parse_case, lambda cases: [f"{s}:{n}" for s, n in cases],
              None, tuple),
    tyro.conf.arg(name="case"),
]  # fmt: skip
"""Extra (scenario, n) cases: `--case open:100`, repeatable."""


def _positive(spec: object, *names: str) -> None:
    for name in names:
        value = getattr(spec, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{type(spec).__name__}.{name} must be an int >= 1, got {value!r}")


def _distinct(spec: object, name: str) -> None:
    values = list(getattr(spec, name))
    if len(set(values)) != len(values):
        raise ValueError(f"{type(spec).__name__}.{name} must be distinct, got {values}")


@dataclass(frozen=True)
class SweepSpec:
    """Scripted policies (and trained actors) x scenarios x population sizes x seeds: one
    table with means and 95 percent confidence intervals over seeds, bar charts, trajectory
    images and one GIF per policy."""

    policies: tuple[ScriptedName, ...] = SCRIPTED
    """Scripted policies to compare (default: path zero boids vicsek random align; field,
    tuned_boids and lookahead_boids on request). path follows the path tangent, zero is wild
    motion, random is seeded by the seed, align faces the path tangent and stops."""
    checkpoints: Checkpoints = field(default_factory=dict)
    """Also evaluate a trained actor (run folder, checkpoint file or pretrained:NAME) under
    LABEL."""
    policy_options: PolicyOptions = field(default_factory=dict)
    """A controller parameter, e.g. boids.cohesion_weight=0.8 (VALUE read as JSON)."""
    scenarios: tuple[str, ...] = ("open",)
    """Registered scenario names or GeoJSON files."""
    agents: tuple[int, ...] = (9,)
    """Population sizes."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds; the confidence interval is over them (two or more)."""
    episodes: int = 4
    """Episodes per seed (parallel worlds)."""
    max_cycles: int = 1000
    """Episode length limit, in steps."""
    num_envs: int | None = None
    """Parallel worlds per core (default: episodes)."""
    env_options: EnvOptions = field(default_factory=dict)
    """A FlockConfig field for every cell (VALUE read as JSON)."""
    out: str = "runs/sweep"
    """Output folder."""
    plots: bool = True
    """Bar charts per metric."""
    media: bool = True
    """Trajectory images and one GIF per policy."""
    gif_every: int = 5
    """GIF frame every k steps."""
    progress: bool = True
    """Show progress bars."""
    ray_address: str | None = None
    """Run the cells as Ray tasks (one per scenario x n x seed) on this cluster: auto,
    HOST:PORT or local; the same table (needs the distributed extra, docs/distributed.md)."""

    def __post_init__(self) -> None:
        _positive(self, "episodes", "max_cycles", "gif_every")
        if self.num_envs is not None:
            _positive(self, "num_envs")
        if not self.scenarios or not self.agents or not self.seeds:
            raise ValueError("SweepSpec needs at least one scenario, population size and seed")
        _distinct(self, "seeds")
        object.__setattr__(self, "policy_options", nest_policy_options(self.policy_options))
        for policy in self.policy_options:
            if policy not in self.policies:
                raise ValueError(
                    f"SweepSpec.policy_options: {policy!r} is not in policies {list(self.policies)}"
                )
        clash = sorted(set(self.checkpoints) & set(self.policies))
        if clash:
            raise ValueError(f"SweepSpec.checkpoints: label(s) {clash} clash with policy names")
        _freeze(self)


@dataclass(frozen=True)
class TuneSpec:
    """Random search over the boids weights per (scenario, n), then default, best-overall and
    per-case tuned boids (and trained actors) on fresh seeds."""

    scenarios: tuple[str, ...] = ("open",)
    """Registered scenario names or GeoJSON files (crossed with agents)."""
    agents: tuple[int, ...] = (9,)
    """Population sizes (crossed with scenarios)."""
    cases: Cases = ()
    """An extra case beyond scenarios x agents, e.g. open:100."""
    candidates: int = 32
    """Boids settings to try, the defaults included."""
    seeds: tuple[int, ...] = (0, 1)
    """Search seeds (the same for every candidate and case)."""
    confirm_seeds: tuple[int, ...] = (100, 101, 102)
    """Fresh seeds for the default / best-overall / tuned comparison (none: skip it)."""
    episodes: int = 4
    """Episodes per seed (parallel worlds)."""
    max_cycles: int = 1000
    """Episode length limit, in steps."""
    num_envs: int | None = None
    """Parallel worlds per core (default: episodes)."""
    search_seed: int = 0
    """Seeds the random sample of settings."""
    ranges: Ranges = field(default_factory=dict)
    """Override or add a BoidsParams search range."""
    failure_time: float = 200.0
    """Cost in seconds of an episode that fails."""
    collision_weight: float = 1.0
    """Cost in seconds per contact per robot-minute."""
    tolerance: float = 1.0
    """Cost gap in seconds counted as a near-tie."""
    checkpoints: Checkpoints = field(default_factory=dict)
    """Also compare a trained actor (run folder, checkpoint file or pretrained:NAME) under
    LABEL."""
    env_options: EnvOptions = field(default_factory=dict)
    """A FlockConfig field for every case (VALUE read as JSON)."""
    out: str = "runs/tune"
    """Output folder."""
    plots: bool = True
    """PNG figures."""
    progress: bool = True
    """Show progress bars."""

    def __post_init__(self) -> None:
        _positive(self, "candidates", "episodes", "max_cycles")
        if self.num_envs is not None:
            _positive(self, "num_envs")
        _distinct(self, "seeds")
        _distinct(self, "confirm_seeds")
        if not self.all_cases:
            raise ValueError("TuneSpec needs at least one case (scenarios x agents, or cases)")
        _freeze(self)

    @property
    def all_cases(self) -> list[Case]:
        """scenarios x agents, then the extra cases."""
        return [(s, int(n)) for s in self.scenarios for n in self.agents] + [
            (s, int(n)) for s, n in self.cases
        ]


@dataclass(frozen=True)
class EpisodeSpec:
    """What [`EvalSpec`][flockzoo.specs.EvalSpec] and [`RenderSpec`][flockzoo.specs.RenderSpec]
    share: the policy (a trained checkpoint or a scripted policy) and the episodes it acts in.

    The base of the two specs, not a command of its own; each may give `seed` its own default.
    Fields appear on the command line in this order, before the command's own.
    """

    checkpoint: str | None = None
    """Run folder or checkpoint file of a trained actor, or pretrained:NAME (a shipped
    policy, flockzoo.pretrained.names()), instead of policy."""
    policy: ScriptedName | None = None
    """Scripted policy (default path): path follows the path tangent, zero is wild motion,
    boids, vicsek, random (seeded by seed), align faces the path tangent and stops."""
    agents: int | None = None
    """Robots (default: the checkpoint's, else 9)."""
    scenario: str | None = None
    """Scenario name or GeoJSON file (default: the checkpoint's, else open)."""
    max_cycles: int = 1000
    """Episode length limit, in steps."""
    seed: int = 0
    """Seed of the spawn layout (and of the random policy)."""
    env_options: EnvOptions = field(default_factory=dict)
    """A FlockConfig field of the env the episodes run in (VALUE read as JSON), e.g.
    path_lookahead=4.0 for lookahead_boids, or version=0 for flock_v0. A checkpoint's
    observation and action interface (lidar beams and ranges, path_lookahead, action_frame,
    state channels) always applies; its training-only options (reward weights,
    per_agent_reward) do not, so the reward reported is the env's as evaluated."""

    def __post_init__(self) -> None:
        """Check the policy source (a checkpoint or a known scripted policy, not both), and
        that `agents` and `max_cycles` are positive.

        Raises:
            ValueError: naming the spec's class and the field.
        """
        if self.checkpoint is not None and self.policy is not None:
            raise ValueError(
                f"{type(self).__name__}: give a checkpoint or a policy, not both "
                f"(checkpoint={self.checkpoint!r}, policy={self.policy!r})"
            )
        if self.policy is not None and self.policy not in NAMED:
            raise ValueError(
                f"{type(self).__name__}.policy must be one of {list(NAMED)}, got {self.policy!r}"
            )
        if self.agents is not None:
            _positive(self, "agents")
        _positive(self, "max_cycles")


@dataclass(frozen=True)
class EvalSpec(EpisodeSpec):
    """Metrics of a checkpoint or a scripted policy over parallel episodes."""

    seed: int = 2_000_000_000
    """Seed of the spawn layouts (and of the random policy). The default is far from every
    training seed (seed + 1000 k) and from the in-training evaluation's eval_seed (10 to the
    9), so a trained policy is scored on episodes it never saw."""
    episodes: int = 8
    """Episodes (parallel worlds)."""
    out: str | None = None
    """CSV file for the per-episode records (default: none)."""
    threads: int = SCORING_THREADS
    """torch threads while the policy acts: a learned policy's episodes depend on the count,
    and 1 is the trainer's (its in-training evaluation scores at 1 too)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self, "episodes", "threads")


@dataclass(frozen=True)
class RenderSpec(EpisodeSpec):
    """One episode of a checkpoint or a scripted policy as a GIF (or MP4), with a per-step
    metrics CSV beside it."""

    out: str = "runs/render/episode.gif"
    """Video file: .gif, or .mp4 (needs the render extra); the metrics CSV goes beside it."""
    frame_every: int = 4
    """Record every k-th step."""
    fps: int = 10
    """Frames per second of the video."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self, "frame_every", "fps")


@dataclass(frozen=True)
class BenchSpec:
    """Score a scripted policy, a run folder or a shipped policy on the benchmark's tasks
    (held-out maps and spawns): scores.csv (one row per task and the IQM across tasks, 95
    percent bootstrap intervals), scores.json, a plot. A task already scored in OUT is not
    run again. --list prints the tasks."""

    list: bool = False
    """Print the tasks (name, description, n, headroom) and exit."""
    policy: ScriptedName | None = None
    """Scripted policy to score (field, tuned_boids, lookahead_boids, ...)."""
    checkpoint: str | None = None
    """Run folder or checkpoint file of a trained actor, or pretrained:NAME, instead of
    policy."""
    tasks: tuple[str, ...] = ()
    """Task names (default: all; see --list)."""
    episodes: int = 8
    """Episodes per seed and task, dealt round-robin over the task's held-out maps."""
    seeds: tuple[int, ...] = (0, 1)
    """Evaluation seeds (spawn layouts and the policy's own seed), 0 to 999."""
    env_options: EnvOptions = field(default_factory=dict)
    """An observation or action option of the policy (path_lookahead, lidar_beams, ...; a
    checkpoint's own always apply); the task's options are fixed."""
    label: str | None = None
    """Name of the policy in the files (default: the policy or checkpoint)."""
    out: str = "runs/bench"
    """Output folder (a rerun into it skips the tasks it holds)."""
    plots: bool = True
    """scores.png: score per task with intervals, the references beside."""
    progress: bool = True
    """Show a progress bar."""
    threads: int = SCORING_THREADS
    """torch threads while the policy acts: a learned policy's episodes depend on the count,
    and 1 is the trainer's, so a checkpoint scores here as its in-training evaluation did."""

    def __post_init__(self) -> None:
        if self.policy is not None and self.checkpoint is not None:
            raise ValueError(
                f"BenchSpec: give a policy or a checkpoint, not both (policy={self.policy!r}, "
                f"checkpoint={self.checkpoint!r})"
            )
        if self.policy is not None and self.policy not in NAMED:
            raise ValueError(f"BenchSpec.policy must be one of {list(NAMED)}, got "
                             f"{self.policy!r}")  # fmt: skip
        _positive(self, "episodes", "threads")
        if not self.seeds:
            raise ValueError("BenchSpec.seeds needs at least one seed")
        _distinct(self, "seeds")
        for seed in self.seeds:
            if not isinstance(seed, int) or not 0 <= seed <= 999:
                raise ValueError(f"BenchSpec.seeds must be ints in [0, 999], got {seed!r}")
        _distinct(self, "tasks")
        _freeze(self)


def _freeze(spec: object) -> None:
    """Lists given by a library call become tuples, so a spec compares and prints the same
    however it was built."""
    for f in dataclasses.fields(spec):  # type: ignore[arg-type]
        value = getattr(spec, f.name)
        if isinstance(value, list):
            object.__setattr__(spec, f.name, tuple(value))


Spec = TypeVar("Spec")


def spec_from_dict(cls: type[Spec], data: Mapping[str, Any], source: str = "config") -> Spec:
    """A spec from a JSON/YAML mapping: lists become tuples where the field is a tuple, an
    unknown key is a ValueError naming `source`. A mapping with a "spec" entry (the
    sweep.json / tune.json a run writes) is read from that entry."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a mapping of {cls.__name__} fields, got "
                         f"{type(data).__name__}")  # fmt: skip
    if "spec" in data and isinstance(data["spec"], Mapping):
        data = data["spec"]
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{source}: unknown {cls.__name__} field(s) {unknown}")
    return cls(**{k: _coerce(hints[k], v) for k, v in data.items()})


def _coerce(hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is tuple and isinstance(value, (list, tuple)):
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        if len(args) == len(value):
            return tuple(_coerce(a, v) for a, v in zip(args, value, strict=True))
        return tuple(value)
    if origin is dict and isinstance(value, Mapping) and len(args) == 2:
        return {k: _coerce(args[1], v) for k, v in value.items()}
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        for arg in args:
            if typing.get_origin(arg) in (tuple, dict):
                return _coerce(arg, value)
    return value


MAX_CONFIG_BYTES = 2**20
"""Largest `--config` file read [bytes] (1 MiB); a FIFO or device is refused unread."""


def load_spec(cls: type[Spec], path: str) -> Spec:
    """[`spec_from_dict`][flockzoo.specs.spec_from_dict] of a JSON or YAML file (.yaml / .yml read
    with PyYAML). A spec class with a `migrate_file` static method (TrainConfig: a saved run
    config's schema migration) has the mapping rewritten by it first."""
    from pathlib import Path

    from flockzoo._files import FileRefused, read_text

    file = Path(path)
    try:
        text = read_text(file, MAX_CONFIG_BYTES, limit_name="MAX_CONFIG_BYTES")
    except FileRefused as error:
        raise ValueError(f"--config {error}") from None
    except OSError as error:
        raise OSError(f"--config {path}: cannot read it ({error.strerror or error})") from None
    try:
        if file.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as error:  # a syntax error of either format
        kind = file.suffix[1:] or "JSON"
        raise ValueError(f"--config {path}: not valid {kind}: {error}") from None
    data = data if data is not None else {}
    prepare: Callable[[dict[str, Any]], dict[str, Any]] | None = getattr(cls, "migrate_file", None)
    if prepare is not None and isinstance(data, dict):
        try:
            data = prepare(data)
        except ValueError as error:
            raise ValueError(f"--config {path}: {error}") from None
    return spec_from_dict(cls, data, f"--config {path}")


def to_json_dict(spec: object) -> dict[str, Any]:
    """The spec's fields as JSON-ready data (tuples as lists); what a run folder stores."""
    return json.loads(json.dumps(dataclasses.asdict(spec), default=str))  # type: ignore[call-overload]
