"""The benchmark's tasks: named, frozen, validated definitions of what a policy is scored on.

A [`TaskSpec`][flockzoo.bench.tasks.TaskSpec] fixes everything that decides a score: the env
version and options, the map family, the population n, the episode length, the training map
seeds a learner may use and the disjoint held-out maps and spawns it is scored on. A task is
a promise: changing any of these makes a new task name, never a new meaning of an old one
([`SUITE_VERSION`][flockzoo.bench.tasks.SUITE_VERSION] counts the changes of the suite).

Map seeds: seeded families (the `procedural` maps) train on seeds below
[`EVAL_SEED_START`][flockzoo.scenarios.procedural.EVAL_SEED_START] and are scored on the
listed seeds from it upwards. A fixed map (`open`) has one map; only its spawns are held out.
Spawn seeds of the scored episodes start at
[`EVAL_SPAWN_START`][flockzoo.bench.tasks.EVAL_SPAWN_START], far from every training seed.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from flockzoo.config import FlockConfig
from flockzoo.scenarios import is_seeded, names
from flockzoo.scenarios.procedural import EVAL_SEED_START

SUITE_VERSION = 1
"""Version of the task suite (names, maps and options as defined here)."""

EVAL_SPAWN_START = 2_000_000_000
"""First spawn seed of the scored episodes (the default seed of `flockzoo evaluate`): spawn
seed `EVAL_SPAWN_START + 1000 * seed + map index` for evaluation seed `seed` (0 to 999)."""

MAX_SEED = 999
"""Largest evaluation seed index (spawn seeds of two seeds never meet)."""

NO_LEARNING_HEADROOM = 0.05
"""A task whose best scripted reference scores within this of the bound (1 - score) is
labelled as not needing learning."""

TRAIN_MAPS = range(0, EVAL_SEED_START)
"""The training map seeds of a seeded family: every seed below EVAL_SEED_START (what the env's
`map_seeds="train"` draws from)."""


@dataclass(frozen=True)
class TaskSpec:
    """One task of the benchmark (frozen; every field checked at construction)."""

    name: str
    """Task name (lower case, digits and '-')."""
    description: str
    """One line: what the task tests."""
    scenario: str
    """Registered scenario: a built-in map or a `procedural_<kind>` / `procedural` family."""
    n_agents: int
    """Robots."""
    max_cycles: int = 1000
    """Steps before truncation."""
    version: int = 1
    """flock_vN task version."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """FlockConfig options of the task (beyond the version and the defaults)."""
    train_maps: range = range(0)
    """Map seeds a learner may train on (empty for a fixed map)."""
    eval_maps: tuple[int, ...] = ()
    """Held-out map seeds the task is scored on (empty for a fixed map)."""
    min_route_ratio: float = 1.0
    """Only maps whose shortest route from the spawn centre is at least this many times the
    straight line to the goal belong to the task (1: every map of the family)."""
    spawn_start: int = EVAL_SPAWN_START
    """First spawn seed of the scored episodes."""

    def __post_init__(self) -> None:
        def fail(name: str, why: str) -> None:
            raise ValueError(f"TaskSpec({self.name!r}).{name} {why}, got {getattr(self, name)!r}")

        if not self.name or not all(c.islower() or c.isdigit() or c == "-" for c in self.name):
            fail("name", "must be non-empty lower case letters, digits and '-'")
        if not self.description or "\n" in self.description:
            fail("description", "must be one non-empty line")
        if self.scenario not in names():
            fail("scenario", f"must be a registered scenario {sorted(names())}")
        for name in ("n_agents", "max_cycles", "version"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1:
                fail(name, "must be an int >= 1")
        if self.version != 1:
            fail("version", "must be 1 (the suite is defined on flock_v1)")
        reserved = {"version", "max_cycles", "scenario_seed", "map_seeds"}
        unknown = sorted(set(self.env_options) - set(FlockConfig.field_names()))
        if unknown or reserved & set(self.env_options):
            fail("env_options", f"must be FlockConfig fields other than {sorted(reserved)}")
        FlockConfig.from_options({**self.env_options, "version": self.version})  # ranges
        if not isinstance(self.train_maps, range) or self.train_maps.step != 1:
            fail("train_maps", "must be a range of step 1")
        if not isinstance(self.eval_maps, tuple) or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in self.eval_maps
        ):
            fail("eval_maps", "must be a tuple of ints")
        if len(set(self.eval_maps)) != len(self.eval_maps):
            fail("eval_maps", "must be distinct")
        if self.seeded:
            if not self.eval_maps or not len(self.train_maps):
                fail("eval_maps", "and train_maps must be non-empty for a seeded family")
            if self.train_maps.start < 0 or self.train_maps.stop > EVAL_SEED_START:
                fail("train_maps", f"must lie in [0, EVAL_SEED_START = {EVAL_SEED_START})")
            if min(self.eval_maps) < EVAL_SEED_START:
                fail("eval_maps", f"must be >= EVAL_SEED_START = {EVAL_SEED_START}")
        elif self.eval_maps or len(self.train_maps):
            fail("eval_maps", "and train_maps must be empty for a fixed map")
        if set(self.eval_maps) & set(self.train_maps):  # also checked by the ranges above
            fail("eval_maps", "must be disjoint from train_maps")
        if not math.isfinite(self.min_route_ratio) or self.min_route_ratio < 1.0:
            fail("min_route_ratio", "must be a finite number >= 1")
        if self.min_route_ratio > 1.0 and not self.seeded:
            fail("min_route_ratio", "needs a seeded family")
        if not isinstance(self.spawn_start, int) or self.spawn_start < EVAL_SPAWN_START:
            fail("spawn_start", f"must be an int >= EVAL_SPAWN_START = {EVAL_SPAWN_START}")
        object.__setattr__(self, "env_options", dict(self.env_options))

    @property
    def seeded(self) -> bool:
        """Whether the task's maps are drawn from seeds (a procedural family)."""
        return is_seeded(self.scenario)

    @property
    def maps(self) -> tuple[int | None, ...]:
        """The map seeds the task is scored on (None: the one fixed map)."""
        return self.eval_maps if self.seeded else (None,)

    def env_kwargs(self, **interface: Any) -> dict[str, Any]:
        """Keyword arguments of a [`BatchedFlock`][flockzoo.batched.BatchedFlock] (or
        `flock_v1.parallel_env`) of the task, plus a policy's observation / action
        `interface` options (`flockzoo.config.POLICY_INTERFACE`: they change what a policy
        reads, not the task).

        Raises:
            ValueError: an `interface` option that is not a POLICY_INTERFACE field.
        """
        from flockzoo.config import POLICY_INTERFACE

        other = sorted(set(interface) - set(POLICY_INTERFACE))
        if other:
            raise ValueError(
                f"task {self.name!r}: option(s) {other} would change the task; a policy may "
                f"only set its interface options {list(POLICY_INTERFACE)}"
            )
        return {
            "n_agents": self.n_agents,
            "scenario": self.scenario,
            "max_cycles": self.max_cycles,
            "version": self.version,
            **self.env_options,
            **interface,
        }

    def config(self, **interface: Any) -> FlockConfig:
        """The task's [`FlockConfig`][flockzoo.config.FlockConfig] (with a policy's
        `interface` options, as `env_kwargs`): what a policy is built for, without the
        env-only keywords (n_agents, scenario)."""
        kwargs = self.env_kwargs(**interface)
        return FlockConfig.from_options(
            {k: v for k, v in kwargs.items() if k in FlockConfig.field_names()}
        )

    def spawn_seed(self, seed: int, map_index: int) -> int:
        """Spawn seed of the episodes of evaluation seed `seed` on map number `map_index`."""
        if not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise ValueError(f"evaluation seed must be an int in [0, {MAX_SEED}], got {seed!r}")
        return self.spawn_start + 1000 * seed + map_index

    def episode_maps(self, episodes: int, seed_index: int = 0) -> list[tuple[int, int | None, int]]:
        """(map index, map seed, episodes on it) for `episodes` episodes of the `seed_index`-th
        evaluation seed, dealt round-robin over the held-out maps and going on where the
        previous seed stopped (episode j of seed number k goes to map (k episodes + j) mod
        the number of maps); maps left without an episode are omitted."""
        return deal(self.maps, episodes, seed_index)

    def to_dict(self) -> dict[str, Any]:
        """The task as JSON-ready data (what scores.json and references.json record)."""
        return {
            "name": self.name,
            "description": self.description,
            "scenario": self.scenario,
            "n_agents": self.n_agents,
            "max_cycles": self.max_cycles,
            "version": self.version,
            "env_options": dict(self.env_options),
            "train_maps": [self.train_maps.start, self.train_maps.stop],
            "eval_maps": list(self.eval_maps),
            "min_route_ratio": self.min_route_ratio,
            "spawn_start": self.spawn_start,
            "suite_version": SUITE_VERSION,
        }


