"""Sphere packing: fill a closed surface with spheres (as LS-PrePost's DiscGen does).

    import trimesh
    import wdem

    body = trimesh.creation.cylinder(radius=20.0, height=100.0)
    x, r = wdem.packing.fill(body, radii=[1.5, 1.0], fractions=[0.6, 0.4])   # random dense
    x, r = wdem.packing.fill(body, radius=1.0, method="lattice")             # HCP lattice

Two methods:

* ``"dense"`` (:mod:`wdem.packing.dense`): random centres relaxed by Warp kernels until
  no two spheres overlap by more than 1e-3 of the smaller radius and none pokes through
  the surface by more than 1% of its radius; equal spheres fill the interior (4 radii in
  from the wall) to a solid fraction of about 0.62 (0.618 to 0.628 measured; random
  loose packing is about 0.60, random close packing 0.64). Mixtures of radii with given
  shares of the solid volume.
* ``"lattice"`` (:mod:`wdem.packing.lattice`): hexagonal close packing (HCP or FCC,
  packing fraction 0.7405 in the bulk) of equal spheres, clipped to the volume.

The surface is any watertight, consistently wound triangle mesh (a cylinder, a torus, a
hollow cylinder, a part with holes); its inside is where the signed distance to the
mesh is positive (:mod:`wdem.packing.geometry`). Lengths are in the mesh's units
[length]. ``trimesh`` is only imported when a function here is called.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

import numpy as np
import warp as wp

from .dense import DenseOptions, pack_dense
from .geometry import Surface, as_trimesh, check_mesh
from .lattice import PACKING_FRACTION as LATTICE_PACKING_FRACTION
from .lattice import pack_lattice
from ..ordering import spatial_order

if TYPE_CHECKING:
    import trimesh

    MeshLike = Union[trimesh.Trimesh, str, os.PathLike]

__all__ = ["DenseOptions", "LATTICE_PACKING_FRACTION", "METHODS", "PackingStats", "fill", "measure"]

log = logging.getLogger(__name__)

#: The packing methods of :func:`fill`.
METHODS = ("dense", "lattice")
MAX_SPHERES = 1e9  # packings beyond this many spheres are surely a unit slip (and exhaust memory)


def _positive(name: str, value) -> float:
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise TypeError(f"{name} must be a number, not {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a finite length > 0, got {value!r}")
    return v


def _size_classes(radius, radii, fractions) -> tuple[np.ndarray, np.ndarray]:
    """Validated distinct radii and their volume fractions."""
    if (radius is None) == (radii is None):
        raise ValueError("give either radius=R (equal spheres) or radii=[r1, r2, ...] with fractions=[f1, f2, ...]")
    if radius is not None:
        if isinstance(radius, (Sequence, np.ndarray)):
            raise TypeError("radius is one number; for several sizes use radii=[...] with fractions=[...]")
        if fractions is not None:
            raise ValueError("fractions go with radii=[...]; with a single radius= leave them out")
        return np.array([_positive("radius", radius)]), np.ones(1)
    rs = np.array([_positive(f"radii[{k}]", v) for k, v in enumerate(np.atleast_1d(np.asarray(radii, dtype=object)))])
    if len(rs) == 0:
        raise ValueError("radii is empty; give at least one radius")
    if len(np.unique(rs)) != len(rs):
        raise ValueError(f"radii {rs.tolist()} repeat a value; list each radius once and add up its fractions")
    if fractions is None:
        if len(rs) == 1:
            return rs, np.ones(1)
        raise ValueError(f"{len(rs)} radii need fractions=[...] (their shares of the solid volume, summing to 1)")
    fs = np.asarray(fractions, dtype=np.float64).ravel()
    if len(fs) != len(rs):
        raise ValueError(f"{len(rs)} radii but {len(fs)} fractions; give one volume fraction per radius")
    if not np.all(np.isfinite(fs)) or np.any(fs < 0.0):
        raise ValueError(f"fractions must be finite and >= 0, got {fs.tolist()}")
    total = float(fs.sum())
    if abs(total - 1.0) > 1e-6:
        raise ValueError(
            f"fractions sum to {total:.9g}, not 1: they are shares of the solid volume "
            "(normalise them, e.g. f / sum(f))"
        )
    keep = fs > 0.0
    return rs[keep], fs[keep] / fs[keep].sum()


def fill(
    mesh: "MeshLike",
    radius: float | None = None,
    radii: Sequence[float] | None = None,
    fractions: Sequence[float] | None = None,
    method: str = "dense",
    seed: int = 0,
    *,
    packing_fraction: float | None = None,
    lattice: str = "hcp",
    lattice_trials: int = 1,
    device: str | None = None,
    options: DenseOptions | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fill the inside of a closed surface with non-overlapping spheres.

    Args:
        mesh: a watertight, consistently and outward wound :class:`trimesh.Trimesh`, or a
            path that ``trimesh.load`` reads [length].
        radius: radius of equal spheres [length]; or
        radii: several radii [length], with
        fractions: each radius' share of the solid volume (summing to 1).
        method: ``"dense"`` (random dense packing) or ``"lattice"`` (HCP/FCC, equal spheres).
        seed: seed of the random centres (``"dense"``) and lattice offsets (``lattice_trials > 1``).
        packing_fraction: target packing fraction of ``"dense"`` (default 0.625, from
            ``options``; the interior of a fill of equal spheres comes out about 0.003
            below it; above about 0.63 equal spheres near jamming and the relaxation
            slows down, then drops spheres).
        lattice: ``"hcp"`` (ABAB stacking) or ``"fcc"`` (ABC) for ``"lattice"``; layers normal to z.
        lattice_trials: lattice offsets to try; the one keeping most spheres wins.
        device: Warp device (``"cpu"``, ``"cuda:0"``; default: Warp's default device).
        options: further settings of ``"dense"`` (:class:`DenseOptions`).

    Returns:
        ``(positions, radii)``: sphere centres (N, 3) [length] and radii (N,) [length], float64,
        listed in Z-order (:func:`wdem.spatial_order`) so that a scene built from them in this
        order keeps neighbours close in memory (faster on a GPU).
        Every sphere lies inside the surface (protruding by at most 1% of its radius; at most
        0.1% for ``"lattice"``) and no two overlap by more than 1e-3 of the smaller radius.

    Raises:
        ValueError: with the repair to apply, for a mesh that is not closed or is wound
            inwards, a radius that is not a positive length or is too large for the volume,
            fractions that do not match the radii or do not sum to 1, or an unknown method.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; use 'dense' (random dense packing) or 'lattice' (HCP/FCC lattice)")
    rs, fs = _size_classes(radius, radii, fractions)
    if method == "lattice":
        if len(rs) > 1:
            raise ValueError("method='lattice' packs equal spheres; use method='dense' for a mixture of radii")
        if lattice not in ("hcp", "fcc"):
            raise ValueError(f"unknown lattice {lattice!r}; use 'hcp' or 'fcc'")
        if int(lattice_trials) < 1:
            raise ValueError(f"lattice_trials must be >= 1, got {lattice_trials!r}")
    opts = options if options is not None else DenseOptions()
    if packing_fraction is not None:
        opts = dataclasses.replace(opts, packing_fraction=float(packing_fraction))
    if method == "dense":
        phi = opts.packing_fraction
        if not (math.isfinite(phi) and 0.0 < phi < 0.7):
            raise ValueError(f"packing_fraction must be in (0, 0.7) (random close packing is about 0.64), got {phi!r}")

    tm = as_trimesh(mesh)
    check_mesh(tm)
    # the sphere count the volume asks for (at the densest packing, 0.74): refuse what no memory holds
    r = float(np.min(rs))
    r3 = r * r * r  # 0 or inf for absurd radii (a float product does not raise)
    count = 0.74 * abs(float(tm.volume)) / (4.0 / 3.0 * math.pi * r3) if r3 > 0.0 else math.inf
    if not count < MAX_SPHERES:
        raise ValueError(
            f"radius {float(np.min(rs)):.6g} would need about {count:.3g} spheres for the volume {float(tm.volume):.6g} "
            f"(more than {MAX_SPHERES:.0e}): use larger spheres, or check the units of the mesh and the radius"
        )
    dev = wp.get_device(device)
    surface = Surface.from_trimesh(tm, dev)
    rng = np.random.default_rng(seed)
    with wp.ScopedDevice(dev):
        if method == "lattice":
            x = pack_lattice(surface, float(rs[0]), lattice, rng, int(lattice_trials))
            if len(x) == 0:
                raise ValueError(
                    f"radius {rs[0]:.6g} is too large for the volume: no lattice site lies at least one radius "
                    "inside the surface. Use smaller spheres (or method='dense')."
                )
            r = np.full(len(x), rs[0])
        else:
            x, r = pack_dense(surface, rs, fs, rng, opts)
    x = x + surface.shift
    order = spatial_order(x, cell=2.0 * float(r.max()))  # GPU memory locality (wdem.ordering)
    return x[order], r[order].astype(np.float64)


@dataclass(frozen=True)
class PackingStats:
    """What :func:`measure` finds.

    Attributes:
        count: number of spheres.
        max_overlap: deepest overlap of two spheres / smaller radius (negative: none touch).
        max_protrusion: deepest protrusion through the surface / radius (negative: all inside).
        solid_fraction: total sphere volume / enclosed volume.
    """

    count: int
    max_overlap: float
    max_protrusion: float
    solid_fraction: float


def measure(mesh: "MeshLike", positions: np.ndarray, radii: np.ndarray, device: str | None = None) -> PackingStats:
    """Overlap and protrusion of a packing (Warp kernels; float32, so about 1e-6 of the
    body size in absolute error).

    Args:
        mesh: the closed surface [length].
        positions: sphere centres (N, 3) [length].
        radii: sphere radii (N,) or one radius [length].
    """
    tm = as_trimesh(mesh)
    check_mesh(tm)
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(x),)).copy()
    if len(x) == 0:
        return PackingStats(0, -1.0, -1.0, 0.0)
    from .dense import _Relaxer

    dev = wp.get_device(device)
    surface = Surface.from_trimesh(tm, dev)
    with wp.ScopedDevice(dev):
        ov, pr = _Relaxer(surface, x - surface.shift, r).measure()
    solid = float(np.sum(4.0 / 3.0 * math.pi * r**3))
    return PackingStats(len(x), ov, pr, solid / surface.volume)
