"""One-time conversion of polygon rings to a flat segment array for the simulation's hot loop.

Why: ray casting and wall-contact tests run every step for every robot and beam; testing
against a `(S, 4)` float array `[x0, y0, x1, y1]` vectorizes (numpy, torch, numba), while
calling shapely per step would cost orders of magnitude more. Shapely stays for construction
and validation only (docs/scenarios.md).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from shapely.geometry import LinearRing, Polygon


def ring_segments(ring: LinearRing) -> np.ndarray:
    """Edges of one closed ring as a float64 array of shape (k, 4), zero-length edges dropped."""
    coords = np.asarray(ring.coords, dtype=np.float64)[:, :2]  # (k + 1, 2), closed
    if len(coords) < 2:
        return np.empty((0, 4), dtype=np.float64)
    segs = np.hstack([coords[:-1], coords[1:]])  # (k, 4)
    keep = np.any(segs[:, :2] != segs[:, 2:], axis=1)
    return segs[keep]


def polygon_segments(polygons: Iterable[Polygon]) -> np.ndarray:
    """Edges of every ring (exterior and holes) of every polygon, stacked: float64 (S, 4)."""
    parts = []
    for polygon in polygons:
        parts.append(ring_segments(polygon.exterior))
        parts.extend(ring_segments(hole) for hole in polygon.interiors)
    if not parts:
        return np.empty((0, 4), dtype=np.float64)
    return np.ascontiguousarray(np.vstack(parts), dtype=np.float64)
