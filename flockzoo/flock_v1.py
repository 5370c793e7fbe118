"""flock_v1 — multi-robot flocking to a goal, scored by time to goal
====================================================================

```python
from flockzoo import flock_v1

env = flock_v1.parallel_env(n_agents=9, scenario="corridor", max_cycles=1000)  # ParallelEnv
aec = flock_v1.env(n_agents=9)      # AEC, wrapped (order enforcing)
raw = flock_v1.raw_env(n_agents=9)  # AEC, unwrapped
```

The default task of flockzoo (`flockzoo.parallel_env` is this module's `parallel_env`),
laid out like PettingZoo's own environments: `env`, `parallel_env` and `raw_env` take the
same arguments. Each robot `robot_0` ... `robot_{n-1}` is an agent; all act at once.
docs/environment.md is the long version of this card.

Arguments:
    n_agents (int, 9): robots in the world.
    scenario (str | path | Scenario, "open"): registered name, GeoJSON file or Scenario.
    max_cycles (int, 1000): steps before truncation.
    render_mode (None | "rgb_array" | "human", None): what `render()` returns or shows.
    **options (Any): any [`flockzoo.config.FlockConfig`][flockzoo.config.FlockConfig] field, plus
        `scenario_seed`, `backend`, `device`, `dtype`. An unknown name raises `TypeError`; every
        field is checked for type and range at construction.

* Navigation field: every map has D(x), the free-space shortest-path distance [m] from x to
  the goal region for a robot of the configured radius, and phi(x), the direction of that
  shortest route ([`flockzoo.geometry.field`][flockzoo.geometry.field]; `env.core.field`
  queries it). The polyline path is only drawn and read by the optional lookahead values.
* Reset: as flock_v0 (`seed`, `options={"scenario_seed": k}`, `map_seeds`).
* Observation: `Box(float32, (B + 4,))` with B = `lidar_beams` (B + 6 with `path_lookahead`),
  local only, named slices in [`flockzoo.task.ObservationLayout`][flockzoo.task.ObservationLayout]:

| index [start, end) | name | meaning |
|---|---|---|
| [0, B) | `lidar` | range / `lidar_range_max`, in [0.12/3.5, 1]; beam 0 ahead, counter-clockwise |
| [B, B+1) | `speed` | linear speed / v_max, in [0, 1] |
| [B+1, B+2) | `turn_rate` | angular speed / ω_max, in [-1, 1] |
| [B+2, B+3) | `heading_error_sin` | sin(θ − φ(x)), φ the field's direction at the robot |
| [B+3, B+4) | `heading_error_cos` | cos(θ − φ(x)); 1 when heading along the shortest route |
| [B+4, B+6) | `lookahead_sin`, `lookahead_cos` | with `path_lookahead` only: sin, cos(θ − ψ) |

* Action: `Box(-1, 1, (2,), float32)`: desired body-frame velocity (vx, vy) / v_max
  (`action_frame="world"`: arena frame), checked as in flock_v0.
* Reward ([`flockzoo.task.reward_v1`][flockzoo.task.reward_v1], team reward by default): the
  paper's eq. 3 value with the field as the reference and progress along it as the motion
  term, `R = min(R_max - w_v, R0 + alpha / (e + eps) + beta mean ||a||) + w_v mean p`,
  `p_i = clip((D(x_i,t-1) - D(x_i,t)) / (v_max dt), -1, 1)`, paid as the time it costs:
  `r = -dt (1 + (R_max - R) / (R_max - R0)) - c (contact events / n)`. Every step lies in
  [`reward_v1_range`][flockzoo.task.reward_v1_range] = [-0.78, -0.1] by default; the return of
  an episode reads in seconds: minus the time to goal, minus 0.8 s per second slower than the
  field's pace, minus 0.5 s per contact event per robot (alignment shortfall aside). Arriving
  sooner with no more contacts scores higher; no bonus, no spike.
* Episode end: every robot terminates when at least `success_fraction` (0.9) of the robots
  are inside the goal region; truncation after `max_cycles` steps. A goal region that cannot
  hold that many robots at the flock's spacing is refused (built-in maps grow it,
  `flockzoo.scenarios.goal`).
* State: `state()` is the k x k x 3 grid of [`flockzoo.task.state_grid`][flockzoo.task.state_grid].
* Infos: each agent's info holds [`flockzoo.batched.INFO_KEYS_V1`][flockzoo.batched.INFO_KEYS_V1]
  (flock_v0's metrics, the arrived fraction, contact events, the mean field distance and the
  episode's time bound D(spawn centroid) / v_max), from `reset` on.

Version history:

* v1: the reference direction is the navigation field's phi instead of the polyline's local
  tangent (on bent maps the tangent paid a flock less for turning early, so the return
  preferred the slower flock); the motion term pays potential-based progress along D
  instead of speed along the tangent; the reward is a per-step cost instead of a positive
  reward with a one-step arrival bonus (the bonus was ~800 times a typical step, and under a
  discount of 0.9 arrival was invisible); success needs `success_fraction` of the robots in
  the goal region instead of the centroid; contacts cost per contact event.
* v0 ([`flockzoo.flock_v0`][flockzoo.flock_v0]): first release, kept bit for bit.
"""

from __future__ import annotations

from flockzoo.envs.versions import module_functions

__all__ = ["env", "parallel_env", "raw_env"]

VERSION = 1
"""The [`FlockConfig.version`][flockzoo.config.FlockConfig.version] of this module's envs."""

parallel_env, raw_env, env = module_functions(VERSION)
