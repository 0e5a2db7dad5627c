"""wdem inside Newton scenes (`Newton <https://github.com/newton-physics/newton>`_ 1.8,
built on the same Warp): the granular solver of a Newton model, coupled both ways.

- :class:`NewtonCoupling`: a wdem scene of spheres with Newton cloth (particles with
  triangles) and rigid bodies (box, sphere, capsule, cylinder, mesh shapes) as walls,
  exchanging kinematics and forces on the device every Newton step (several DEM steps per
  Newton step).
- :class:`SolverDEM`: Newton's solver interface over a Newton model's particles with
  wdem's contact law (history, rolling resistance, capillarity, walls from the model's
  static shapes).

Needs the ``newton`` extra: ``pip install "wdem[newton]"``.
"""

try:
    import newton as _newton  # noqa: F401
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError("wdem.newton needs Newton 1.8: pip install \"wdem[newton]\"") from exc

from .coupling import CoupledBody, CoupledCloth, NewtonCoupling, apply_drag
from .shapes import body_shape_mesh, cloth_triangles
from .solver import SolverDEM

__all__ = ["NewtonCoupling", "apply_drag", "CoupledCloth", "CoupledBody", "SolverDEM", "body_shape_mesh", "cloth_triangles"]
