"""The padding the dense numba passes share, so the LiDAR's and the dynamics' agree.

A dense pass over a world's robots runs its SIMD loop over arrays padded to a whole number of
vector registers with NaN robots (which no beam sees and which pull and touch nobody), so the
loop has no scalar remainder.
"""

from __future__ import annotations

import numba as nb

SIMD_PAD = 8
"""Pad to a multiple of this many elements (8 float64: one AVX-512 register)."""


@nb.njit(cache=True, nogil=True, inline="always")
def simd_padded(n: int) -> int:
    """`n` rounded up to a multiple of SIMD_PAD."""
    return -(-n // SIMD_PAD) * SIMD_PAD
