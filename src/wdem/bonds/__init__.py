"""Bonded particles (paper 2.4, ``*DEFINE_DE_BOND``): elastic solids and brittle fracture.

- :class:`ParallelBond` (BDFORM = 1, :mod:`wdem.bonds.parallel`): parallel bonds with
  prescribed normal and shear stiffnesses and strengths (Potyondy & Cundall 2004);
- :class:`ElasticBond` (BDFORM = 2, :mod:`wdem.bonds.elastic`): bonds to all neighbours within
  BONDR whose stiffness makes the assembly the material's linear-elastic solid, brittle failure
  from fracture energies, optional pre-crack surface.

Add them with :meth:`wdem.Scene.add_bonds`; after ``Scene.build`` the bond state is
``Simulation.bonds`` (:class:`wdem.bonds.system.BondSystem`): ``intact_fraction()``,
``broken_count()``, ``bond_pairs()``, ``bond_forces()``.
"""

from .models import ElasticBond, ParallelBond

__all__ = ["ElasticBond", "ParallelBond"]
