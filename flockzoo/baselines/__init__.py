"""Scripted controllers that act from a robot's own observation only.

Each policy maps observations (..., obs_dim) to actions (..., 2) in [-1, 1], so the same
function drives the PettingZoo env (one robot at a time or stacked) and the batched core.
"""

from __future__ import annotations

import numpy as np
import torch

from flockzoo.task import ObservationLayout

Array = np.ndarray | torch.Tensor


def zero_policy(obs: Array, layout: ObservationLayout) -> Array:
    """Wild motion alone: the paper's no-learning dynamics (action 0)."""
    return obs[..., :2] * 0


def path_follower(obs: Array, layout: ObservationLayout, gain: float = 1.0) -> Array:
    """Drive along the path tangent: the path direction written in the body frame.

    With heading error e = theta - phi the path direction in the robot's frame is
    (cos e, -sin e); the action asks for full speed that way (times ``gain``).
    """
    s = obs[..., layout.heading_error_sin]
    c = obs[..., layout.heading_error_cos]
    if isinstance(obs, torch.Tensor):
        return (gain * torch.cat((c, -s), dim=-1)).clamp(-1.0, 1.0)
    return np.clip(gain * np.concatenate((c, -s), axis=-1), -1.0, 1.0)


POLICIES = {"zero": zero_policy, "path": path_follower}
