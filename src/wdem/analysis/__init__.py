"""Outputs for analysis: the contact network, coarse-grained continuum fields and macroscopic measures.

- :mod:`wdem.analysis.contacts`: :class:`ContactNetwork`, what :meth:`wdem.Simulation.contacts`
  returns (per-contact points, normals, overlaps, forces and states: force chains);
- :mod:`wdem.analysis.coarse`: :func:`coarse_grain`, density, solid fraction, momentum,
  velocity, kinetic and contact stress and fabric fields on a grid or at points, after
  Goldhirsch (2010) and Weinhart et al. (2012), with :func:`write_vti` for ParaView;
- :mod:`wdem.analysis.measures`: coordination number, the force distribution P(f / <f>),
  wall pressure profiles and Janssen's fit;
- :mod:`wdem.analysis.mixing`: Lacey's (1954) mixing index.
"""

from .coarse import CoarseFields, Grid, coarse_grain, write_vti
from .contacts import ContactNetwork, plane_code, plane_index, wall_code, wall_index
from .measures import (Coordination, JanssenFit, WallProfile, coordination_number, fit_janssen,
                       force_distribution, janssen_pressure, wall_pressure_profile)
from .mixing import lacey_index

from .coarse import read_vti

__all__ = ["CoarseFields", "ContactNetwork", "Coordination", "Grid", "JanssenFit", "WallProfile", "coarse_grain",
           "coordination_number", "fit_janssen", "force_distribution", "janssen_pressure", "lacey_index",
           "plane_code", "plane_index", "read_vti", "wall_code", "wall_index", "wall_pressure_profile", "write_vti"]
