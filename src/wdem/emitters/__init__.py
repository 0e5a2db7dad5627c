"""Particle sources and active regions: a living particle population.

:class:`Injection` (``*DEFINE_DE_INJECTION``) and :class:`ActiveRegion`
(``*DEFINE_DE_ACTIVE_REGION``) describe them (:meth:`wdem.Scene.add_injection`,
:meth:`wdem.Scene.add_active_region`); :mod:`wdem.emitters.kernels` documents the device
algorithm and :mod:`wdem.emitters.pool` the slot bookkeeping.
"""

from .sources import ActiveRegion, Injection

__all__ = ["ActiveRegion", "Injection"]
