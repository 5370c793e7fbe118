"""Scripted controllers that act from a robot's own observation only.

Each controller maps observations (..., obs_dim) to actions (..., 2) in [-1, 1], numpy or
torch, one robot (D,) or stacked (n, D) or batched (B, n, D), so the same function drives the
PettingZoo env (one robot at a time or stacked) and the batched core, with identical actions.

| name | controller | parameters |
|---|---|---|
| `zero` | wild motion alone, action 0 (no learning) | none |
| `align` | face the path tangent and stop | `speed` |
| `path` | full speed along the observation's reference (v0: path tangent; v1: phi) | `gain` |
| `field` | the field follower: `path` by its flock_v1 name, driving along phi | `gain` |
| `random` | uniform random actions, seeded | `scale` |
| `boids` | Reynolds boids (LiDAR) + path term | [`BoidsParams`][flockzoo.baselines.BoidsParams] |
| `tuned_boids` | `boids`, defaults [`TUNED_BOIDS`][flockzoo.baselines.TUNED_BOIDS] | as `boids` |
| `lookahead_boids` | `tuned_boids` half steered by the path ahead (`path_lookahead`) | as `boids` |
| `vicsek` | Vicsek headings + seeded noise | [`VicsekParams`][flockzoo.baselines.VicsekParams] |

`zero`, `align`, `path` and `random` live in `flockzoo.baselines.simple`.

What a robot can and cannot sense, and how neighbours are inferred from the scan, is in
[`flockzoo.baselines.perception`][flockzoo.baselines.perception].

Two ways in:

* the plain functions, `boids(obs, sensing, params)` etc.; [`POLICIES`][flockzoo.baselines.POLICIES]
  holds the deterministic ones under the `fn(obs, layout)` signature;
* [`make_policy`][flockzoo.baselines.make_policy] `(name, sensing, seed, **params)` -> a
  [`ScriptedPolicy`][flockzoo.baselines.ScriptedPolicy] `policy(obs, state=None) -> action` for
  [`flockzoo.evaluation.evaluate`][flockzoo.evaluation.evaluate], with its own seeded generator;
  [`policy_factory`][flockzoo.baselines.policy_factory] wraps that as the `factory(config, seed)`
  that [`flockzoo.evaluation.sweep`][flockzoo.evaluation.sweep] builds once per seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, overload

import numpy as np
import torch

from flockzoo.baselines._arrays import Array, Generator, torch_generator
from flockzoo.baselines.boids import LOOKAHEAD_BOIDS, TUNED_BOIDS, BoidsParams, boids
from flockzoo.baselines.perception import Sensing, SensingLike, as_sensing
from flockzoo.baselines.simple import align_in_place, path_follower, random_policy, zero_policy
from flockzoo.baselines.vicsek import VicsekParams, vicsek
from flockzoo.config import FlockConfig
from flockzoo.policy import PolicyFactory

POLICIES: dict[str, Callable[..., Array]] = {
    "zero": zero_policy,
    "align": align_in_place,
    "path": path_follower,
    "boids": boids,
}
"""Deterministic controllers as `fn(obs, layout) -> action` (defaults for every parameter)."""

NAMES = (
    "boids",
    "tuned_boids",
    "lookahead_boids",
    "vicsek",
    "zero",
    "random",
    "path",
    "field",
    "align",
)
"""Every name [`make_policy`][flockzoo.baselines.make_policy] knows."""

_PARAMS: dict[str, Callable[..., Any]] = {
    "boids": BoidsParams,
    "tuned_boids": lambda **fields: dataclasses.replace(TUNED_BOIDS, **fields),
    "lookahead_boids": lambda **fields: dataclasses.replace(LOOKAHEAD_BOIDS, **fields),
    "vicsek": VicsekParams,
}
"""Parameter dataclass (or a factory of one) of each parametrized controller."""
_PLAIN_PARAMS: dict[str, dict[str, float]] = {
    "zero": {},
    "align": {"speed": 0.1},
    "path": {"gain": 1.0},
    "field": {"gain": 1.0},
    "random": {"scale": 1.0},
}


class ScriptedPolicy:
    """A controller bound to its sensor facts, parameters and generator.

    `policy(obs, state=None) -> action`: the evaluation signature; `state` is ignored
    because a scripted robot acts on its own observation only.
    """

    def __init__(
        self,
        name: str,
        act: Callable[[Array], Array],
        params: dict[str, Any],
        generator: Generator | None = None,
    ) -> None:
        self.name = name
        self.params = params
        self.generator = generator
        self._act = act

    @overload
    def __call__(self, obs: torch.Tensor, state: object = None) -> torch.Tensor: ...
    @overload
    def __call__(self, obs: np.ndarray, state: object = None) -> np.ndarray: ...
    def __call__(self, obs: Array, state: object = None) -> Array:
        # the controllers return the caller's kind (_arrays.as_rows): tensor in, tensor out
        return self._act(obs)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"ScriptedPolicy({self.name!r}, {args})"


def make_policy(
    name: str, sensing: SensingLike = None, seed: int = 0, **params: Any
) -> ScriptedPolicy:
    """Build the scripted controller `name` (one of [`NAMES`][flockzoo.baselines.NAMES]).

    Args:
        name: controller name.
        sensing: the env's [`FlockConfig`][flockzoo.config.FlockConfig] (best), a
            [`Sensing`][flockzoo.baselines.Sensing], or an
            [`ObservationLayout`][flockzoo.task.ObservationLayout] (beam count only, default
            ranges).
        seed: seeds the controller's own torch generator (`random`, `vicsek`).
        **params: fields of [`BoidsParams`][flockzoo.baselines.BoidsParams] /
            [`VicsekParams`][flockzoo.baselines.VicsekParams], `gain` for `path`, `scale` for
            `random`, `speed` for `align`. An unknown name is a `TypeError`.
    """
    if name not in NAMES:
        raise ValueError(f"unknown scripted policy {name!r}; known: {list(NAMES)}")
    sense = as_sensing(sensing)
    if name in _PARAMS:
        bound = _PARAMS[name](**params)
        values = dataclasses.asdict(bound)
    else:
        allowed = _PLAIN_PARAMS[name]
        unknown = sorted(set(params) - set(allowed))
        if unknown:
            raise TypeError(
                f"policy {name!r} takes no parameter(s) {unknown}; valid: {sorted(allowed)}"
            )
        values = {**allowed, **params}
    if name in ("boids", "tuned_boids", "lookahead_boids"):
        return ScriptedPolicy(name, lambda obs: boids(obs, sense, bound), values)
    if name == "vicsek":
        gen = torch_generator(seed)
        return ScriptedPolicy(
            name, lambda obs: vicsek(obs, sense, bound, generator=gen), values, gen
        )
    if name == "random":
        gen, scale = torch_generator(seed), float(values["scale"])
        if not 0.0 <= scale <= 1.0:
            raise ValueError(f"random policy scale must be in [0, 1], got {scale}")
        return ScriptedPolicy(
            name, lambda obs: random_policy(obs, sense, generator=gen, scale=scale), values, gen
        )
    if name in ("path", "field"):
        gain = float(values["gain"])
        return ScriptedPolicy(name, lambda obs: path_follower(obs, sense, gain), values)
    if name == "align":
        speed = float(values["speed"])
        if not 0.0 <= speed <= 1.0:
            raise ValueError(f"align policy speed must be in [0, 1], got {speed}")
        return ScriptedPolicy(name, lambda obs: align_in_place(obs, sense, speed), values)
    return ScriptedPolicy(name, lambda obs: zero_policy(obs, sense), values)


def policy_factory(name: str, **params: Any) -> PolicyFactory:
    """A [`PolicyFactory`][flockzoo.baselines.PolicyFactory] for a scripted controller; parameters
    are checked now."""
    make_policy(name, None, 0, **params)  # fail at construction, not in the middle of a sweep

    def factory(config: FlockConfig, seed: int) -> ScriptedPolicy:
        return make_policy(name, config, seed, **params)

    return factory


__all__ = [
    "LOOKAHEAD_BOIDS",
    "NAMES",
    "POLICIES",
    "TUNED_BOIDS",
    "BoidsParams",
    "PolicyFactory",
    "ScriptedPolicy",
    "Sensing",
    "VicsekParams",
    "align_in_place",
    "as_sensing",
    "boids",
    "make_policy",
    "path_follower",
    "policy_factory",
    "random_policy",
    "vicsek",
    "zero_policy",
]
