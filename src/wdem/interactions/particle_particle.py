r"""Particle-particle contact: the LS-DYNA ``*CONTROL_DISCRETE_ELEMENT`` model (paper 2.2).

Notation for a contact between sphere i and sphere j (all per contact):

- ``n = (x_i - x_j) / |x_i - x_j|``, the unit normal pointing from j to i.
- overlap (paper eq. 2) ``d = r_i + r_j - |x_i - x_j|`` [length], > 0 in contact.
- normal stiffness (eq. 3) [force/length]:
  ``K_n = NORMK (k_i r_i)(k_j r_j) / (k_i r_i + k_j r_j)`` for NORMK > 0, with the bulk
  modulus ``k = E / (3 (1 - 2 nu))``; ``K_n = |NORMK|`` for NORMK < 0.
- tangential stiffness ``K_t = SHEARK K_n``.
- effective mass ``m* = m_i m_j / (m_i + m_j)`` [mass]; a fixed sphere has infinite
  mass, so ``m*`` is the moving sphere's mass.
- damping (eq. 5) ``D_n = 2 NDAMP sqrt(m* K_n)``, ``D_t = 2 TDAMP sqrt(m* K_t)``
  [force time/length].
- relative velocity of the contact points
  ``v_rel = v_i - v_j - (r_i w_i + r_j w_j) x n`` [length/time],
  normal part ``v_n = v_rel . n`` (the overlap rate is ``-v_n``), tangential part
  ``v_t = v_rel - v_n n``.

Normal force on i (eqs. 3, 4): ``F_n = K_n d - D_n v_n`` along ``n``. The
integrator keeps velocities at half steps; the dashpot is evaluated semi-implicitly,
with the dashpot's own deceleration over the half step taken implicitly:
``v_n = v_n^{-1/2} / (1 + h D_n / (2 m*))`` (``h`` the time step). This keeps the
explicit scheme stable beyond ``dt = 1.3 / omega`` up to NDAMP = 0.9 (the plain
half-step dashpot drops to Belytschko's ``(2 / omega)(sqrt(1 + z^2) - z)``, 0.89 / omega
at z = 0.9) and adds no force at rest. (Predicting the full-step velocity from the
contact's spring force as well would be second order for an isolated contact, but it
subtracts ``NDAMP omega dt`` of the spring force from a resting contact: 12% too much
overlap at NDAMP = 0.7 and the default step.) With
``ContactModel.clamp_normal = True`` (default) ``F_n = max(F_n, 0)``: the dashpot
never pulls the spheres together, the contact ends when the force reaches zero
(slightly before the overlap does). With ``clamp_normal = False`` the linear
spring-dashpot acts for the whole overlap, and the restitution coefficient is the
textbook ``e = exp(-pi z / sqrt(1 - z^2))`` with ``z = NDAMP``.

Tangential force (eq. 6, Cundall-Strack spring with history): the spring ``xi``
[length] of each contact is first rotated into the current tangent plane
(projected and rescaled to its old length), then incremented by ``v_t dt``. The
trial force ``F_t = -K_t xi - D_t v_t`` is capped at ``FRIC F_n``, its dashpot again
semi-implicit, ``v_t / (1 + h D_t / (2 m_t))``, with the contact point's tangential
mobility ``1/m_t = 1/m_i + 1/m_j + r_i^2/I_i + r_j^2/I_j``; on slip the
force is rescaled to the cap and the spring reset consistently,
``xi = -(F_t + D_t v_t) / K_t``. The friction force acts at the contact point on the
perimeter: torque on i ``T_i = (-r_i n) x F_t``. FRIC = 0 compiles none of this
(3 DOF per sphere).

Rolling resistance (FRICR > 0): a torque on i opposing the relative spin
``w_r = w_i - w_j`` with magnitude ``FRICR F_n R*``, ``R* = r_i r_j / (r_i + r_j)``
[length], limited so that it cannot reverse ``w_r`` within one step:
``|M| <= |w_r| / (dt (1/I_i + 1/I_j))`` (constant-torque model, type A of Ai et al.
2011). ``w_r`` includes the twisting part along ``n`` (as EDEM's standard rolling
friction does): Coulomb friction cannot stop a sphere spinning about its contact
normal, and without this such a sphere on a floor spins for ever. The limiter is
shared among a sphere's candidate contacts (``1/I`` is scaled by their number).
The constant-torque model cannot hold a sphere exactly at rest (it lets resting
piles jitter or creep slowly, worst at large FRICR).

EPSD rolling resistance (``ContactModel(rolling="epsd")``, Ai et al. 2011 model C,
as LIGGGHTS' ``epsd2``): a rolling spring torque ``M_r`` kept per contact,
``M_r <- M_r - k_r w_r dt`` with ``k_r = 2.25 K_n (FRICR R*)^2`` [force length],
capped at ``|M_r| <= FRICR F_n R*``; below the cap a dashpot
``-C_r w_r``, ``C_r = 2 ROLLING_DAMPING sqrt(I* k_r)``, with the pair's rotational
inertia ``I* = 1 / (1/I_i + 1/I_j)`` (shared among the contacts as above). A
resting sphere then sits in an elastic well and piles come to rest.

Every term is odd under the exchange i <-> j, so each of the two directed copies of
a contact (one in each sphere's neighbour row) computes the exact opposite force:
momentum is conserved and the per-sphere gather needs no atomics.
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..particles import ParticleTypes, make_struct

__all__ = ["contact_params_struct", "make_contact_functions"]


@lru_cache(maxsize=None)
def contact_params_struct(F) -> type:
    """Runtime contact parameters (changing them needs no recompilation)."""
    name = f"ContactParams_{'f32' if F is wp.float32 else 'f64'}"
    return make_struct(name, {
        "normk": F,  # NORMK > 0 scale, or |NORMK| absolute stiffness [force/length]
        "sheark": F,  # SHEARK [-]
        "ndamp": F,  # NDAMP [-]
        "tdamp": F,  # TDAMP [-]
        "fric": F,  # FRIC [-]
        "fricr": F,  # FRICR [-]
        "rdamp": F,  # EPSD rolling damping ratio [-]
        "gamma": F,  # GAMMA, surface tension [force/length] (CAP = 1)
        "cos_ang": F,  # cos(CAPANG) [-]
        "vfac": F,  # 4/3 pi CAPVOL / 10 [-] (bridge volume per r^3, eq. 7)
        "crit": F,  # 1 + CAPANG / 2 [-] (rupture gap per V^(1/3), eq. 8)
    }, __name__)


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
    name = "ContactHistory_" + "_".join(fields) + ("_f32" if types.F is wp.float32 else "_f64")
    return make_struct(name, fields, __name__)


@lru_cache(maxsize=None)
def make_contact_functions(types: ParticleTypes, normk_absolute: bool, clamp: bool, rolling: bool,
                           epsd: bool = False, cap: bool = False):
    """Build the Warp functions of one contact-law specialisation.

    Returns an object with attributes:

    - ``stiffness(kr_i, kr_j, prm) -> K_n`` (pair; ``kr_j`` < 0 marks an infinite sphere)
    - ``normal_force(n, d, v_rel, m_eff, inv_m, kn, prm, dt) -> F_n``: normal force magnitude on i
      (``inv_m = 1 / m_eff``)
    - ``frictional(n, d, v_rel, w_rel, m_eff, inv_m, inv_m_t, kn, r_eff, inv_i_sum, h, prm, dt)
      -> (force_i, friction_force, rolling_torque_i, h_new)`` (rotational scenes only), ``h`` of
      :func:`history_type`.
    """
    F = types.F
    V = types.V
    H = history_type(types, epsd, cap)
    struct_h = H is not V
    Params = contact_params_struct(F)
    zero = F(0.0)
    half = F(0.5)
    one = F(1.0)
    two = F(2.0)

    @wp.func
    def stiffness(kr_i: F, kr_j: F, prm: Params):
        if wp.static(normk_absolute):
            return prm.normk
        else:
            return prm.normk * (kr_i * kr_j) / (kr_i + kr_j)

    @wp.func
    def stiffness_wall(kr_i: F, prm: Params):
        # the wall as a sphere of infinite radius: k r_j -> infinity
        if wp.static(normk_absolute):
            return prm.normk
        else:
            return prm.normk * kr_i

    @wp.func
    def normal_force_sq(n: V, d: F, v_rel: V, inv_m: F, kn: F, sq: F, prm: Params, dt: F):
        # semi-implicit dashpot: the normal velocity at the full step, with the dashpot's own
        # deceleration over the half step taken implicitly (no bias at rest); inv_m = 1 / m*,
        # sq = sqrt(m* K_n)
        dn = two * prm.ndamp * sq
        vn = wp.dot(v_rel, n) / (one + half * dt * inv_m * dn)
        fn = kn * d - dn * vn
        if wp.static(clamp):
            fn = wp.max(fn, zero)
        return fn

    @wp.func
    def normal_force(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, kn: F, prm: Params, dt: F):
        # m_eff = m*, inv_m = 1 / m* (both given: the callers have them, and a division is dear)
        return normal_force_sq(n, d, v_rel, inv_m, kn, wp.sqrt(m_eff * kn), prm, dt)

    @wp.func
    def frictional(
        n: V, d: F, v_rel: V, w_rel: V, m_eff: F, inv_m: F, inv_m_t: F, kn: F, r_eff: F, inv_i_sum: F, hist: H,
        prm: Params, dt: F,
    ):
        # m_eff = m*, inv_m = 1 / m*. Divisions and square roots are few on purpose (each is a
        # multi-instruction sequence on a GPU): one reciprocal serves a vector, sqrt(m* K_n)
        # serves both dashpots (D_t = 2 TDAMP sqrt(SHEARK) sqrt(m* K_n)).
        xi = V(zero, zero, zero)
        if wp.static(struct_h):
            xi = hist.xi
        else:
            xi = hist
        sq = wp.sqrt(m_eff * kn)
        fn = normal_force_sq(n, d, v_rel, inv_m, kn, sq, prm, dt)
        vt = v_rel - wp.dot(v_rel, n) * n
        # keep the spring in the current tangent plane, with its length
        h = xi - wp.dot(xi, n) * n
        l2_new = wp.dot(h, h)
        if l2_new > zero:
            h = h * wp.sqrt(wp.dot(xi, xi) / l2_new)
        h = h + vt * dt
        kt = prm.sheark * kn
        dt_damp = two * prm.tdamp * wp.sqrt(prm.sheark) * sq
        # semi-implicit dashpot with the contact point's tangential mobility inv_m_t
        vt_full = vt * (one / (one + half * dt * inv_m_t * dt_damp))
        ft = -kt * h - dt_damp * vt_full
        ft_len = wp.length(ft)
        ft_max = prm.fric * fn
        if ft_len > ft_max:
            if ft_len > zero:
                ft = ft * (ft_max / ft_len)
            h = (ft + dt_damp * vt_full) * (-one / kt)
        torque = V(zero, zero, zero)
        h_out = H()
        if wp.static(epsd):
            # elastic-plastic spring-dashpot rolling resistance (Ai et al. 2011, model C)
            m_max = prm.fricr * fn * r_eff
            kr = F(2.25) * kn * (prm.fricr * r_eff) * (prm.fricr * r_eff)
            mr = hist.mr - kr * w_rel * dt
            mr_len = wp.length(mr)
            cr = two * prm.rdamp * wp.sqrt(kr / inv_i_sum)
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
                    m = prm.fricr * fn * r_eff
                    m_cap = wr_len / (dt * inv_i_sum)
                    m = wp.min(m, m_cap)
                    torque = wr * (-m / wr_len)
            if wp.static(struct_h):
                h_out.xi = h
            else:
                h_out = h
        return fn * n + ft, ft, torque, h_out

    funcs = SimpleNamespace()
    funcs.Params = Params
    funcs.H = H
    funcs.stiffness = stiffness
    funcs.stiffness_wall = stiffness_wall
    funcs.normal_force = normal_force
    funcs.frictional = frictional
    return funcs
