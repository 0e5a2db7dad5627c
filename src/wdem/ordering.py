"""Spatial ordering of spheres: a Z-order (Morton) permutation for memory locality.

The GPU step gathers every neighbour's state; spheres that are close in space and close in
index share cache lines, so a scene whose spheres are listed in a space-filling-curve order
runs faster than one listed at random (the results do not depend on the order beyond
float rounding: contacts are summed in neighbour-index order). LIGGGHTS sorts its atoms
spatially for the same reason (``atom_modify sort``).

``spatial_order`` returns the permutation; apply it to every per-sphere array before
``Scene.add_spheres`` (positions, radii, velocities, ...)::

    order = wdem.spatial_order(positions, cell=2 * radii.max())
    scene.add_spheres(positions[order], radii[order], material=mat)

The codes interleave the bits of the integer cell coordinates (up to 21 bits per axis):
spheres in one cell of side ``cell`` [length] are consecutive, and each aligned block of
2^k x 2^k x 2^k cells is a contiguous range.
"""

from __future__ import annotations

import numpy as np

__all__ = ["morton_codes", "spatial_order"]

_BITS = 21


def _spread(v: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of v so that bit b moves to bit 3 b."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_codes(positions, cell: float | None = None) -> np.ndarray:
    """Z-order codes (uint64) of the cells of side ``cell`` [length] holding ``positions``
    ((n, 3) [length]). Default cell: the longest extent / 2^21 (the finest the codes hold)."""
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions must be finite")
    if x.shape[0] == 0:
        return np.zeros(0, dtype=np.uint64)
    lo = x.min(axis=0)
    extent = float((x.max(axis=0) - lo).max())
    if cell is None:
        cell = max(extent, 1e-300) / (2**_BITS - 1)
    cell = float(cell)
    if not cell > 0.0:
        raise ValueError(f"cell must be > 0, got {cell}")
    if extent / cell >= 2**_BITS:
        raise ValueError(f"cell = {cell:g} is too small for the extent {extent:g}: at most 2^21 cells per axis")
    c = np.floor((x - lo) / cell).astype(np.int64)
    return _spread(c[:, 0]) | (_spread(c[:, 1]) << np.uint64(1)) | (_spread(c[:, 2]) << np.uint64(2))


def spatial_order(positions, cell: float | None = None) -> np.ndarray:
    """Permutation (int64 indices) that lists ``positions`` in Z-order of cells of side ``cell``
    [length]; ties keep their input order (a stable sort). See the module notes."""
    return np.argsort(morton_codes(positions, cell), kind="stable")
