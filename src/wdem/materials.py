"""Particle materials (LS-DYNA ``*MAT_ELASTIC``).

A material gives the density used for the default sphere mass and inertia
(paper eq. 1) and the elastic constants from which the contact stiffness is
scaled (paper eq. 3): the bulk (compression) modulus

    kappa = E / (3 (1 - 2 nu))                                  [force/length^2]

wdem is unit-agnostic: use any consistent system (SI, or the paper's
kg-mm-ms-kN-GPa).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Material"]


def _finite_positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"Material.{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"Material.{name} must be finite and > 0, got {value!r}")
    return v


@dataclass(frozen=True)
class Material:
    """Linear-elastic particle material, after ``*MAT_ELASTIC``.

    Args:
        density: RO, mass density [mass/length^3], > 0.
        youngs_modulus: E, Young's modulus [force/length^2], > 0.
        poisson_ratio: PR, Poisson's ratio [-], in (-1, 0.5).
        name: optional label used in outputs.
    """

    density: float
    youngs_modulus: float
    poisson_ratio: float
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "density", _finite_positive("density", self.density))
        object.__setattr__(self, "youngs_modulus", _finite_positive("youngs_modulus", self.youngs_modulus))
        try:
            nu = float(self.poisson_ratio)
        except (TypeError, ValueError):
            raise TypeError(f"Material.poisson_ratio must be a number, got {self.poisson_ratio!r}") from None
        if not math.isfinite(nu) or not (-1.0 < nu < 0.5):
            raise ValueError(
                f"Material.poisson_ratio must lie in (-1, 0.5) (0.5 would make the bulk modulus infinite), got {nu!r}"
            )
        object.__setattr__(self, "poisson_ratio", nu)
        kappa = self.bulk_modulus
        if not (math.isfinite(kappa) and kappa > 0.0):
            raise ValueError(
                f"Material: E = {self.youngs_modulus!r}, nu = {nu!r} give the bulk modulus E / (3 (1 - 2 nu)) = "
                f"{kappa!r}, which over- or underflows; check the units"
            )
        if not isinstance(self.name, str):
            raise TypeError(f"Material.name must be a string (a label for outputs), got {self.name!r}")

    @property
    def bulk_modulus(self) -> float:
        """kappa = E / (3 (1 - 2 nu)) [force/length^2] (paper eq. 3)."""
        return self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))
