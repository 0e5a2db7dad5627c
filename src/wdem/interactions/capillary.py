r"""Capillary (liquid-bridge) forces between wet spheres and walls: CAP = 1 (paper eqs. 7-9, Karajan et al.).

For spheres of radii ``r_1``, ``r_2`` [length] at surface gap ``s = |x_1 - x_2| - r_1 - r_2``
[length] (negative in contact):

- bridge volume (eq. 7) ``V = 4/3 pi (r_1^3 + r_2^3) CAPVOL / 10`` [length^3],
- rupture gap (eq. 8) ``s_crit = (1 + CAPANG / 2) V^(1/3)`` [length], CAPANG in radians,
- ``r_bar = 2 r_1 r_2 / (r_1 + r_2)`` [length],
- in contact (``s <= 0``): ``F = 2 pi GAMMA r_bar cos(CAPANG)`` [force], attractive;
- separated, ``0 < s <= s_crit`` (Rabinovich et al. 2005):
  ``F = 2 pi GAMMA r_bar cos(CAPANG) / (1 + s / (2 d_sp))``,
  ``2 d_sp = -s + sqrt(s^2 + 2 V / (pi r_bar))``; continuous at ``s = 0``.

The paper's printed trailing term ``- 2 pi GAMMA r_bar cos(CAPANG)`` is read as
Rabinovich's small ``2 pi R GAMMA sin(alpha) sin(theta + alpha)`` correction and
omitted (our reading of the paper). The force acts along the line of centres, on top of the mechanical
contact force (whose clamp at zero applies to the mechanical part only).

Hysteresis (per pair, in the contact history): a bridge forms when the spheres touch,
lives while ``s <= s_crit``, and does not re-form until they touch again. The pair lists
reach ``s_crit`` beyond contact (their skin is widened by the largest ``s_crit``), so a
live bridge is never dropped by a rebuild.

Walls (planes and meshes) are spheres of infinite radius: ``r_bar = 2 r`` (pull-off
force ``4 pi GAMMA r cos(CAPANG)``), with the bridge volume of the sphere alone,
``V = 4/3 pi r^3 CAPVOL / 10`` (eq. 7 with the wall's share left out: it would be
infinite).
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

__all__ = ["make_capillary_functions"]


@lru_cache(maxsize=None)
def make_capillary_functions(F):
    """Warp functions ``pair_force(r1, r2, gap, prm)`` and ``wall_force(r, gap, prm)`` returning
    ``(F [force] >= 0, alive)``, where ``alive`` is False beyond the rupture gap. ``prm`` is the
    contact-parameter struct (fields ``gamma``, ``cos_ang``, ``vfac`` = 4/3 pi CAPVOL / 10 and
    ``crit`` = 1 + CAPANG / 2)."""
    zero = F(0.0)
    one = F(1.0)
    two = F(2.0)
    pi = F(3.14159265358979)
    third = F(1.0 / 3.0)

    @wp.func
    def bridge(rbar: F, vol: F, gap: F, gamma: F, cos_ang: F, crit: F):
        s_crit = crit * wp.pow(vol, third)
        f = zero
        alive = gap <= s_crit
        if alive:
            f0 = two * pi * gamma * rbar * cos_ang
            if gap <= zero:
                f = f0
            else:
                two_dsp = -gap + wp.sqrt(gap * gap + two * vol / (pi * rbar))
                f = f0 / (one + gap / two_dsp)
        return f, alive

    @wp.func
    def pair_force(r1: F, r2: F, gap: F, gamma: F, cos_ang: F, vfac: F, crit: F):
        return bridge(two * r1 * r2 / (r1 + r2), vfac * (r1 * r1 * r1 + r2 * r2 * r2), gap, gamma, cos_ang, crit)

    @wp.func
    def wall_force(r: F, gap: F, gamma: F, cos_ang: F, vfac: F, crit: F):
        return bridge(two * r, vfac * r * r * r, gap, gamma, cos_ang, crit)

    out = SimpleNamespace()
    out.pair_force = pair_force
    out.wall_force = wall_force
    return out
