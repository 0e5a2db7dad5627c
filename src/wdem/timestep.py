r"""Critical time step of the explicit scheme.

For a single linear spring-dashpot contact of stiffness ``K`` between masses with
effective mass ``m*`` the central-difference scheme is stable for

    dt < 2 / omega,    omega = sqrt(K / m*)

at any damping ratio, because wdem's dashpots are semi-implicit (see
:mod:`wdem.interactions.linear`; an explicit half-step dashpot would lower
the bound to Belytschko's ``(2 / omega)(sqrt(1 + z^2) - z)``). The stiffest, lightest
contact any sphere can make sets ``omega``:

- the normal mode: ``K_n`` of eq. 3 is largest against a wall (``NORMK k r``) where
  ``m* = m``; between two equal spheres ``K_n`` and ``m*`` both halve, so the same
  ``omega_n^2 = NORMK k r / m`` bounds both. With NORMK < 0, ``|NORMK| / m*`` with the
  smallest pair mass ``m* = m_min / 2``.
- the tangential mode of a rotating sphere: the contact point's effective inverse
  mass is ``1/m + r^2/I = 7 / (2m)`` for a solid sphere, so
  ``omega_t^2 = (7/2) SHEARK omega_n^2`` (equal to ``omega_n^2`` at SHEARK = 2/7).

In a packed bed a sphere has several contacts and its neighbours move too: the
highest mode of a chain of spheres already has ``omega = 2 sqrt(K / m) = sqrt(2)
omega_n``, and a dense frictional box (``tests/test_stability.py``) becomes unstable
between 0.5 and 0.6 of the single-contact bound. The estimate returned is therefore

    dt_crit = 1 / omega      (half the single-contact bound)

and ``dt = 0.9 dt_crit`` is stable on that dense box. The automatic step is
``dt_safety x dt_crit`` (default 0.2, i.e. about 16 steps per contact duration
``pi / omega`` of the stiffest contact). That keeps conserved quantities within ~0.2%
(second order), but damped impacts and resting forces converge at first order and are
a few % off there: runs that need single damped impacts or resting contact forces to
1% should use ``dt_safety`` of about 0.01 (``benchmarks/speed_vs_error.md``).
"""

from __future__ import annotations

import math

import numpy as np


__all__ = ["critical_time_step"]


def critical_time_step(spheres: dict[str, np.ndarray], contact, wall_scale: float = 1.0) -> float:
    """Estimate of the critical time step [time] of the linear law (:class:`wdem.ContactModel`
    ``contact``) for the scene's spheres (see module doc); other laws give their own
    (``law.critical_time_step``).

    ``wall_scale``: the largest penalty scale SFP of the scene's mesh walls and beams
    (their normal stiffness is ``SFP`` times a plane's), >= 1 counts."""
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
    omega_sq = omega_sq * max(1.0, float(wall_scale))
    if contact.rotational:
        # tangential mode of the contact point: 1/m + r^2/I (= 7/(2m) for a solid sphere)
        factor = np.max(contact.sheark * (1.0 + m * r**2 / inertia))
        omega_sq = omega_sq * max(1.0, float(factor))
    return 1.0 / math.sqrt(float(omega_sq))
