"""torch's intra-op thread count, pinned while a command scores a policy.

Why: a learned policy's float sums depend on how many threads split them, and a flock's
episodes are chaotic (contacts send robots off in seeded random directions), so one
checkpoint scored at 1 and at 2 threads can give different episodes and a different score
(0.803 against 0.820 on one `bends` seed, measured). The trainer runs at 1 thread
([`TrainConfig.threads`][flockzoo.training.config.TrainConfig.threads]), and so do its
in-training evaluation and the benchmark scripts; `flockzoo bench` and `flockzoo evaluate`
pin the same count by default, so a checkpoint scores the same wherever it is scored.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

SCORING_THREADS = 1
"""Threads a policy is scored at by default: the trainer's."""


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with torch at `threads` intra-op threads, then restore the count."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
