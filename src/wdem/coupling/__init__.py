"""Particle-structure coupling (paper 2.3): walls the spheres touch.

- :mod:`wdem.coupling.plane`: analytic infinite planes (a sphere of infinite radius),
  using the scene's contact model.
"""
