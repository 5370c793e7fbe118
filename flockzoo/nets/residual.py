"""A learned residual on the tuned boids: the actor of `flockzoo train --actor residual`.

Why: a policy learned from scratch has to rediscover what a hand-tuned controller already does
well (keep spacing, follow the path, never touch) before it can improve on it, and in the
study of `docs/results.md` the from-scratch policies matched boids' success but kept packing
into narrow passages. The paper's own conclusion is that RL should tune such schemes. Here the
action is

    a = clip(boids(o; TUNED_BOIDS) + filter(scale * tanh(MLP(o))), -1, 1)

for every robot, from its own observation o only (decentralized, shared parameters, any n).
The **safety filter** removes the part of the correction that points toward close returns:
with `t` the unit sum of the beam directions k weighted by `(1 - d_k / safety_radius)_+`
(where the scan says something is near), a correction `c` with `c . t > 0` loses that
component, so learning can change how the flock moves but can never steer a robot into what
its own LiDAR shows within `safety_radius` (the boids' separation still acts as tuned).
The **crowd gate** fades the whole correction out as the robot's nearest return `d` comes
closer than `crowd_radius`: it is scaled by `clamp((d - range_min) / (crowd_radius -
range_min), 0, 1)`, full in free space, none when something touches. Why: in the study of
`docs/results.md` the learned correction gained most in the open parts of a bend and lost
most in a packed queue (a doorway at n >= 144: 5-6 contacts per robot-minute against the
tuned boids' 0.5-1.3), where every robot pushing a little harder only jams the queue; there
the gate hands the robot back to the tuned boids.
The **mirror** option makes the correction left-right symmetric by construction:
`c(o) = (f(o) + S f(M o)) / 2`, with `M o` the observation of the mirrored world (the scan
read clockwise instead of counter-clockwise, turn rate and heading-error sine negated) and
`S = diag(1, -1)` the mirrored body-frame action. The tuned boids are symmetric already, so
the whole policy then turns right in a world that bends right exactly as it turns left in
its mirror image. Why: `flock_residual`'s correction leaned left everywhere (mean lateral component
+0.1 of its 0.3 bound, on every map), which paid on the built-in corridor (it bends left)
and cost time on held-out maps that bend right (docs/results.md); a symmetric correction can
only learn what holds both ways (with the lookahead in the observation its sine is negated
too).
The base need not be the tuned boids as they are: with the env's `path_lookahead` the base
may steer by the direction of the path ahead (`BoidsParams.lookahead_weight`,
`--actor-option lookahead_weight=W`), and the MLP sees that direction either way.
The MLP's output layer starts at zero, so an untrained residual actor *is* the tuned boids
([`flockzoo.baselines.TUNED_BOIDS`][flockzoo.baselines.TUNED_BOIDS]); DDPG then learns only the
correction, bounded by `scale` per action component. The boids part has no parameters and no
gradient: the policy gradient flows through the residual alone.

A module of its own, in plain torch (no TorchRL), because shipped policies
([`flockzoo.pretrained`][flockzoo.pretrained]) load it on the base install.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from flockzoo.baselines.boids import TUNED_BOIDS, BoidsParams, boids
from flockzoo.baselines.perception import Sensing, ranges, repulsion
from flockzoo.nets.actor import ACTION_DIM, zero_output_mlp

RESIDUAL_SCALE_MAX = 2.0
"""Largest residual scale (units of v_max): the correction may at most flip a full-speed
boids action component (from -1 to +1), beyond that it would only be clipped away."""


def check_residual_scale(scale: float, name: str = "residual scale") -> float:
    """`scale` as a float when `0 < scale <= RESIDUAL_SCALE_MAX`, else a `ValueError` that
    names it as `name`.

    The one check of [`ResidualBoidsNet`][flockzoo.nets.residual.ResidualBoidsNet] and
    the residual actor's option `scale`
    ([`TrainConfig.actor_options`][flockzoo.training.TrainConfig.actor_options]), so that the
    two cannot disagree on the bound.
    """
    if not 0.0 < scale <= RESIDUAL_SCALE_MAX:
        raise ValueError(f"{name} must be in (0, {RESIDUAL_SCALE_MAX:g}], got {scale!r}")
    return float(scale)


class ResidualBoidsNet(nn.Module):
    """One robot's policy: boids from its observation plus a bounded learned correction.

    Args:
        obs_dim: length D of one robot's observation (`lidar_beams + 4`, + 6 with the
            lookahead); must match `sensing`'s layout.
        hidden: widths of the residual MLP's hidden layers.
        scale: largest correction per action component, in units of v_max (0 < scale <=
            [`RESIDUAL_SCALE_MAX`][flockzoo.nets.residual.RESIDUAL_SCALE_MAX]).
        base: the boids parameters of the base controller (default: the tuned setting).
        sensing: the sensor facts the boids part reads the scan with (build them from the
            env's config, [`Sensing.from_config`][flockzoo.baselines.Sensing]).
        safety_radius: returns closer than this [m, surface distance] block corrections
            toward them (module docstring); 0 turns the filter off.
        crowd_radius: the correction fades out as the nearest return comes closer than
            this [m] (module docstring); 0 turns the gate off, else it must exceed the
            sensor's `range_min`.
        mirror: make the correction left-right symmetric (module docstring).
    """

    _mirror_order: torch.Tensor
    _mirror_sign: torch.Tensor
    _action_sign: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        hidden: Sequence[int] = (256, 256),
        scale: float = 0.5,
        base: BoidsParams = TUNED_BOIDS,
        sensing: Sensing | None = None,
        safety_radius: float = 0.0,
        crowd_radius: float = 0.0,
        mirror: bool = False,
    ) -> None:
        super().__init__()
        sensing = sensing or Sensing()
        if obs_dim != sensing.layout.size:
            raise ValueError(
                f"obs_dim {obs_dim} does not fit a {sensing.beams}-beam observation "
                f"({sensing.layout.size})"
            )
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden widths must be >= 1, got {tuple(hidden)}")
        scale = check_residual_scale(scale)
        if not 0.0 <= safety_radius <= sensing.range_max:
            raise ValueError(
                f"safety_radius must be in [0, range_max={sensing.range_max}], got {safety_radius}"
            )
        if crowd_radius != 0.0 and not sensing.range_min < crowd_radius <= sensing.range_max:
            raise ValueError(
                f"crowd_radius must be 0 (off) or in (range_min={sensing.range_min}, "
                f"range_max={sensing.range_max}], got {crowd_radius}"
            )
        # an untrained residual actor acts exactly like its base
        self.mlp = zero_output_mlp(obs_dim, hidden, ACTION_DIM)
        self.obs_dim = obs_dim
        self.action_dim = ACTION_DIM
        self.hidden = tuple(int(h) for h in hidden)
        self.scale = scale
        self.base = base
        self.sensing = sensing
        self.safety_radius = float(safety_radius)
        self.crowd_radius = float(crowd_radius)
        self.mirror = bool(mirror)
        layout = sensing.layout
        beams = torch.arange(sensing.beams)
        order = torch.arange(layout.size)
        order[layout.lidar] = (-beams) % sensing.beams  # beam k of the mirror is beam -k
        sign = torch.ones(layout.size)
        sign[layout.turn_rate] = -1.0
        sign[layout.heading_error_sin] = -1.0
        if layout.lookahead:
            sign[layout.lookahead_sin] = -1.0
        # plain attributes, not buffers: TorchRL's losses copy a module's buffers into its
        # target parameters (and would perturb or average an index), and they are constants
        self._mirror_order = order
        self._mirror_sign = sign
        self._action_sign = torch.tensor([1.0, -1.0])

    def base_action(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) -> (..., 2): the boids part alone (no gradient)."""
        with torch.no_grad():
            out = boids(obs, self.sensing, self.base)
        assert isinstance(out, torch.Tensor)
        return out.to(obs.dtype)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) -> (..., 2) in [-1, 1]."""
        if obs.shape[-1] != self.obs_dim:
            hint = " (it reads the lookahead: an env with path_lookahead)" * self.sensing.lookahead
            raise ValueError(
                f"observation must end in obs_dim={self.obs_dim}{hint}, got {tuple(obs.shape)}"
            )
        correction = self.scale * self.raw_correction(obs)
        if self.safety_radius > 0.0:
            correction = self.filtered(obs, correction)
        if self.crowd_radius > 0.0:
            correction = correction * self.crowd_gate(obs)
        return (self.base_action(obs) + correction).clamp(-1.0, 1.0)

    def raw_correction(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) -> (..., 2) in [-1, 1]: the MLP's output, symmetrized with `mirror`."""
        out = self.mlp(obs)
        if not self.mirror:
            return out
        order = self._mirror_order.to(obs.device)
        mirrored = obs[..., order] * self._mirror_sign.to(obs)
        return 0.5 * (out + self.mlp(mirrored) * self._action_sign.to(out))

    def filtered(self, obs: torch.Tensor, correction: torch.Tensor) -> torch.Tensor:
        """`correction` (..., 2) without its component toward close returns (module doc)."""
        rows = obs.detach().reshape(-1, self.obs_dim)
        threat = -repulsion(ranges(rows, self.sensing), self.sensing, self.safety_radius)
        toward = threat.reshape(correction.shape).to(correction)  # points at what is near
        unit = toward / toward.norm(dim=-1, keepdim=True).clamp(min=1e-9)
        push = (correction * unit).sum(-1, keepdim=True).clamp(min=0.0)
        return correction - push * unit

    def crowd_gate(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., 1) in [0, 1]: how much of the correction a robot keeps, from its nearest
        LiDAR return (module docstring)."""
        nearest = ranges(obs.detach().reshape(-1, self.obs_dim), self.sensing).min(-1).values
        floor = self.sensing.range_min
        gate = ((nearest - floor) / (self.crowd_radius - floor)).clamp(0.0, 1.0)
        return gate.reshape(*obs.shape[:-1], 1).to(obs.dtype)

    def describe(self) -> dict[str, Any]:
        """The sizes and fixed parts a card or checkpoint needs to rebuild this network."""
        return {
            "hidden": list(self.hidden),
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "scale": self.scale,
            "base": dataclasses.asdict(self.base),
            "sensing": dataclasses.asdict(self.sensing),
            "safety_radius": self.safety_radius,
            "crowd_radius": self.crowd_radius,
            "mirror": self.mirror,
        }

    @classmethod
    def from_description(cls, info: dict[str, Any]) -> ResidualBoidsNet:
        """The untrained network [`describe`][flockzoo.nets.residual.ResidualBoidsNet.describe]
        wrote (`KeyError` / `TypeError` / `ValueError` on a description that does not fit)."""
        return cls(
            int(info["obs_dim"]),
            [int(h) for h in info["hidden"]],
            float(info["scale"]),
            BoidsParams(**info["base"]),
            Sensing(**info["sensing"]),
            float(info.get("safety_radius", 0.0)),
            float(info.get("crowd_radius", 0.0)),  # cards and checkpoints before the gate
            bool(info.get("mirror", False)),
        )
