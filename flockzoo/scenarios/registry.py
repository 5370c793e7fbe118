"""Name -> builder registry and [`make`][flockzoo.scenarios.make], the one entry point for getting a
scenario.

Why builders and not fixed instances: a scenario is sized to its population (the spawn region,
and with it the arena, grows with n) and some are seeded (random obstacles), so a registered
name maps to `builder(n_agents, seed, robot_radius) -> Scenario`. [`make`][flockzoo.scenarios.make]
always validates the result for the requested population, so code downstream can trust it.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from flockzoo.geometry import DEFAULT_ROBOT_RADIUS, Scenario

Builder = Callable[[int, int, float], Scenario]
"""`builder(n_agents, seed, robot_radius) -> Scenario`."""

_BUILDERS: dict[str, Builder] = {}
_SEEDED: set[str] = set()

_FILE_SUFFIXES = (".geojson", ".json", ".wkt")


def register(name: str, *, seeded: bool = False) -> Callable[[Builder], Builder]:
    """Decorator registering `builder(n_agents, seed, robot_radius) -> Scenario` as `name`.

    Args:
        name: the scenario's name.
        seeded: the builder draws its map from `seed` (different seeds, different maps), so
            an env may switch maps by seed (`reset(options={"scenario_seed": k})`,
            `FlockConfig.map_seeds`); see [`is_seeded`][flockzoo.scenarios.is_seeded].

    Raises:
        ValueError: `name` is empty, looks like a file path, or is already registered.
    """
    if not isinstance(name, str) or not name or name != name.strip():
        raise ValueError(f"scenario name must be a non-empty string without padding, got {name!r}")
    if name.lower().endswith(_FILE_SUFFIXES) or "/" in name or os.sep in name:
        raise ValueError(f"scenario name {name!r} looks like a file path; pick a plain name")

    def decorator(builder: Builder) -> Builder:
        if name in _BUILDERS:
            raise ValueError(f"scenario {name!r} is already registered")
        if not callable(builder):
            raise TypeError(f"scenario builder for {name!r} must be callable")
        _BUILDERS[name] = builder
        if seeded:
            _SEEDED.add(name)
        return builder

    return decorator


def names() -> list[str]:
    """Registered scenario names, sorted."""
    return sorted(_BUILDERS)


def is_seeded(name_or_path: object) -> bool:
    """Whether `name_or_path` names a registered scenario whose map depends on its seed
    (`obstacles` and the `procedural` family); False for the fixed maps, files and
    `Scenario` objects, whose geometry no seed changes."""
    return isinstance(name_or_path, str) and name_or_path in _SEEDED


def held_out_map_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """`options` (FlockConfig options) for the envs that score a policy: a policy trained on a
    fresh map per episode (`map_seeds` "train") is scored on fresh held-out maps
    (`map_seeds` "held_out", seeds from EVAL_SEED_START up), never on a training map; every
    other option as it is."""
    out = dict(options)
    if out.get("map_seeds") == "train":
        out["map_seeds"] = "held_out"
    return out


def fixed_map_options(name_or_path: object, options: Mapping[str, Any]) -> dict[str, Any]:
    """`options` (FlockConfig options) for an env on `name_or_path`: without `map_seeds` when
    the scenario has no seeds. Its one map is the same under every map-seed mode, so a run
    or a checkpoint that draws fresh maps of its seeded scenarios (`map_seeds` "train" or
    "held_out") runs on a fixed map as it is; the core refuses the option there."""
    if is_seeded(name_or_path):
        return dict(options)
    return {k: v for k, v in options.items() if k != "map_seeds"}


def make(
    name_or_path: str | os.PathLike[str] | Scenario,
    n_agents: int = 9,
    seed: int = 0,
    robot_radius: float = DEFAULT_ROBOT_RADIUS,
) -> Scenario:
    """Get a scenario validated for `n_agents` robots of radius `robot_radius`.

    Args:
        name_or_path: a registered name (see [`names`][flockzoo.scenarios.names]); a path to a
            `.geojson`/`.json` file
            ([`flockzoo.scenarios.load_geojson`][flockzoo.scenarios.load_geojson]) or a `.wkt` file
            ([`flockzoo.scenarios.load_wkt`][flockzoo.scenarios.load_wkt]); or a
            [`Scenario`][flockzoo.geometry.Scenario], which is validated and returned unchanged.
        n_agents: population the scenario must hold (sizes the built-in scenarios).
        seed: seed of the built-in scenarios' own randomness (e.g. obstacle placement);
            ignored for files and `Scenario` objects.
        robot_radius: body radius [m] (sizes the built-ins; used for validation).

    Raises:
        ValueError: unknown name (the message lists [`names`][flockzoo.scenarios.names]), or the
            scenario is invalid for this population and robot size.
        FileNotFoundError: a file path that does not exist.
    """
    if not isinstance(n_agents, numbers.Integral) or isinstance(n_agents, bool) or n_agents < 1:
        raise ValueError(f"n_agents must be an int >= 1, got {n_agents!r}")
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if (
        not isinstance(robot_radius, numbers.Real)
        or not math.isfinite(robot_radius)
        or robot_radius <= 0
    ):
        raise ValueError(f"robot_radius must be a finite number > 0, got {robot_radius!r}")
    n_agents, seed, robot_radius = int(n_agents), int(seed), float(robot_radius)

    if isinstance(name_or_path, Scenario):
        scenario = name_or_path
    elif isinstance(name_or_path, str) and name_or_path in _BUILDERS:
        scenario = _BUILDERS[name_or_path](n_agents, seed, robot_radius)
        if not isinstance(scenario, Scenario):
            raise TypeError(
                f"builder of scenario {name_or_path!r} returned {type(scenario).__name__}, "
                "not a Scenario"
            )
    elif isinstance(name_or_path, str | os.PathLike):
        path = Path(name_or_path)
        suffix = path.suffix.lower()
        if suffix not in _FILE_SUFFIXES:
            raise ValueError(
                f"unknown scenario {os.fspath(name_or_path)!r}; registered scenarios: "
                f"{names()}; or pass a path to a .geojson, .json or .wkt file"
            )
        from flockzoo.scenarios.loaders import load_geojson, load_wkt

        scenario = load_wkt(path) if suffix == ".wkt" else load_geojson(path)
    else:
        raise TypeError(
            "make() takes a scenario name, a file path or a Scenario, "
            f"got {type(name_or_path).__name__}"
        )
    scenario.validate(n_agents, robot_radius)
    return scenario
