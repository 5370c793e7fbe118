"""Copies and pickles of simulation state: tensors and generators travel by value.

Why not let torch pickle the tensors: `copy.deepcopy` and `pickle` would do, but
`torch.multiprocessing` (which TorchRL's collectors and every `multiprocessing` user who
imported torch send objects with) moves each pickled CPU tensor into shared memory: the
receiving process then steps the *same* state as the sender, and the sender's cached numpy
views (`World._segments_np`, `BatchedFlock._compiled_views`) point at freed memory.
A `torch.Generator` does not even survive that route (its state is a temporary tensor that
is freed before the receiver maps it). numpy arrays are pickled by value by every pickler,
so the objects holding state convert their tensors in `__getstate__` with `pack` and
back in `__setstate__` with `unpack`; a copy never shares memory with its original.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class _Tensor(NamedTuple):
    array: np.ndarray
    device: str


class _Generator(NamedTuple):
    state: np.ndarray
    device: str


def pack(state: dict[str, Any]) -> dict[str, Any]:
    """A copy of an object's `__dict__` with every tensor and torch generator as numpy."""
    out = dict(state)
    for key, value in state.items():
        if isinstance(value, torch.Tensor):
            out[key] = _Tensor(value.detach().cpu().numpy(), str(value.device))
        elif isinstance(value, torch.Generator):
            out[key] = _Generator(value.get_state().numpy(), str(value.device))
    return out


def unpack(state: dict[str, Any]) -> dict[str, Any]:
    """Undo `pack` (tensors on their original devices)."""
    out = dict(state)
    for key, value in state.items():
        if isinstance(value, _Tensor):
            out[key] = torch.from_numpy(value.array).to(value.device)
        elif isinstance(value, _Generator):
            generator = torch.Generator(device=value.device)
            generator.set_state(torch.from_numpy(value.state))
            out[key] = generator
    return out
