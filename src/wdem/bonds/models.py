"""Bond models: the fields of LS-DYNA's ``*DEFINE_DE_BOND`` (paper section 2.4).

Pure-Python, validated scene descriptions, passed to :meth:`wdem.Scene.add_bonds`.
The physics they switch on is documented where it is computed:
:mod:`wdem.bonds.parallel` (BDFORM = 1) and :mod:`wdem.bonds.elastic` (BDFORM = 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ParallelBond", "ElasticBond"]


def _num(cls: str, name: str, value, lo: float | None = None, lo_open: bool = False, hi: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{cls}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{cls}.{name} must be finite, got {value!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{cls}.{name} must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{cls}.{name} must be <= {hi:g}, got {value!r}")
    return v


@dataclass(frozen=True)
class ParallelBond:
    """BDFORM = 1: parallel bonds with prescribed stiffnesses and strengths (Potyondy & Cundall 2004).

    A bond is a short elastic beam of circular cross-section (radius ``sfa min(r1, r2)``)
    glued between two spheres; it resists stretching, shearing, bending and twisting.
    Physics, units and the failure rule: :mod:`wdem.bonds.parallel`.

    Args:
        pbn: PBN, normal stiffness per unit bond area [force/length^3] (stress per unit
            relative normal displacement), > 0. A bond of cross-section ``A`` has the normal
            stiffness ``pbn A`` [force/length] and the bending stiffness ``pbn I``
            [force length/radian]. (To give a bond modulus ``E_b`` instead, use
            ``pbn = E_b / (r1 + r2)``.)
        pbs: PBS, shear stiffness per unit bond area [force/length^3], > 0: shear ``pbs A``,
            twisting ``pbs J``.
        pbn_s: PBN_S, normal (tensile) strength [force/length^2], >= 0; 0 = unbreakable.
        pbs_s: PBS_S, shear strength [force/length^2], >= 0; 0 = unbreakable.
        sfa: SFA, bond radius multiplier [-], > 0: bond radius ``sfa min(r1, r2)``.
        alpha: ALPHA, damping of the bond as a ratio of critical damping [-], in [0, 1],
            applied to each of the four modes.
        maxgap: MAXGAP, creation rule: spheres are bonded when their surface gap
            ``|x1 - x2| - r1 - r2`` is at most ``maxgap min(r1, r2)`` (maxgap > 0) or
            ``|maxgap|`` [length] (maxgap < 0); 0 bonds touching or overlapping spheres only.
    """

    pbn: float
    pbs: float
    pbn_s: float = 0.0
    pbs_s: float = 0.0
    sfa: float = 1.0
    alpha: float = 0.0
    maxgap: float = 1.0e-4

    bdform = 1

    def __post_init__(self) -> None:
        c = "ParallelBond"
        object.__setattr__(self, "pbn", _num(c, "pbn", self.pbn, 0.0, True))
        object.__setattr__(self, "pbs", _num(c, "pbs", self.pbs, 0.0, True))
        object.__setattr__(self, "pbn_s", _num(c, "pbn_s", self.pbn_s, 0.0))
        object.__setattr__(self, "pbs_s", _num(c, "pbs_s", self.pbs_s, 0.0))
        object.__setattr__(self, "sfa", _num(c, "sfa", self.sfa, 0.0, True))
        object.__setattr__(self, "alpha", _num(c, "alpha", self.alpha, 0.0, hi=1.0))
        object.__setattr__(self, "maxgap", _num(c, "maxgap", self.maxgap))

    def gap_limit(self, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
        """Largest surface gap [length] at which spheres of radii ``r1``, ``r2`` are bonded."""
        if self.maxgap >= 0.0:
            return self.maxgap * np.minimum(r1, r2)
        return np.full(np.broadcast(r1, r2).shape, -self.maxgap)


@dataclass(frozen=True, eq=False)
class ElasticBond:
    """BDFORM = 2 (newer manuals: ``*DEFINE_DE_HBOND``): bonds whose stiffness makes the
    assembly the linear-elastic solid of the spheres' material (E, nu), with brittle failure
    from fracture energies. Formulation, its range and limits: :mod:`wdem.bonds.elastic`.

    Args:
        pbk_sf: PBK_SF, scale factor of the volumetric (bulk) stiffness [-], > 0.
        pbs_sf: PBS_SF, scale factor of the shear (deviatoric) stiffness [-], > 0.
        fenrgk: FENRGK, fracture energy release rate of the volumetric (opening) part
            [energy/length^2 = force/length], >= 0; 0 = never fails that way.
        fenrgs: FENRGS, fracture energy release rate of the shear (deviatoric) part
            [force/length], >= 0; 0 = never fails that way.
        bondr: BONDR, bond radius [length], > 0, an absolute centre distance: each sphere is
            bonded to every selected sphere whose centre lies within ``bondr`` of its own
            (``|x1 - x2| <= bondr``). It must exceed the nearest-neighbour centre distance;
            about 1.5 times the typical spacing is recommended (see :mod:`wdem.bonds.elastic`).
        alpha: ALPHA, damping of each bond as a ratio of critical damping [-], in [0, 1].
        precrack: PRECRK: a shell surface (a ``trimesh.Trimesh`` or ``(vertices (n, 3),
            faces (m, 3))`` [length]) that no bond may cross: bonds whose centre-to-centre
            segment intersects one of its triangles are not created. None: no pre-crack.
    """

    pbk_sf: float = 1.0
    pbs_sf: float = 1.0
    fenrgk: float = 0.0
    fenrgs: float = 0.0
    bondr: float = 0.0
    alpha: float = 0.0
    precrack: Any = None

    bdform = 2

    def __post_init__(self) -> None:
        c = "ElasticBond"
        object.__setattr__(self, "pbk_sf", _num(c, "pbk_sf", self.pbk_sf, 0.0, True))
        object.__setattr__(self, "pbs_sf", _num(c, "pbs_sf", self.pbs_sf, 0.0, True))
        object.__setattr__(self, "fenrgk", _num(c, "fenrgk", self.fenrgk, 0.0))
        object.__setattr__(self, "fenrgs", _num(c, "fenrgs", self.fenrgs, 0.0))
        bondr = _num(c, "bondr", self.bondr)
        if bondr <= 0.0:
            raise ValueError(
                f"ElasticBond.bondr must be > 0: it is the absolute bond radius, a centre distance [length] "
                f"(about 1.5 x the sphere spacing), got {self.bondr!r}"
            )
        object.__setattr__(self, "bondr", bondr)
        object.__setattr__(self, "alpha", _num(c, "alpha", self.alpha, 0.0, hi=1.0))
        if self.precrack is not None:
            object.__setattr__(self, "precrack", _shell(self.precrack))



def _shell(mesh) -> tuple[np.ndarray, np.ndarray]:
    """A pre-crack shell as float64 vertices (n, 3) and int64 faces (m, 3)."""
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    else:
        try:
            v, f = mesh
        except (TypeError, ValueError):
            raise TypeError(
                "ElasticBond.precrack must be a trimesh.Trimesh or a (vertices (n, 3), faces (m, 3)) tuple, "
                f"got {type(mesh).__name__}"
            ) from None
        try:
            v, f = np.asarray(v, dtype=np.float64), np.asarray(f)
        except (TypeError, ValueError):
            raise TypeError("ElasticBond.precrack: vertices must be numbers of shape (n, 3) and faces integers of "
                            "shape (m, 3)") from None
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
        raise ValueError(f"ElasticBond.precrack: vertices must be finite with shape (n >= 3, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"ElasticBond.precrack: faces must be integers with shape (m >= 1, 3), got {f.shape}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"ElasticBond.precrack: face indices must lie in [0, {v.shape[0]}), the vertex count")
    return v.copy(), f.astype(np.int64)
