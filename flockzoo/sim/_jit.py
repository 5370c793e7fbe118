"""Whether a numba kernel can run without compiling: compiled in this process, or cached.

A low-level helper (it imports nothing of flockzoo), so the modules whose kernels have an
exact uncompiled twin (`flockzoo.metrics`) can ask it without importing the cache warm-up
(`flockzoo.coldstart`, which builds envs).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

_ready: set[int] = set()
"""ids of the dispatchers known to be compiled or cached in this process (they stay so)."""


def _cached(dispatcher: Any) -> bool:
    """Whether numba's cache holds a build of `dispatcher` for this CPU and this source (its
    index file is read: numba discards an index whose source file changed)."""
    try:  # numba's private cache index: any surprise reads as "not cached" (the twins are exact)
        cache_file = dispatcher._cache._cache_file
        index = cache_file._load_index()
        magic = dispatcher.targetctx.codegen().magic_tuple()
        return any(key[1] == magic for key in index)
    except Exception:
        return False


def ready(dispatchers: Iterable[Any]) -> bool:
    """Whether every numba dispatcher in `dispatchers` can run without compiling: it is
    compiled in this process, or its cache holds a build for this CPU. Callers with an
    exact (bit for bit) uncompiled twin use the twin when this is False."""
    for dispatcher in dispatchers:
        if id(dispatcher) in _ready:
            continue
        if not (dispatcher.overloads or _cached(dispatcher)):
            return False
        _ready.add(id(dispatcher))
    return True
