"""Material presets of the paper's funnel study (section 4.1, Fig. 8).

Units: the paper's **kg, mm, ms, kN, GPa** system (density [kg/mm^3], surface tension
GAMMA [kN/mm], stiffness [kN/mm], time [ms]). Use gravity ``(0, 0, -9.81e-3)`` [mm/ms^2]
with them.

From the paper's table (five columns: foamed clay, dry sand, wet sand, fresh concrete,
"water"): RHO, particle-particle FRIC and FRICR, particle-wall FRICS and FRICD, CAP and
GAMMA. Not in the table, chosen here and the same for all five:

- Young's modulus 0.05 GPa and Poisson's ratio 0.3 (a DEM-soft stiffness: with
  NORMK = 0.01, the time step for 1 mm spheres is ~1e-3 ms),
- NDAMP = TDAMP = 0.5 and wall DAMP = 0.5,
- CAPVOL = 0.1 and CAPANG = 0.2 rad (the example card's 10.0 would be degrees),
- the EPSD rolling model, so that the piles the presets build come to rest.

Each preset gives a :class:`wdem.Material`, a :class:`wdem.ContactModel` and a
:class:`wdem.SurfaceCoupling`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .materials import Material
from .models import ContactModel
from .structures import SurfaceCoupling

__all__ = ["Preset", "PRESETS", "preset", "foamed_clay", "dry_sand", "wet_sand", "fresh_concrete", "water"]

GRAVITY = (0.0, 0.0, -9.81e-3)  # [mm/ms^2]

# name: (RHO [kg/mm^3], P-P FRIC, P-P FRICR, P-W FRICS, P-W FRICD, CAP, GAMMA [kN/mm])
_TABLE = {
    "foamed_clay": (0.80e-6, 0.57, 0.10, 0.27, 0.01, 0, 0.0),
    "dry_sand": (2.63e-6, 0.57, 0.10, 0.30, 0.01, 0, 0.0),
    "wet_sand": (2.63e-6, 0.57, 0.01, 0.30, 0.01, 1, 7.20e-8),
    "fresh_concrete": (2.63e-6, 0.10, 0.01, 0.10, 0.01, 1, 2.00e-6),
    "water": (1.0e-6, 0.00, 0.00, 0.01, 0.00, 1, 7.2e-8),
}
_E = 0.05  # [GPa]
_NU = 0.3
_DAMP = 0.5
_CAPVOL = 0.1
_CAPANG = 0.2  # [rad]


@dataclass(frozen=True)
class Preset:
    """One material of the funnel study: ``material``, ``contact`` (particle-particle) and
    ``coupling`` (particle-wall), in kg-mm-ms-kN-GPa units."""

    name: str
    material: Material
    contact: ContactModel
    coupling: SurfaceCoupling


def preset(name: str) -> Preset:
    """The preset ``name``: one of ``foamed_clay``, ``dry_sand``, ``wet_sand``,
    ``fresh_concrete``, ``water``."""
    if name not in _TABLE:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(_TABLE)}")
    rho, fric, fricr, fric_s, fric_d, cap, gamma = _TABLE[name]
    mat = Material(density=rho, youngs_modulus=_E, poisson_ratio=_NU)
    kw = {"cap": 1, "gamma": gamma, "capvol": _CAPVOL, "capang": _CAPANG} if cap else {}
    contact = ContactModel(ndamp=_DAMP, tdamp=_DAMP if fric > 0 else 0.0, fric=fric, fricr=fricr,
                           rolling="epsd", **kw)
    coupling = SurfaceCoupling(fric_s=fric_s, fric_d=fric_d, damp=_DAMP)
    return Preset(name, mat, contact, coupling)


def foamed_clay() -> Preset:
    """Foamed clay (light, dry): RHO 0.8e-6 kg/mm^3, FRIC 0.57, FRICR 0.10."""
    return preset("foamed_clay")


def dry_sand() -> Preset:
    """Dry sand: RHO 2.63e-6 kg/mm^3, FRIC 0.57, FRICR 0.10, no capillarity."""
    return preset("dry_sand")


def wet_sand() -> Preset:
    """Wet sand: dry sand's friction, FRICR 0.01, CAP = 1 with GAMMA 7.2e-8 kN/mm (water)."""
    return preset("wet_sand")


def fresh_concrete() -> Preset:
    """Fresh concrete: FRIC 0.10, FRICR 0.01, CAP = 1 with GAMMA 2e-6 kN/mm (a strong binder)."""
    return preset("fresh_concrete")


def water() -> Preset:
    """"Water": frictionless wet spheres, RHO 1e-6 kg/mm^3, GAMMA 7.2e-8 kN/mm."""
    return preset("water")


PRESETS = tuple(_TABLE)