def deal(
    maps: Sequence[int | None], episodes: int, seed_index: int = 0
) -> list[tuple[int, int | None, int]]:
    """(map index, map seed, episodes) of `episodes` episodes dealt round-robin over `maps`,
    starting at map `seed_index * episodes` (mod the number of maps)."""
    counts = [0] * len(maps)
    for j in range(episodes):
        counts[(seed_index * episodes + j) % len(maps)] += 1
    return [(i, s, c) for i, (s, c) in enumerate(zip(maps, counts, strict=True)) if c]


HELD_OUT = tuple(range(EVAL_SEED_START, EVAL_SEED_START + 8))
"""The eight held-out map seeds of the families without a route filter."""

MIXED_MAPS = (1000000, 1000005, 1000003, 1000008, 1000002, 1000001, 1000011, 1000006, 1000012,
              1000004)  # fmt: skip
"""The held-out `procedural` seeds of the generalization tasks: the first two held-out seeds of
each kind (corridor, zigzag, doorways, field, aisles; `kind_of`), interleaved by kind so that
any five consecutive maps hold one of each."""

U_TURN_MAPS = (1000020, 1000026, 1000034, 1000036, 1000044, 1000052, 1000056, 1000059)
"""The first eight held-out `procedural_corridor` seeds (n = 9) whose route is at least 1.4
times the straight line (tests/test_bench.py checks it)."""

TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec("open", "smoke test: an empty hall, straight to the goal (CI-sized)", "open", 9),
        TaskSpec(
            "bends",
            "corridors with 1 to 3 bends of 35-120 degrees (procedural_corridor)",
            "procedural_corridor",
            9,
            train_maps=TRAIN_MAPS,
            eval_maps=HELD_OUT,
        ),
        TaskSpec(
            "u-turn",
            "bent corridors whose route is >= 1.4x the straight line: the flock turns back",
            "procedural_corridor",
            9,
            train_maps=TRAIN_MAPS,
            eval_maps=U_TURN_MAPS,
            min_route_ratio=1.4,
        ),
        TaskSpec(
            "bottleneck",
            "a hall crossed by 1 to 3 walls with one door each: the flock queues",
            "procedural_doorways",
            25,
            train_maps=TRAIN_MAPS,
            eval_maps=HELD_OUT,
        ),
        TaskSpec(
            "clutter",
            "a hall with random boxes and discs around the route (procedural_field)",
            "procedural_field",
            25,
            train_maps=TRAIN_MAPS,
            eval_maps=HELD_OUT,
        ),
        TaskSpec(
            "large",
            "100 robots through bent corridors (procedural_corridor)",
            "procedural_corridor",
            100,
            train_maps=TRAIN_MAPS,
            eval_maps=HELD_OUT[:4],
        ),
        *(
            TaskSpec(
                f"generalization-{n}",
                f"held-out maps of all five procedural kinds, two of each, n = {n}",
                "procedural",
                n,
                train_maps=TRAIN_MAPS,
                eval_maps=MIXED_MAPS,
            )
            for n in (9, 25, 49)
        ),
    )
}
"""Every task by name, in the order the suite reports them."""


def task_names() -> list[str]:
    """The task names, in suite order."""
    return list(TASKS)


def get_task(name: str | TaskSpec) -> TaskSpec:
    """The task of `name` (a TaskSpec passes through).

    Raises:
        ValueError: an unknown name, naming the known ones.
    """
    if isinstance(name, TaskSpec):
        return name
    if name not in TASKS:
        raise ValueError(f"unknown benchmark task {name!r}; tasks: {task_names()}")
    return TASKS[name]


def route_ratio(task: TaskSpec, map_seed: int | None) -> float:
    """Shortest route from the spawn centre to the goal region over the straight line to it,
    on the task's map of `map_seed` (builds the map and its navigation field)."""
    import numpy as np

    from flockzoo.batched import BatchedFlock

    kwargs = task.env_kwargs()
    kwargs.pop("max_cycles")
    core = BatchedFlock(num_envs=1, scenario_seed=map_seed or 0, **kwargs)
    assert core.field is not None  # flock_v1 builds it
    centre = np.asarray(core.scenario.spawn_region.centroid.coords[0])
    goal = core.path.goal.double().numpy()
    route = float(core.field.distance_at(centre[None])[0])
    straight = float(np.linalg.norm(goal - centre)) - core.goal_radius
    return route / max(straight, 1e-9)


def training_maps(task: TaskSpec, count: int) -> list[int | None]:
    """The first `count` training map seeds of the task (those meeting its route filter;
    the filter's answers are kept for the process, as each builds a map and its field)."""
    if not task.seeded:
        return [None]
    out: list[int | None] = []
    for seed in task.train_maps:
        if len(out) == count:
            break
        if task.min_route_ratio <= 1.0 or _passes(task, seed):
            out.append(seed)
    return out


_ROUTE_FILTER: dict[tuple[str, int, str, float, int], bool] = {}
"""(scenario, n, env options, min_route_ratio, seed) -> whether the map passes the filter."""


def _passes(task: TaskSpec, seed: int) -> bool:
    options = repr(sorted(task.env_options.items()))
    key = (task.scenario, task.n_agents, options, task.min_route_ratio, seed)
    if key not in _ROUTE_FILTER:
        _ROUTE_FILTER[key] = route_ratio(task, seed) >= task.min_route_ratio
    return _ROUTE_FILTER[key]
