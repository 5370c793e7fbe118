"""One implementation for numpy and torch: convert in, compute in torch, convert back.

Why not two code paths: the controllers are a few dozen tensor operations, and a single torch
implementation guarantees that a robot driven through the PettingZoo env (numpy, one robot
or stacked) and through the batched core (torch, (B, n, D)) gets bit-identical actions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

Array = np.ndarray | torch.Tensor
"""An observation or action: numpy array or torch tensor, any leading shape."""

Generator = torch.Generator | np.random.Generator
"""A seeded random source handed to a stochastic controller (never a global RNG)."""


def as_rows(obs: Array, dim: int) -> tuple[torch.Tensor, Callable[[torch.Tensor], Array]]:
    """`obs (..., dim)` -> `(rows (N, dim) tensor, back)`; `back(out (N, 2))` is (..., 2).

    `back` restores the caller's kind: a numpy array of the input dtype for numpy input, a
    tensor on the input's device and dtype for torch input. Integer input becomes float32.
    """
    if isinstance(obs, torch.Tensor):
        tensor = obs.detach()
        to_caller: Callable[[torch.Tensor], Array] = lambda t: t  # noqa: E731
    else:
        array = np.asarray(obs)
        if not np.issubdtype(array.dtype, np.floating):
            array = array.astype(np.float32)
        tensor = torch.from_numpy(np.ascontiguousarray(array))
        to_caller = lambda t: t.numpy()  # noqa: E731
    if not tensor.is_floating_point():
        tensor = tensor.to(torch.float32)
    if tensor.ndim < 1 or tensor.shape[-1] != dim:
        raise ValueError(
            f"observation must have shape (..., {dim}), got {tuple(tensor.shape)}; "
            "do the controller's beam count and lookahead match the env's lidar_beams "
            "and path_lookahead?"
        )
    lead = tensor.shape[:-1]
    rows = tensor.reshape(-1, dim)

    def back(out: torch.Tensor) -> Array:
        return to_caller(out.reshape(*lead, out.shape[-1]))

    return rows, back


def uniform(count: int, generator: Generator | None, like: torch.Tensor) -> torch.Tensor:
    """`count` uniform samples in [0, 1) from `generator`, as `like`'s dtype and device.

    Drawn in float64 on the generator's own device, so the same seed gives the same numbers
    whatever the observation's dtype or device.
    """
    if isinstance(generator, torch.Generator):
        u = torch.rand(count, generator=generator, dtype=torch.float64, device=generator.device)
    elif isinstance(generator, np.random.Generator):
        u = torch.from_numpy(generator.random(count))
    else:
        raise TypeError(
            "a stochastic controller needs a seeded torch.Generator or numpy Generator "
            f"(flockzoo never uses a global RNG), got {type(generator).__name__}"
        )
    return u.to(device=like.device, dtype=like.dtype)


def torch_generator(seed: int) -> torch.Generator:
    """A CPU torch generator for a controller, decorrelated from the env's own seeding.

    The env derives its generators from `SeedSequence(seed)`; mixing in a fixed tag keeps a
    policy seeded with the same integer from replaying the env's random stream.
    """
    state = np.random.SeedSequence((int(seed), 0x5EED_F10C)).generate_state(1, dtype=np.uint64)
    return torch.Generator().manual_seed(int(state[0] >> 1))
