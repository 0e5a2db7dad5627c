r"""Contact mechanics shared by the contact laws: the normal spring-dashpot, the
Cundall-Strack tangential spring with a Coulomb cap, and rolling resistance.

A law (:mod:`wdem.interactions.linear`, :mod:`wdem.interactions.hertz_mindlin`) computes,
for one contact and its current overlap ``d`` [length], four coefficients and hands them
to these functions:

- ``kn`` [force/length]: the normal spring is ``kn d`` (the secant stiffness: a constant for
  a linear spring, ``4/3 E* sqrt(R* d)`` for Hertz);
- ``dn`` [force time/length]: the normal dashpot coefficient;
- ``kt`` [force/length]: the tangential spring stiffness;
- ``dtd`` [force time/length]: the tangential dashpot coefficient.

Notation (per contact, on sphere i): unit normal ``n`` from the other body to i, overlap
``d > 0``, relative velocity of the contact points ``v_rel`` [length/time], its normal part
``v_n = v_rel . n`` and tangential part ``v_t``, relative spin ``w_rel`` [1/time], effective
mass ``m*`` with ``inv_m = 1 / m*`` [1/mass], the contact point's tangential mobility
``inv_m_t = 1/m_i + 1/m_j + r_i^2/I_i + r_j^2/I_j`` [1/mass], effective rolling radius
``R*`` [length] and the pair's inverse rotational inertia ``inv_i_sum`` [1/(mass length^2)]
(shared among a sphere's contacts).

**Normal force** ``F_n = kn d - dn v_n`` along ``n``. The integrator keeps velocities at
half steps; the dashpot is evaluated semi-implicitly, with the dashpot's own deceleration
over the half step taken implicitly, ``v_n = v_n^{-1/2} / (1 + h dn / (2 m*))`` (``h`` the
time step). This keeps the explicit scheme stable beyond ``dt = 1.3 / omega`` up to a damping
ratio of 0.9 (the plain half-step dashpot drops to Belytschko's
``(2 / omega)(sqrt(1 + z^2) - z)``, 0.89 / omega at z = 0.9) and adds no force at rest.
With the clamp (``clamp_normal=True``) ``F_n = max(F_n, 0)``: the dashpot never pulls the
bodies together and the contact ends when the force reaches zero.

**Tangential force** (Cundall & Strack 1979, spring with history): the spring ``xi`` [length]
is first rotated into the current tangent plane (projected and rescaled to its old length),
then incremented by ``v_t dt``. The trial force ``F_t = -kt xi - dtd v_t`` (semi-implicit
dashpot with the mobility ``inv_m_t``) is capped at ``FRIC F_n``; on slip the force is
rescaled to the cap and the spring reset consistently, ``xi = -(F_t + dtd v_t) / kt``. The
force acts at the contact point: the caller applies the torque ``(-r_i n) x F_t``.

**Rolling resistance** (FRICR > 0), applied to ``w_rel`` (rolling and twisting):

- constant torque (Ai et al. 2011, model A): ``|M| = FRICR F_n R*`` against ``w_rel``,
  limited so that it cannot reverse ``w_rel`` within one step,
  ``|M| <= |w_rel| / (dt inv_i_sum)``;
- EPSD (Ai et al. 2011, model C; LIGGGHTS' ``rolling_friction epsd`` with ``torsionTorque on``,
  not its ``epsd2``, which takes ``k_r = k_t R*^2`` with no dashpot and no twisting): a rolling
  spring torque kept per contact, ``M_r <- M_r - k_r w_rel dt`` with ``k_r = 2.25 kn (FRICR R*)^2``
  [force length], capped at ``FRICR F_n R*``; below the cap a dashpot ``-C_r w_rel``,
  ``C_r = 2 ROLLING_DAMPING sqrt(I* k_r)``, ``I* = 1 / inv_i_sum``.

The history struct holds what the scene needs: ``xi`` (rotational scenes), ``mr`` (EPSD) and
``wet`` (capillary bridges, :mod:`wdem.interactions.capillary`).

Every term is odd under the exchange i <-> j, so the two directed copies of a contact
compute exactly opposite forces (momentum is conserved and gathers need no atomics).
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..particles import ParticleTypes, make_struct

__all__ = ["history_type", "make_mechanics"]


@lru_cache(maxsize=None)
def history_type(types: ParticleTypes, epsd: bool, cap: bool = False):
    """Per-contact history: the tangential spring (vec3 [length]) alone, or a struct of what
    the scene needs: ``xi`` (the spring, rotational scenes), ``mr`` (the EPSD rolling spring
    torque [force length]) and ``wet`` (1 while a liquid bridge lives, CAP = 1)."""
    if not epsd and not cap:
        return types.V
    fields = {}
    if types.rotational:
        fields["xi"] = types.V
    if epsd:
        fields["mr"] = types.V
    if cap:
        fields["wet"] = wp.int32
    # the name carries the particle types' tag: Warp identifies kernels by source and struct names,
    # so structs of different specialisations must not share a name
    name = "ContactHistory_" + "_".join(fields) + "_" + (types.tag or ("f32" if types.F is wp.float32 else "f64"))
    return make_struct(name, fields, __name__)


@lru_cache(maxsize=None)
def make_mechanics(types: ParticleTypes, clamp: bool, rolling: bool, epsd: bool = False, cap: bool = False):
    """Warp functions of one specialisation (see the module notes):

    - ``normal(n, d, v_rel, inv_m, kn, dn, dt) -> F_n`` [force], the normal force magnitude on i;
    - ``frictional(n, d, v_rel, w_rel, inv_m, inv_m_t, kn, dn, kt, dtd, fric, fricr, rdamp, r_eff,
      inv_i_sum, hist, dt) -> (force_i, friction_force, rolling_torque_i, hist_new)`` (rotational
      scenes), ``hist`` of :func:`history_type`.
    """
    F = types.F
    V = types.V
    H = history_type(types, epsd, cap)
    struct_h = H is not V
    zero = F(0.0)
    half = F(0.5)
    one = F(1.0)
    two = F(2.0)

    @wp.func
    def normal(n: V, d: F, v_rel: V, inv_m: F, kn: F, dn: F, dt: F):
        # semi-implicit dashpot: the normal velocity at the full step, with the dashpot's own
        # deceleration over the half step taken implicitly (no bias at rest)
        vn = wp.dot(v_rel, n) / (one + half * dt * inv_m * dn)
        fn = kn * d - dn * vn
        if wp.static(clamp):
            fn = wp.max(fn, zero)
        return fn

    @wp.func
    def frictional(
        n: V, d: F, v_rel: V, w_rel: V, inv_m: F, inv_m_t: F, kn: F, dn: F, kt: F, dtd: F, fric: F, fricr: F,
        rdamp: F, r_eff: F, inv_i_sum: F, hist: H, dt: F,
    ):
        xi = V(zero, zero, zero)
        if wp.static(struct_h):
            xi = hist.xi
        else:
            xi = hist
        fn = normal(n, d, v_rel, inv_m, kn, dn, dt)
        vt = v_rel - wp.dot(v_rel, n) * n
        # keep the spring in the current tangent plane, with its length
        h = xi - wp.dot(xi, n) * n
        l2_new = wp.dot(h, h)
        if l2_new > zero:
            h = h * wp.sqrt(wp.dot(xi, xi) / l2_new)
        h = h + vt * dt
        # semi-implicit dashpot with the contact point's tangential mobility inv_m_t
        vt_full = vt * (one / (one + half * dt * inv_m_t * dtd))
        ft = -kt * h - dtd * vt_full
        ft_len = wp.length(ft)
        ft_max = fric * fn
        if ft_len > ft_max:
            if ft_len > zero:
                ft = ft * (ft_max / ft_len)
            h = (ft + dtd * vt_full) * (-one / kt)
        torque = V(zero, zero, zero)
        h_out = H()
        if wp.static(epsd):
            # elastic-plastic spring-dashpot rolling resistance (Ai et al. 2011, model C)
            m_max = fricr * fn * r_eff
            kr = F(2.25) * kn * (fricr * r_eff) * (fricr * r_eff)
            mr = hist.mr - kr * w_rel * dt
            mr_len = wp.length(mr)
            cr = two * rdamp * wp.sqrt(kr / inv_i_sum)
            if mr_len > m_max:
                if mr_len > zero:
                    mr = mr * (m_max / mr_len)
                torque = mr  # full mobilisation: no damping (plastic rolling)
            else:
                torque = mr - cr * w_rel
            h_out.xi = h
            h_out.mr = mr
        else:
            if wp.static(rolling):
                wr = w_rel  # rolling and twisting (see the module notes)
                wr_len = wp.length(wr)
                if wr_len > zero:
                    m = fricr * fn * r_eff
                    m_cap = wr_len / (dt * inv_i_sum)
                    m = wp.min(m, m_cap)
                    torque = wr * (-m / wr_len)
            if wp.static(struct_h):
                h_out.xi = h
            else:
                h_out = h
        return fn * n + ft, ft, torque, h_out

    out = SimpleNamespace()
    out.H = H
    out.normal = normal
    out.frictional = frictional
    return out
