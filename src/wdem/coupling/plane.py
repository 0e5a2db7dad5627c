r"""Analytic plane walls: the wall as a sphere of infinite radius (paper 2.3).

A plane through ``p`` with unit normal ``n`` (pointing into the space the spheres
occupy) is touched by sphere i with overlap ``d = r_i - (x_i - p) . n`` [length].
The contact law is the scene's particle-particle law (:mod:`wdem.interactions.law`; its
``wall`` function) in the limit ``r_j -> infinity``, ``m_j -> infinity``:

- the law's wall stiffness (linear: ``K_n = NORMK k_i r_i`` or ``|NORMK|`` [force/length];
  Hertz-Mindlin: the sphere's own moduli against a rigid body, ``R* = r_i``),
- effective mass ``m* = m_i``, effective rolling radius ``R* = r_i``,
- contact-point velocity ``v_rel = v_i - r_i w_i x n`` (the wall is at rest),
- tangential spring with history per (sphere, plane) pair, Coulomb cap FRIC,
  friction torque ``(-r_i n) x F_t``, rolling (and twisting) resistance FRICR on ``w_i``.

A sphere whose centre has passed behind the plane still feels the half-space
(``d > r_i``), so it is pushed back rather than released.

With the resolved scheme (the law's ``scheme="resolved"``, :mod:`wdem.interactions.mechanics`)
the contact is evaluated while ``d + |v_n| dt / 2 > 0`` (its gap closes within half a step) and
the central-force contact keeps its history (the rate memory ``wn``).
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..interactions.law import LawKey, law_functions
from ..particles import ParticleTypes

__all__ = ["make_plane_functions"]


@lru_cache(maxsize=None)
def make_plane_functions(types: ParticleTypes, law: LawKey):
    """Warp functions for sphere-plane contact: ``central(x, v, p, pp, pn, prm, dt) -> force`` and,
    for rotational scenes, ``frictional(s, p, inv_i_share, pp, pn, hist, prm, dt) -> (force,
    torque, hist_new)``; ``p`` the sphere's ``Props``."""
    F = types.F
    V = types.V
    Props = types.Props
    lf = law_functions(types, law)
    Params = lf.Params
    H = lf.H
    zero = F(0.0)
    half = F(0.5)
    resolved = dict(law.options).get("scheme") == "resolved"

    @wp.func
    def in_reach(d: F, v: V, n: V, dt: F):
        # in touch, or (resolved scheme) closing within half a step
        ok = d > zero
        if wp.static(resolved):
            ok = d + half * dt * wp.abs(wp.dot(v, n)) > zero
        return ok

    @wp.func
    def central(x: V, v: V, p: Props, pp: V, n: V, prm: Params, dt: F):
        r = p.radius
        d = r - wp.dot(x - pp, n)
        f = V(zero, zero, zero)
        if d > zero:
            inv_m = p.inv_mass
            fn = lf.wall_central(n, d, v, F(1.0) / inv_m, inv_m, r, p, prm, dt)
            f = fn * n
        return f

    @wp.func
    def central_h(x: V, v: V, p: Props, pp: V, n: V, hist: H, prm: Params, dt: F):
        r = p.radius
        d = r - wp.dot(x - pp, n)
        f = V(zero, zero, zero)
        h = H()
        if in_reach(d, v, n, dt):
            inv_m = p.inv_mass
            fn, h = lf.wall_central_h(n, d, v, F(1.0) / inv_m, inv_m, r, p, hist, prm, dt)
            f = fn * n
        return f, h

    @wp.func
    def frictional(x: V, v: V, w: V, p: Props, inv_i_share: F, pp: V, n: V, xi: H, prm: Params, dt: F):
        # inv_i_share: 1/I times the number of contacts sharing the rolling-torque limiter
        r = p.radius
        d = r - wp.dot(x - pp, n)
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        h = H()
        if in_reach(d, v, n, dt):
            inv_m = p.inv_mass
            v_rel = v - wp.cross(r * w, n)
            f, ft, troll, h = lf.wall(n, d, v_rel, w, F(1.0) / inv_m, inv_m, inv_m + r * r * p.inv_inertia, r,
                                      inv_i_share, p, xi, prm, dt)
            t = wp.cross(-r * n, ft) + troll
        return f, t, h

    funcs = SimpleNamespace()
    funcs.central = central
    funcs.central_h = central_h
    funcs.frictional = frictional
    return funcs
