"""Named, registered scenarios; loading from GeoJSON/WKT files; spawn placement.

Typical use:

```python
from flockzoo import scenarios
scenario = scenarios.make("corridor", n_agents=25, seed=0)
poses = scenarios.spawn_poses(scenario, 25, 0.105, np.random.default_rng(0))  # (25, 3)
```

`make` accepts a registered name (`names()`), a `.geojson`/`.json`/`.wkt` path or a
[`Scenario`][flockzoo.geometry.Scenario], and always validates the result for the population.
New scenarios are added with the `register(name)` decorator on a
`builder(n_agents, seed, robot_radius) -> Scenario`. Formats and sizes: `docs/scenarios.md`.
The `procedural` family ([`flockzoo.scenarios.procedural`][flockzoo.scenarios.procedural]) draws a
random map per seed.

numpy + shapely only: no RL framework is imported here.
"""

from flockzoo.geometry import Scenario
from flockzoo.scenarios import builtin as _builtin  # noqa: F401  (registers the built-ins)
from flockzoo.scenarios import procedural  # registers procedural, procedural_<kind>
from flockzoo.scenarios.builtin import goal_radius, path_length, spawn_side
from flockzoo.scenarios.loaders import (
    default_spawn_region,
    load_geojson,
    load_wkt,
    scenario_from_geojson,
)
from flockzoo.scenarios.registry import (
    fixed_map_options,
    held_out_map_options,
    is_seeded,
    make,
    names,
    register,
)
from flockzoo.scenarios.spawn import spawn_capacity, spawn_poses

__all__ = [
    "Scenario",
    "default_spawn_region",
    "fixed_map_options",
    "goal_radius",
    "held_out_map_options",
    "is_seeded",
    "load_geojson",
    "load_wkt",
    "make",
    "names",
    "path_length",
    "procedural",
    "register",
    "scenario_from_geojson",
    "spawn_capacity",
    "spawn_poses",
    "spawn_side",
]
