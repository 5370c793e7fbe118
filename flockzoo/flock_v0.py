"""flock_v0 — multi-robot flocking along a navigation path
=======================================================

```python
from flockzoo import flock_v0

env = flock_v0.parallel_env(n_agents=9, scenario="open", max_cycles=1000)  # ParallelEnv
aec = flock_v0.env(n_agents=9)      # AEC, wrapped (order enforcing)
raw = flock_v0.raw_env(n_agents=9)  # AEC, unwrapped
```

The PettingZoo module of flockzoo, laid out like PettingZoo's own environments
(`pettingzoo.sisl.multiwalker_v10`): `env`, `parallel_env` and `raw_env` take the same
arguments. `flockzoo.parallel_env` and `flockzoo.env` are the same functions. Each robot
`robot_0` ... `robot_{n-1}` is an agent; all of them act at once (`ParallelEnv`).
docs/environment.md is the long version of this card.

Arguments:
    n_agents (int, 9): robots in the world.
    scenario (str | path | Scenario, "open"): registered name, GeoJSON file or Scenario.
    max_cycles (int, 1000): steps before truncation.
    render_mode (None | "rgb_array" | "human", None): what `render()` returns or shows.
    **options (Any): any [`flockzoo.config.FlockConfig`][flockzoo.config.FlockConfig] field, plus
        `scenario_seed`, `backend`, `device`, `dtype`. An unknown name raises `TypeError`; every
        field is checked for type and range at construction (`FlockConfig.FIELD_SPECS`).

* Reset: `reset(seed=None, options=None)`. `seed` is None or an int >= 0 (else
  `TypeError`/`ValueError` naming `seed`). One reset option
  (`flockzoo.envs.pettingzoo.RESET_OPTIONS`): `options={"scenario_seed": k}` (an int
  >= 0) starts the episode on map k of a seeded scenario (`obstacles`, `procedural`),
  the episode an env built with `scenario_seed=k` starts with the same seed; a bad value
  or a scenario without seeds raises naming `scenario_seed`. `map_seeds="train"` (or
  `"held_out"`) draws a fresh map at every reset instead. Unknown keys warn that they are
  ignored (PettingZoo's conformance test passes one, so they cannot raise). The spaces never
  depend on the map.
* Observation: `Box(float32, (B + 4,))` with B = `lidar_beams` (40 values by default; B + 6
  with `path_lookahead`),
  local only, named slices in [`flockzoo.task.ObservationLayout`][flockzoo.task.ObservationLayout]:

| index [start, end) | name | meaning |
|---|---|---|
| [0, B) | `lidar` | range / `lidar_range_max`, in [0.12/3.5, 1]; beam 0 ahead, counter-clockwise |
| [B, B+1) | `speed` | linear speed / v_max, in [0, 1] |
| [B+1, B+2) | `turn_rate` | angular speed / ω_max, in [-1, 1] |
| [B+2, B+3) | `heading_error_sin` | sin(θ − φ), φ = path tangent at the nearest path point |
| [B+3, B+4) | `heading_error_cos` | cos(θ − φ); 1 when aligned with the path |
| [B+4, B+6) | `lookahead_sin`, `lookahead_cos` | with `path_lookahead` only: sin, cos(θ − ψ) |

* Action: `Box(-1, 1, (2,), float32)`: desired body-frame velocity (vx, vy) / v_max. A
  dict with one action per live agent, each real numbers of shape (2,) (numpy array, list,
  tuple or tensor), finite; strings, bools, complex or object data and tensors that require
  grad raise `ValueError` naming the agent, before anything changes. The AEC env checks
  each action at that agent's own `step`.
* Reward: [`flockzoo.task.reward`][flockzoo.task.reward] (shared team reward by default), in
  [R0 - w_v, R_max] = [60, 200] per step: `min(R_max - w_v, R0 + alpha / (e + eps) + beta
  mean ||a||) + w_v s` with s the flock's velocity made good along the path (so it cannot
  be won standing still), plus on the step that reaches the goal the arrival bonus
  `reward_goal * R_max * (max_cycles - t)` ([`flockzoo.task.goal_bonus`][flockzoo.task.goal_bonus]).
* Episode end: every robot terminates when the flock centroid is in the goal region (the
  goal absorbs the episode); truncation after `max_cycles` steps.
* State: `state()` is the k x k x 3 grid of [`flockzoo.task.state_grid`][flockzoo.task.state_grid].
* Infos: each agent's info holds the flock metrics of
  [`flockzoo.batched.INFO_KEYS`][flockzoo.batched.INFO_KEYS], from `reset` on.

Version history:

* v1 ([`flockzoo.flock_v1`][flockzoo.flock_v1]): the reference direction, progress and time
  bound come from the map's navigation field; the reward is a per-step cost so that the
  return orders flocks by time to goal; success needs 90 % of the robots in the goal region.
  flock_v0 keeps its exact behaviour (the tests check it bit for bit).
* v0: first release. Before it was released the reward gained its speed term outside the
  cap and the arrival bonus at the goal (`reward_speed`, `reward_goal`; the earlier reward
  could be won standing still, docs/environment.md); being unreleased, that stayed v0.
"""

from __future__ import annotations

from flockzoo.envs.versions import module_functions

__all__ = ["env", "parallel_env", "raw_env"]

VERSION = 0
"""The [`FlockConfig.version`][flockzoo.config.FlockConfig.version] of this module's envs."""

parallel_env, raw_env, env = module_functions(VERSION)
