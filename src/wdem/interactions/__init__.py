"""Kernels per interaction family; each module documents its physics at the top.

- :mod:`wdem.interactions.particle_particle`: ``*CONTROL_DISCRETE_ELEMENT`` contact law
  (normal spring-dashpot, tangential spring with history and Coulomb cap, rolling
  resistance).
"""
