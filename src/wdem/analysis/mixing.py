r"""Mixing index in space: Lacey's (1954) index of a binary mixture over sampling cells.

Lacey, P. M. C. (1954), "Developments in the theory of particle mixing", *J. Appl. Chem.* 4,
257-268. Space is cut into cubic cells of side ``cell`` [length] (a grid fixed in space, one
corner at ``origin``); a cell with ``n_k`` spheres, ``a_k`` of them of species A, is a sample of
concentration ``c_k = a_k / n_k``. With ``p = sum a_k / sum n_k`` the overall fraction of A:

- sample variance ``S^2 = sum n_k (c_k - p)^2 / sum n_k`` (samples weighted by their size),
- fully segregated ``S_0^2 = p (1 - p)``,
- fully random ``S_R^2 = p (1 - p) / <n>`` (``<n>`` the mean spheres per sample),
- ``M = (S_0^2 - S^2) / (S_0^2 - S_R^2)``: 0 segregated, 1 random.

Cells with fewer than ``min_count`` spheres are left out (a nearly empty cell at the free
surface is noise, not a sample). The index counts spheres, not mass or volume.
"""

import numpy as np

__all__ = ["lacey_index"]


def lacey_index(positions, species, cell: float, *, origin=(0.0, 0.0, 0.0), min_count: int = 4) -> float:
    """Lacey's mixing index M [-] of the spheres at ``positions`` ((N, 3) [length]).

    Args:
        positions: (N, 3) sphere centres [length].
        species: (N,) bool, True for species A.
        cell: side of the cubic sampling cells [length], > 0.
        origin: a corner of the cell grid [length] (put the initial interface on cell faces).
        min_count: cells with fewer spheres are not samples.

    Returns:
        M in about [0, 1] (0: segregated, 1: random); NaN with fewer than two samples.
    """
    pos = np.asarray(positions, dtype=np.float64)
    a = np.asarray(species, dtype=bool)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"lacey_index: positions must have shape (N, 3), got {pos.shape}")
    if a.shape != (pos.shape[0],):
        raise ValueError(f"lacey_index: species must be a bool array of {pos.shape[0]} entries, got shape {a.shape}")
    if not cell > 0.0:
        raise ValueError(f"lacey_index: cell must be > 0 [length], got {cell!r}")
    idx = np.floor((pos - np.asarray(origin, dtype=np.float64)) / cell).astype(np.int64)
    _, inv = np.unique(idx, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n = np.bincount(inv).astype(np.float64)
    na = np.bincount(inv, weights=a.astype(np.float64))
    keep = n >= int(min_count)
    n, na = n[keep], na[keep]
    if n.size < 2:
        return float("nan")
    p = na.sum() / n.sum()
    s0 = p * (1.0 - p)
    if s0 == 0.0:
        return float("nan")  # one species only: mixing is undefined
    s2 = float(np.sum(n * (na / n - p) ** 2) / n.sum())
    sr = s0 / n.mean()
    return float((s0 - s2) / (s0 - sr))
