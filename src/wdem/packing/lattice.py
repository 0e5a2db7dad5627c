"""Hexagonal close packing of equal spheres, clipped to the volume.

Close-packed layers are triangular lattices of touching spheres of radius ``r`` with
in-plane basis vectors

    a1 = (2r, 0, 0),    a2 = (r, sqrt(3) r, 0),

stacked along z at a spacing ``c = 2 r sqrt(2/3)`` (each sphere rests in a hollow of
the layer below). A layer sits at one of three in-plane offsets
``A = 0, B = (a1 + a2) / 3, C = 2 (a1 + a2) / 3``; the stacking ``ABAB...`` is HCP and
``ABCABC...`` is FCC (layers normal to the cubic [111] axis). Both fill
``pi / (3 sqrt 2) = 0.7405`` of space, every sphere touching twelve others at exactly
``2r`` (no overlap).

The lattice is anchored at the bounding-box centre of the mesh (plus an optional
offset within one cell), laid over the bounding box, and every site with signed
distance ``s >= (1 - clip_tol) r`` is kept (the sphere lies inside the surface up to
``clip_tol`` of its radius). With ``trials > 1`` random offsets are tried and the one
that keeps the most spheres wins. Lengths are in the mesh's units [length].
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .geometry import Surface

__all__ = ["lattice_sites", "pack_lattice", "PACKING_FRACTION"]

log = logging.getLogger(__name__)

#: Packing fraction of an infinite HCP or FCC lattice of touching spheres.
PACKING_FRACTION = math.pi / (3.0 * math.sqrt(2.0))


def lattice_sites(lo: np.ndarray, hi: np.ndarray, radius: float, kind: str = "hcp",
                  offset: np.ndarray | None = None) -> np.ndarray:
    """Sites (M, 3) [length] of an HCP or FCC lattice of spheres of radius ``radius``
    whose centres lie in the box ``[lo, hi]``; one site sits at ``offset`` (default: the
    origin) and close-packed layers are normal to z."""
    if kind not in ("hcp", "fcc"):
        raise ValueError(f"unknown lattice {kind!r}; use 'hcp' or 'fcc'")
    r = float(radius)
    o = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
    c = 2.0 * r * math.sqrt(2.0 / 3.0)
    dy = math.sqrt(3.0) * r
    period = 2 if kind == "hcp" else 3
    k = np.arange(math.floor((lo[2] - o[2]) / c) - 1, math.ceil((hi[2] - o[2]) / c) + 2)
    j = np.arange(math.floor((lo[1] - o[1]) / dy) - 2, math.ceil((hi[1] - o[1]) / dy) + 3)
    # x = 2r i + r j + shift_x: i must cover [lo_x, hi_x] for every j in range
    i_lo = math.floor((lo[0] - o[0]) / (2.0 * r) - 0.5 * j.max()) - 2
    i_hi = math.ceil((hi[0] - o[0]) / (2.0 * r) - 0.5 * j.min()) + 2
    i = np.arange(i_lo, i_hi + 1)
    out = []
    for kk in k:
        m = kk % period
        sx, sy = m * r, m * r / math.sqrt(3.0)  # m (a1 + a2) / 3
        jj, ii = np.meshgrid(j, i, indexing="ij")
        x = o[0] + 2.0 * r * ii + r * jj + sx
        y = o[1] + dy * jj + sy
        keep = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
        z = o[2] + c * kk
        if lo[2] <= z <= hi[2] and keep.any():
            out.append(np.column_stack([x[keep], y[keep], np.full(int(keep.sum()), z)]))
    if not out:
        return np.zeros((0, 3))
    return np.concatenate(out)


def pack_lattice(surface: Surface, radius: float, kind: str, rng: np.random.Generator, trials: int = 1,
                 clip_tol: float = 1e-3) -> np.ndarray:
    """Lattice packing of ``surface`` (see the module docstring).

    Args:
        surface: the closed surface on its device.
        radius: sphere radius [length].
        kind: ``"hcp"`` or ``"fcc"``.
        rng: source of the offsets tried when ``trials > 1``.
        trials: number of lattice offsets to try (the first is no offset).
        clip_tol: a sphere may poke through the surface by this share of its radius.

    Returns:
        centres (N, 3) in the surface's shifted coordinates [length].
    """
    r = float(radius)
    lo = surface.lo + r * (1.0 - clip_tol)
    hi = surface.hi - r * (1.0 - clip_tol)
    if np.any(hi < lo):
        return np.zeros((0, 3))
    cell = np.array([2.0 * r, math.sqrt(3.0) * r, 2.0 * r * math.sqrt(2.0 / 3.0) * (2 if kind == "hcp" else 3)])
    best = np.zeros((0, 3))
    for t in range(max(1, int(trials))):
        offset = np.zeros(3) if t == 0 else rng.uniform(0.0, 1.0, 3) * cell
        sites = lattice_sites(lo, hi, r, kind, offset)
        if len(sites) == 0:
            continue
        sd = surface.signed_distance(sites)
        kept = sites[sd >= r * (1.0 - clip_tol)]
        log.debug("lattice trial %d: %d of %d sites kept", t, len(kept), len(sites))
        if len(kept) > len(best):
            best = kept
    log.info("lattice packing (%s): %d spheres of radius %g", kind, len(best), r)
    return best
