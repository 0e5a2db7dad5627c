r"""Critical time step of the explicit scheme.

For a single linear spring-dashpot contact of stiffness ``K`` between masses with
effective mass ``m*`` the central-difference scheme is stable for

    dt < dt_crit = 2 / omega,    omega = sqrt(K / m*)

at any damping ratio, because wdem's dashpots are semi-implicit (see
:mod:`wdem.interactions.particle_particle`; an explicit half-step dashpot would lower
the bound to Belytschko's ``(2 / omega)(sqrt(1 + z^2) - z)``). The estimate takes
the stiffest, lightest contact any sphere can make:

- the normal mode: ``K_n`` of eq. 3 is largest against a wall (``NORMK k r``) where
  ``m* = m``; between two equal spheres ``K_n`` and ``m*`` both halve, so the same
  ``omega_n^2 = NORMK k r / m`` bounds both. With NORMK < 0, ``|NORMK| / m*`` with the
  smallest pair mass ``m* = m_min / 2``.
- the tangential mode of a rotating sphere: the contact point's effective inverse
  mass is ``1/m + r^2/I = 7 / (2m)`` for a solid sphere, so
  ``omega_t^2 = (7/2) SHEARK omega_n^2`` (equal to ``omega_n^2`` at SHEARK = 2/7).

The automatic step is ``dt_safety x dt_crit`` (default 0.1; several contacts per
sphere stiffen it, and accuracy, not only stability, needs many steps per contact:
see ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import math

import numpy as np

from .models import ContactModel

__all__ = ["critical_time_step"]


def critical_time_step(spheres: dict[str, np.ndarray], contact: ContactModel) -> float:
    """Estimate of the critical time step [time] for the scene's spheres (see module doc)."""
    free = ~spheres["fixed"]
    if not free.any():
        return math.inf
    m = spheres["mass"][free]
    r = spheres["radius"][free]
    kr = spheres["kappa"][free] * r
    inertia = spheres["inertia"][free]
    if contact.normk > 0:
        omega_sq = np.max(contact.normk * kr / m)
    else:
        omega_sq = abs(contact.normk) / (0.5 * float(np.min(m)))
    if contact.rotational:
        # tangential mode of the contact point: 1/m + r^2/I (= 7/(2m) for a solid sphere)
        factor = np.max(contact.sheark * (1.0 + m * r**2 / inertia))
        omega_sq = omega_sq * max(1.0, float(factor))
    return 2.0 / math.sqrt(float(omega_sq))
