r"""Analytic plane walls: the wall as a sphere of infinite radius (paper 2.3, SPEC 3).

A plane through ``p`` with unit normal ``n`` (pointing into the space the spheres
occupy) is touched by sphere i with overlap ``d = r_i - (x_i - p) . n`` [length].
The contact law is the particle-particle law of
:mod:`wdem.interactions.particle_particle` in the limit ``r_j -> infinity``,
``m_j -> infinity``:

- normal stiffness ``K_n = NORMK k_i r_i`` (NORMK > 0) or ``|NORMK|`` [force/length],
- effective mass ``m* = m_i``, effective rolling radius ``R* = r_i``,
- contact-point velocity ``v_rel = v_i - r_i w_i x n`` (the wall is at rest),
- tangential spring with history per (sphere, plane) pair, Coulomb cap FRIC,
  friction torque ``(-r_i n) x F_t``, rolling (and twisting) resistance FRICR on ``w_i``.

A sphere whose centre has passed behind the plane still feels the half-space
(``d > r_i``), so it is pushed back rather than released.
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..interactions.particle_particle import make_contact_functions
from ..particles import ParticleTypes

__all__ = ["make_plane_functions"]


@lru_cache(maxsize=None)
def make_plane_functions(types: ParticleTypes, normk_absolute: bool, clamp: bool, rolling: bool,
                         epsd: bool = False, cap: bool = False):
    """Warp functions for sphere-plane contact: ``central(...) -> force`` and, for
    rotational scenes, ``frictional(...) -> (force, torque, xi_new)``."""
    F = types.F
    V = types.V
    cf = make_contact_functions(types, normk_absolute, clamp, rolling, epsd, cap)
    Params = cf.Params
    H = cf.H
    zero = F(0.0)

    @wp.func
    def central(x: V, v: V, r: F, inv_m: F, kr: F, p: V, n: V, prm: Params, dt: F):
        d = r - wp.dot(x - p, n)
        f = V(zero, zero, zero)
        if d > zero:
            kn = cf.stiffness_wall(kr, prm)
            fn = cf.normal_force(n, d, v, F(1.0) / inv_m, inv_m, kn, prm, dt)
            f = fn * n
        return f

    @wp.func
    def frictional(
        x: V, v: V, w: V, r: F, inv_m: F, inv_i: F, inv_i_share: F, kr: F, p: V, n: V, xi: H, prm: Params, dt: F
    ):
        # inv_i_share: 1/I times the number of contacts sharing the rolling-torque limiter
        d = r - wp.dot(x - p, n)
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        h = H()
        if d > zero:
            kn = cf.stiffness_wall(kr, prm)
            v_rel = v - wp.cross(r * w, n)
            f, ft, troll, h = cf.frictional(
                n, d, v_rel, w, F(1.0) / inv_m, inv_m, inv_m + r * r * inv_i, kn, r, inv_i_share, xi, prm, dt
            )
            t = wp.cross(-r * n, ft) + troll
        return f, t, h

    funcs = SimpleNamespace()
    funcs.central = central
    funcs.frictional = frictional
    return funcs
