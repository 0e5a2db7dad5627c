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
dashpot with the mobility ``inv_m_t``) is capped at ``FRIC |F_n|`` (the magnitude, as LIGGGHTS'
``xmu |Fn|``: an unclamped law's dashpot may pull, and a negative cap would turn the slip rescaling
into a force of ``FRIC |F_n|`` along whatever rounding leaves of ``v_t``); on slip the force is
rescaled to the cap and the spring reset consistently, ``xi = -(F_t + dtd v_t) / kt``. The
force acts at the contact point: the caller applies the torque ``(-r_i n) x F_t``.

**Rolling resistance** (FRICR > 0), applied to ``w_rel`` (rolling and twisting):

- constant torque (Ai et al. 2011, model A): ``|M| = FRICR |F_n| R*`` against ``w_rel``,
  limited so that it cannot reverse ``w_rel`` within one step,
  ``|M| <= |w_rel| / (dt inv_i_sum)``;
- EPSD (Ai et al. 2011, model C; LIGGGHTS' ``rolling_friction epsd`` with ``torsionTorque on``,
  not its ``epsd2``, which takes ``k_r = k_t R*^2`` with no dashpot and no twisting): a rolling
  spring torque kept per contact, ``M_r <- M_r - k_r w_rel dt`` with ``k_r = 2.25 kn (FRICR R*)^2``
  [force length], capped at ``FRICR |F_n| R*``; below the cap a dashpot ``-C_r w_rel``,
  ``C_r = 2 ROLLING_DAMPING sqrt(I* k_r)``, ``I* = 1 / inv_i_sum``.

**Contact onset and release resolved inside the step** (``scheme="resolved"``, the default of
every law; ``scheme="plain"`` is the scheme above, LS-DYNA's). The leapfrog force at ``x_n``
acts over ``[t_n - h/2, t_n + h/2]``. Write the law's force ``F = K d^p + C d^q u`` (linear:
``p = 1, q = 0``, ``K = kn``, ``C = dn``; Hertz: ``p = 3/2``, ``q = 1/4``; ``u = -v_n`` the
approach rate). The resolved scheme keeps the spring of the plain scheme, ``K max(d_n, 0)^p`` at
the step's overlap (a potential force: for undamped contacts the scheme is the symplectic plain
one, and energy is conserved as before), and gives the dashpot only the part of the interval in
contact, at the rate predicted at ``t_n``:

- a wall contact (plane, mesh wall, beam) is evaluated while ``d_n + |u| h/2 > 0`` (its gap
  closes within half a step; the wall kernels' touching tests include the sphere's approach
  speed), and so is a pair of an unclamped law. A pair of a clamped law (the default) is
  evaluated only while it overlaps, ``d_n > 0``, as in the plain scheme: testing the approach
  speed of every candidate pair would read the neighbour's velocity for the non-touching
  third of a packing's candidates, which cost 12% of a settled bed's step on the CPU. Its onset
  in the interval before the first overlapping step (``u h/2 < d_n <= 3 u h/2`` for a new
  contact, whose rate memory ``wn`` is still 0) is then applied late: the first step's dashpot
  covers the time since the touch, ``L = h/2 + d_n / u`` up to ``3h/2``, at the rate taken
  linear from ``u_{n-1/2}`` at the touch to the predicted ``u`` at ``t_n`` (the dashpot impulse
  is the same, one step later: an O(h^2) shift of the trajectory). A clamped release lost this
  way (``d_n <= 0``) has no force to lose: the spring is zero there and the dashpot pulls;
- onset: a contact whose overlap ``d_n <= u_{n-1/2} h/2`` began inside the interval, at
  ``s0 = -d_n / u_{n-1/2}`` (before contact the leapfrog position moved at that rate), so the
  dashpot acts for ``L = h/2 - s0`` with the overlap growing at the predicted rate ``u``:
  its mean over the interval is ``C u L / h`` (Hertz: ``C u^(q+1) L^(q+1) / ((q+1) h)``);
- release: with the overlap taken linear over the interval, ``d(s) = d_n + u s``, the dashpot
  acts while ``d(s) > 0``, for the fraction ``frac = (d_n + |u| h/2) / (|u| h)`` (Hertz: the
  integral of ``C d(s)^q u``); a contact in touch over the whole interval gets the midpoint
  value ``C d_n^q u``. With the clamp the sum is clamped at zero as in the plain scheme;
- the rate at ``t_n``: ``u = (u_{n-1/2} + beta/2 - (h/2) K d_n^p / m*) /
  (1 + (h/2) C d^q phi / m*)``, the contact's own spring and dashpot deceleration over the
  half step (``phi`` the fraction of the interval in contact) plus ``beta``, the change of the
  approach rate over a step that this contact's own force did not cause (other contacts,
  gravity, walls), averaged over the last steps: ``beta = (1 - lambda) S`` with
  ``S = u_{n-1/2} - w``, where the contact history keeps ``w = u_{n-1/2} - h F_n / m* - lambda S``
  (``wn`` [length/time]; 0 marks a new contact, for which ``beta = 0``) and ``lambda =``
  :data:`BETA_LAG` ``= 2/3``: ``S`` sums the other forces' changes of past steps with weights
  ``lambda^k``, so ``beta`` is their exponentially weighted mean. A resting contact (a constant
  change ``h F / m*``) gets it exactly, and its predicted rate is exactly zero (no dashpot bias at
  rest: settled contacts see the plain force); in an isolated impact ``beta = 0`` and the rate is
  the second-order midpoint rate. A change that alternates from step to step is passed at a fifth:
  taken from the last step alone (``lambda = 0``), the prediction kept a poured pile jittering at
  6 cm/s rms at 2.5x the default step, where the plain scheme settles; filtered it settles too
  (1.7 mm/s, ``tests/test_stability.py``), and piles at 3x are beyond both schemes. The dashpot's
  half-step lag, which stiffens a damped contact by ``1 + NDAMP omega h`` in the plain scheme, is
  gone, and damped impacts converge at second order. A single damped resting contact stays stable
  to ``h = 2 / omega`` at NDAMP 0.5-0.9, against 1.35-1.55 / omega in the plain scheme.

**The plain linear law's exact motion** (``scheme="resolved"``, linear law, ``clamp_normal=False``):
a damped, underdamped contact follows the exact motion of ``m* d'' = -(K d + C d')`` instead of
the midpoint rate. With ``sigma = C / (2 m*)``, ``w_d^2 = K / m* - sigma^2``, ``a = exp(-sigma h)
cos(w_d h)`` and ``b = exp(-2 sigma h)``, samples of that motion obey ``d_{n+1} = 2 a d_n - b d_{n-1}``,
which the leapfrog reproduces with ``F = K' d_n + C' u + (m* / h) beta (1 - K' / K)``,
``K' = m* (1 + b - 2a) / h^2``, ``C' = m* (1 - b) / h`` (``u = u_{n-1/2}``; the ``beta`` term, the other
forces as above, is the constant forcing's exact part, so a resting contact keeps ``F = K d``; the
coefficients are evaluated in forms that do not cancel at small steps, with short series at the
default step's arguments: a contact in touch costs no transcendental function, yet the plain law's
step on one CPU core runs at 0.73x of the midpoint rate's on a settled 8,000-sphere bed; the
clamped default is unchanged). When that motion's
overlap at the next step is not positive, the contact ends inside the step: the forced motion
through the last two overlaps, ``d(t) = d_eq + exp(-sigma t) (P cos w_d t + Q sin w_d t)``, gives the
time ``t_r`` of its end (in closed form for ``d_eq = beta / (h w^2) = 0``, refined by two Newton
steps otherwise) and the rate there ``u_r``, and the step's force is the kick that leaves the bodies
parting at ``u_r``. The rate memory then holds :data:`RELEASED`: the contact feels nothing while
the bodies part, whatever the overlap of the positions (O(h^2) off the true motion after the
kick), and starts anew if they approach again. In an isolated impact the interior and the
release are exact; what remains is the onset step's (the resolved scheme's). The plain law at
NDAMP 0.9 (e = 1.5e-3) then rebounds within 0.24% of e on average and 0.9% in the worst onset
phase at the default step, against -11.8% with the midpoint rate (``benchmarks/onset_refinements.py``,
``tests/test_onset.py``). The clamped law keeps the midpoint rate: its contacts end at the clamp
(the force, not the overlap, reaches zero), and as the default its cost is the settled bed's.

Tangential part of the resolved scheme: the Coulomb cap takes the normal force while in contact
(``F_n / frac``, ``frac`` the fraction of the interval with a normal force) and the friction force
is scaled by ``frac`` (its mean over the interval); at an onset the spring is the tangential
displacement since the touch (``v_t (L - h/2)`` at ``t_n``) and its force is taken at the mean of
the contact part (``v_t L / 2``); the tangential dashpot sees the rate at ``t_n`` predicted with
the spring's own deceleration, ``v_t' = (v_t - (h/2) kt xi / m_t) / (1 + (h/2) dtd / m_t)``
(on sliding, under the capped force). At rest (``v_t = 0``) this leaves the friction force equal
to its load and the spring longer by the factor ``1 / (1 - TDAMP omega_t h)`` (about 6% at TDAMP 0.3
and the default step): the friction forces of a resting packing are unchanged, its tangential
compliance is that much larger. Oblique impacts (Chung & Ooi 2011 Test 6, NDAMP 0.5, TDAMP 0.3)
are then within 1.7e-3 (tangential speed) and 4.3e-3 (spin) of the impact speed at the default
step, against 4e-3 and 1e-2 with the plain scheme.

The history struct holds what the scene needs: ``xi`` (rotational scenes), ``mr`` (EPSD),
``wet`` (capillary bridges, :mod:`wdem.interactions.capillary`) and ``wn`` (the resolved
scheme, central-force scenes included). Where it is ``xi`` and ``wn`` alone (the default law)
the contact rows on CUDA store it folded into one vector, ``xi + FOLD_STEPS dt wn n``
(:func:`storage_type`).

Every term is odd under the exchange i <-> j, so the two directed copies of a contact
compute exactly opposite forces (momentum is conserved and gathers need no atomics).
"""


from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import warp as wp

from ..particles import ParticleTypes, make_struct

__all__ = ["BETA_LAG", "FOLD_ON_CPU", "FOLD_STEPS", "RELEASED", "fold_host", "folds", "history_type",
           "make_fold_functions", "make_mechanics", "storage_type", "unfold_host"]


@lru_cache(maxsize=None)
def history_type(types: ParticleTypes, epsd: bool, cap: bool = False, resolved: bool = False):
    """Per-contact history: the tangential spring (vec3 [length]) alone, or a struct of what
    the scene needs: ``xi`` (the spring, rotational scenes), ``mr`` (the EPSD rolling spring
    torque [force length]), ``wet`` (1 while a liquid bridge lives, CAP = 1) and ``wn`` (the
    resolved scheme's rate memory [length/time], see the module notes)."""
    if not epsd and not cap and not resolved:
        return types.V
    fields = {}
    if types.rotational:
        fields["xi"] = types.V
    if epsd:
        fields["mr"] = types.V
    if cap:
        fields["wet"] = wp.int32
    if resolved:
        fields["wn"] = types.F
    # the name carries the particle types' tag: Warp identifies kernels by source and struct names,
    # so structs of different specialisations must not share a name
    name = "ContactHistory_" + "_".join(fields) + "_" + (types.tag or ("f32" if types.F is wp.float32 else "f64"))
    return make_struct(name, fields, __name__)


FOLD_STEPS = 10  # the rate memory's lever in the folded record, in steps (see storage_type)
BETA_LAG = 2.0 / 3.0  # the resolved scheme's filter of the other forces' change of a contact's rate (notes)
RELEASED = 1e15  # the rate memory of a contact the plain linear law's exact release ended [length/time]
FOLD_ON_CPU = False  # fold on the CPU too (the GPU's record; the tests run it on the CPU this way)


def folds(types: ParticleTypes, epsd: bool, cap: bool = False, resolved: bool = False, cuda: bool = True) -> bool:
    """Whether a simulation's rows store the history folded into one vector (:func:`storage_type`):
    on CUDA (or with :data:`FOLD_ON_CPU`) where the history is the spring and the rate memory alone."""
    return bool(types.rotational and resolved and not epsd and not cap and (cuda or FOLD_ON_CPU))


@lru_cache(maxsize=None)
def storage_type(types: ParticleTypes, epsd: bool, cap: bool = False, resolved: bool = False, folded: bool = False):
    """The per-contact history as the contact rows store it: :func:`history_type`, or with
    ``folded`` (:func:`folds`: on CUDA, where the history is the spring ``xi`` and the rate memory
    ``wn`` alone: rotational scenes of the resolved scheme, no EPSD rolling, no bridges; the
    default) one vector (12 B instead of 16 B),

        ``v = xi + S wn n``,  ``S = FOLD_STEPS dt`` [time],

    with ``n`` the contact normal of the step that wrote it. The spring is tangent to that normal,
    so the next step reads ``wn = (v . n') / S`` and ``xi = v - (v . n') n'``, where ``n'`` is the
    same normal recomputed: for a plane its normal; for a pair the centres' offset one step back,
    ``(x_i - dt v_i) - (x_j - dt v_j)`` (the leapfrog positions ``x_n = x_{n-1} + dt v_{n-1/2}``),
    exact up to float rounding of the positions, about ``ulp(x) / (r_i + r_j)`` of a radian (a
    state written from outside between steps, such as positions moved by the user, is read with
    its own offset for that step). The read is exact where ``n' = n``: a resting contact, a plane.
    ``S`` balances what that rounding does to the two parts: ``wn`` errs by ``|xi| delta / S`` (1e-5 radians of rounding give 4e-5 of
    a resting contact's ``wn`` at the default step), the spring by ``S |wn| delta`` (in an impact
    6e-5 of the spring). On the GPU the contact record is the step's memory traffic: the 4 B of a
    separate ``wn`` cost 22% of the settled bed's rate on an H100 (``benchmarks/RESULTS.md``). On the
    CPU, whose step is bound by arithmetic rather than memory, the read's normalisation cost 8% of
    an 8,000-sphere bed's rate, so the CPU keeps the struct (:data:`FOLD_ON_CPU`)."""
    if folded:
        return types.V
    return history_type(types, epsd, cap, resolved)


def fold_host(xi: np.ndarray, wn: np.ndarray, normal: np.ndarray, dt: float) -> np.ndarray:
    """Host copy of the stored vector ``xi + FOLD_STEPS dt wn n`` (:func:`storage_type`) of
    springs ``xi`` (..., 3), rate memories ``wn`` (...) and contact normals ``n`` (..., 3)."""
    return xi + (FOLD_STEPS * dt * wn)[..., None] * normal


def unfold_host(v: np.ndarray, normal: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(``xi``, ``wn``) of stored vectors ``v`` (..., 3) read with the normals ``n`` (..., 3), as
    the step reads them (:func:`storage_type`)."""
    w = (v * normal).sum(axis=-1)
    return v - w[..., None] * normal, w / (FOLD_STEPS * dt)


@lru_cache(maxsize=None)
def make_fold_functions(types: ParticleTypes):
    """``fold(h, n, dt) -> v`` and ``unfold(v, n_prev, dt) -> h`` between the law's history struct
    ``h`` (``xi``, ``wn``) and its stored vector (:func:`storage_type`); ``unfold_pair(v, dx, dv, dt)``
    reads a pair's record with the normal of its offset one step back, ``dx - dt dv``."""
    F, V = types.F, types.V
    H = history_type(types, False, False, True)
    steps = F(FOLD_STEPS)

    @wp.func
    def fold(h: H, n: V, dt: F):
        return h.xi + (steps * dt * h.wn) * n

    @wp.func
    def unfold(v: V, n_prev: V, dt: F):
        w = wp.dot(v, n_prev)
        h = H()
        h.xi = v - w * n_prev
        h.wn = w / (steps * dt)
        return h

    @wp.func
    def unfold_pair(v: V, dx: V, dv: V, dt: F):
        # a pair's record (dx = x_i - x_j, dv = v_i - v_j): read with the offset one step back
        back = dx - dt * dv
        lb = wp.length(back)
        n_back = V(F(0.0), F(0.0), F(0.0))
        if lb > F(0.0):
            n_back = back * (F(1.0) / lb)
        return unfold(v, n_back, dt)

    out = SimpleNamespace()
    out.fold = fold
    out.unfold = unfold
    out.unfold_pair = unfold_pair
    out.H = H
    return out


@lru_cache(maxsize=None)
def make_mechanics(types: ParticleTypes, clamp: bool, rolling: bool, epsd: bool = False, cap: bool = False,
                   resolved: bool = False, p_exp: float = 1.0, q_exp: float = 0.0):
    """Warp functions of one specialisation (see the module notes):

    - ``normal(n, d, v_rel, inv_m, kn, dn, dt) -> F_n`` [force], the normal force magnitude on i
      (the plain scheme);
    - ``normal_resolved(n, d, v_rel, inv_m, kh, ch, wn, dt) -> (F_n, wn_new)``: the resolved
      scheme's force, ``F = kh d^p + ch d^q u`` integrated over the step (``p_exp``, ``q_exp``);
    - ``central(n, d, v_rel, inv_m, kn, dn, kh, ch, hist, dt) -> (F_n, hist_new)``: a
      central-force contact of either scheme with its history;
    - ``frictional(n, d, v_rel, w_rel, inv_m, inv_m_t, kn, dn, kh, ch, kt, dtd, fric, fricr, rdamp,
      r_eff, inv_i_sum, hist, dt) -> (force_i, friction_force, rolling_torque_i, hist_new)``
      (rotational scenes), ``hist`` of :func:`history_type`.

    ``kn``, ``dn`` are the secant coefficients at ``max(d, 0)``; ``kh``, ``ch`` the coefficients of
    ``d^p`` and ``d^q u``.
    """
    F = types.F
    V = types.V
    H = history_type(types, epsd, cap, resolved)
    struct_h = H is not V
    has_xi = struct_h and types.rotational
    zero = F(0.0)
    half = F(0.5)
    one = F(1.0)
    two = F(2.0)
    pe = F(p_exp)
    qe = F(q_exp)
    q1 = F(q_exp + 1.0)
    linear = p_exp == 1.0 and q_exp == 0.0
    # the plain (unclamped) linear law follows the exact motion of its spring-dashpot (module notes)
    exact = resolved and linear and not clamp
    released = F(RELEASED)
    released_half = F(0.5 * RELEASED)
    lag = F(BETA_LAG)
    lag_keep = F(1.0 - BETA_LAG)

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
    def power(x: F, e: F):
        # x^e for x >= 0 (0 at 0)
        r = zero
        if x > zero:
            r = wp.pow(x, e)
        return r

    @wp.func
    def exact_linear(d: F, un: F, beta: F, inv_m: F, kh: F, sig: F, w2: F, wd2: F, dt: F):
        # -> (F_n, wn_new, frac, ok): the plain linear law's contact that touched in the last step
        # (module notes, "the plain linear law"); ok = False: leave it to the general branches.
        # a = exp(-sig h) cos(wd h), b = exp(-2 sig h): 1 + b - 2a = (1 - e)^2 + 2 e (1 - cos(wd h))
        # and 1 - b = (1 - e)(1 + e) with e = exp(-sig h), in forms that do not cancel at small
        # steps (float32 at 0.01 of the default step would lose 1% of K'); below 0.25 their
        # arguments take series (to 1e-9 relative), so a contact in touch costs one exp
        y = sig * dt
        xx = wd2 * dt * dt  # (wd h)^2
        eh = one
        one_m_eh = zero  # 1 - exp(-sig h)
        if y < F(0.25):
            one_m_eh = y * (one - y * (half - y * (F(1.0 / 6.0) - y * (F(1.0 / 24.0) - y * (F(1.0 / 120.0) - y * (
                F(1.0 / 720.0) - y * F(1.0 / 5040.0)))))))
            eh = one - one_m_eh
        else:
            eh = wp.exp(-y)
            one_m_eh = one - eh
        one_m_cw = zero  # 1 - cos(wd h)
        if xx < F(0.25):
            one_m_cw = xx * (half - xx * (F(1.0 / 24.0) - xx * (F(1.0 / 720.0) - xx * (F(1.0 / 40320.0) - xx * F(
                1.0 / 3628800.0)))))
        else:
            sh = wp.sin(half * wp.sqrt(xx))
            one_m_cw = two * sh * sh
        mh = one / (dt * inv_m)  # m* / h [force time/length]
        k1 = (one_m_eh * one_m_eh + two * eh * one_m_cw) * mh / dt  # K' [force/length]
        c1 = one_m_eh * (one + eh) * mh  # C' [force time/length]
        f_in = k1 * d + c1 * un + beta * (one - k1 / kh) * mh
        if d > zero and d + dt * (un + beta - dt * f_in * inv_m) > zero:
            return f_in, un - dt * f_in * inv_m, one, True  # in touch at the next step too
        wd = wp.sqrt(wd2)
        sw = wp.sin(wd * dt)
        # the contact ends before the next step: the forced motion through the last two overlaps,
        # d(t) = d_eq + exp(-sig t) (P cos wd t + Q sin wd t), t from this step
        d_eq = beta / (dt * w2)
        pp = d - d_eq
        qq = (pp * (one_m_eh - one_m_cw) + dt * un * eh) / sw  # (P cos(wd h) - d(-h) exp(-sig h)) / sin(wd h)
        th = wp.atan2(pp, -qq)  # wd t_r: the first root of the free motion (exact for d_eq = 0)
        for _it in range(2):  # Newton on the forced motion's root (no change for d_eq = 0)
            ct = wp.cos(th)
            st = wp.sin(th)
            et = wp.exp(-sig * th / wd)
            slope = et * ((wd * qq - sig * pp) * ct - (sig * qq + wd * pp) * st)
            if slope != zero:
                th = th - wd * (d_eq + et * (pp * ct + qq * st)) / slope
        t_r = th / wd
        ok = t_r > -dt and t_r <= dt
        ct = wp.cos(th)
        st = wp.sin(th)
        u_r = wp.exp(-sig * t_r) * ((wd * qq - sig * pp) * ct - (sig * qq + wd * pp) * st)
        # the kick that leaves the bodies parting at the rate of the end of contact
        f_r = (un + beta - u_r) / (dt * inv_m)
        return f_r, released, wp.clamp(half + t_r / dt, zero, one), ok

    @wp.func
    def normal_resolved(n: V, d: F, v_rel: V, inv_m: F, kh: F, ch: F, wn: F, dt: F, late: int):
        # -> (F_n [force], wn_new [length/time], frac [-] the contact's time in this step's force over
        #     the step (1: in touch over the whole interval), L [time] the time in contact after an
        #     onset, -1 otherwise). late != 0: a pair, evaluated only while it overlaps (see the notes)
        hh = half * dt
        un = -wp.dot(v_rel, n)  # approach rate at the half step n - 1/2 [length/time]
        au = wp.abs(un)
        if wp.static(exact):
            if wn > released_half:
                # released by the exact release below: nothing while the bodies part; a new contact
                # if they approach again
                if un <= zero:
                    return zero, released, zero, -one
                wn = zero
            sig = half * ch * inv_m  # the dashpot's decay rate [1/time]
            w2 = kh * inv_m
            wd2 = w2 - sig * sig
            if ch > zero and wd2 > zero and wn != zero and (d > zero or un < zero):
                sx = un - wn
                f_x, w_x, frac_x, ok = exact_linear(d, un, lag_keep * sx, inv_m, kh, sig, w2, wd2, dt)
                if ok:
                    if w_x < released_half:
                        w_x = w_x - lag * sx
                    return f_x, w_x, frac_x, -one
        if wn != zero and d > au * dt and wp.static(not exact):
            # the common case, a contact deep enough to stay in touch over the whole interval: the
            # branches below reduce to the midpoint value (bit for bit), taken here directly
            sp = zero
            cd = ch
            if wp.static(linear):
                sp = kh * d
            else:
                sp = kh * wp.pow(d, pe)
                cd = ch * wp.pow(d, qe)
            sw = un - wn  # the other forces' change of the rate, filtered (see the notes)
            uf = (un + half * (lag_keep * sw) - hh * inv_m * sp) / (one + hh * inv_m * cd)
            if d - wp.abs(uf) * hh >= zero:
                ff = sp + cd * uf
                if wp.static(clamp):
                    ff = wp.max(ff, zero)
                return ff, un - dt * ff * inv_m - lag * sw, one, -one
        if d + au * hh <= zero:
            return zero, zero, zero, -one
        beta = zero
        sw = zero
        if wn != zero:
            sw = un - wn
            beta = lag_keep * sw  # what the other forces did to the rate over the last steps
        dp = wp.max(d, zero)
        spring = zero  # the spring at the step's overlap: a potential force, as in the plain scheme
        cq = ch
        if wp.static(linear):
            spring = kh * dp
        else:
            spring = kh * power(dp, pe)
            cq = ch * power(wp.max(dp, half * (d + au * hh)), qe)
        phi = one
        if d < au * hh:
            phi = wp.clamp(half + d / (au * dt), zero, one)
        ue = (un + half * beta - hh * inv_m * spring) / (one + hh * inv_m * cq * phi)
        el = -one
        frac = zero
        damp = zero  # the dashpot's mean over the interval
        onset = un > zero and d <= un * hh
        if wp.static(clamp):
            if late != 0:
                # a clamped pair is evaluated once it overlaps: a new contact (wn = 0) that touched in
                # the last interval (d <= 3/2 un h) gets that interval's part of the dashpot now
                if wn == zero and un > zero and d <= F(1.5) * un * dt:
                    onset = True
        if onset:
            # onset at s0 = -d / un (the leapfrog position moved at the rate un before contact): the
            # dashpot acts for L = h/2 - s0, the overlap growing at ue
            el = hh + d / un
            uo = wp.max(ue, zero)
            if el > dt:
                # a late onset: the last interval's part (L - h) at its midpoint's rate, linear from
                # un at the touch to ue at t_n
                u_m = ue + (un - ue) * el / (two * el - dt)
                uo = wp.max((u_m * (el - dt) + ue * dt) / el, zero)
            frac = el / dt
            if wp.static(linear):
                damp = ch * uo * frac
            else:
                damp = ch * power(uo, q1) * power(el, q1) / (q1 * dt)
        else:
            aue = wp.abs(ue)
            if d - aue * hh >= zero:
                frac = one  # in touch over the whole interval: the midpoint value
                if wp.static(linear):
                    damp = ch * ue
                else:
                    damp = ch * power(dp, qe) * ue
            else:
                x_max = d + aue * hh  # release inside the interval: in touch while the overlap is > 0
                if x_max > zero:
                    frac = x_max / (aue * dt)
                    if wp.static(linear):
                        damp = ch * ue * frac
                    else:
                        sgn = one
                        if ue < zero:
                            sgn = -one
                        damp = ch * sgn * power(x_max, q1) / (q1 * dt)
        fn = spring + damp
        if wp.static(clamp):
            fn = wp.max(fn, zero)
        return fn, un - dt * fn * inv_m - lag * sw, frac, el

    @wp.func
    def central(n: V, d: F, v_rel: V, inv_m: F, kn: F, dn: F, kh: F, ch: F, hist: H, dt: F, late: int):
        hq = H()
        fn = zero
        if wp.static(resolved):
            fn, w_new, frac, el = normal_resolved(n, d, v_rel, inv_m, kh, ch, hist.wn, dt, late)
            hq.wn = w_new
        else:
            fn = normal(n, d, v_rel, inv_m, kn, dn, dt)
        return fn, hq

    @wp.func
    def frictional(
        n: V, d: F, v_rel: V, w_rel: V, inv_m: F, inv_m_t: F, kn: F, dn: F, kh: F, ch: F, kt: F, dtd: F,
        fric: F, fricr: F, rdamp: F, r_eff: F, inv_i_sum: F, hist: H, dt: F, late: int,
    ):
        xi = V(zero, zero, zero)
        if wp.static(has_xi):
            xi = hist.xi
        elif wp.static(not struct_h):
            xi = hist
        mr0 = V(zero, zero, zero)  # the EPSD rolling spring torque
        if wp.static(epsd):
            mr0 = hist.mr
        fn = zero
        w_new = zero
        frac = one  # the fraction of the interval in contact
        fn_c = zero  # the normal force while in contact (the Coulomb cap's)
        el = -one  # onset inside the interval: the time in contact L [time]
        if wp.static(resolved):
            fn, w_new, frac, el = normal_resolved(n, d, v_rel, inv_m, kh, ch, hist.wn, dt, late)
            if wp.static(exact):
                if hist.wn > released_half:
                    # a contact the exact release ended starts anew: no spring (the folded record
                    # keeps none worth reading beside the mark)
                    xi = V(zero, zero, zero)
                    mr0 = V(zero, zero, zero)
            fn_c = fn
            if frac > zero and frac != one:
                fn_c = fn / frac
            if frac <= zero:
                # no force (closing, or released by the clamp): no spring either
                h0 = H()
                h0.wn = w_new
                return fn * n, V(zero, zero, zero), V(zero, zero, zero), h0
        else:
            fn = normal(n, d, v_rel, inv_m, kn, dn, dt)
            fn_c = fn
        vt = v_rel - wp.dot(v_rel, n) * n
        # keep the spring in the current tangent plane, with its length
        h = xi - wp.dot(xi, n) * n
        l2_new = wp.dot(h, h)
        if l2_new > zero:
            h = h * wp.sqrt(wp.dot(xi, xi) / l2_new)
        # the spring at t_n; with an onset at s0 = h/2 - L inside the interval it is the displacement
        # since s0 (negative when s0 > 0), and the force takes its mean over the contact, h/2 - L/2 later
        lag = zero
        hs = h  # the spring at the time the force is taken
        if wp.static(resolved):
            if el >= zero:
                h = h + vt * (el - half * dt)
                lag = half * dt - half * el
                hs = h + lag * vt
            else:
                h = h + vt * dt
                hs = h
        else:
            h = h + vt * dt
            hs = h
        # semi-implicit dashpot with the contact point's tangential mobility inv_m_t
        vt_full = vt
        a_t = half * dt * inv_m_t
        ft = V(zero, zero, zero)
        if wp.static(resolved):
            # the rate at the full step with the spring's own deceleration over the half step,
            # v' = (v_t - a kt xi) / (1 + a dtd) with a = h/2 frac / m_t, and F_t = -kt xi - dtd v':
            # F_t = -kt (1 - a c) xi - c v_t with c = dtd / (1 + a dtd) (the vector work of the plain
            # scheme; v' itself is needed only on sliding, where it is taken under the capped force)
            a_t = a_t * frac
            c_t = dtd / (one + a_t * dtd)
            ft = -(kt * (one - a_t * c_t)) * hs - c_t * vt
        else:
            vt_full = vt * (one / (one + a_t * dtd))
            ft = -kt * hs - dtd * vt_full
        ft_len = wp.length(ft)
        ft_max = fric * wp.abs(fn_c)  # (|F_n|: an unclamped law's pulling dashpot, as LIGGGHTS' xmu |Fn|)
        if ft_len > ft_max:
            if ft_len > zero:
                ft = ft * (ft_max / ft_len)
            if wp.static(resolved):
                # sliding: the rate at the full step under the capped force
                vt_full = vt + a_t * ft
            if kt > zero:
                h = (ft + dtd * vt_full) * (-one / kt)
                if wp.static(resolved):
                    if el >= zero:
                        h = h - lag * vt
            else:
                h = V(zero, zero, zero)  # (Hertz-Mindlin at zero overlap: no tangential stiffness yet)
        if wp.static(resolved):
            # the contact acted for the fraction frac of the interval: its mean force
            if frac != one:
                ft = ft * frac
        torque = V(zero, zero, zero)
        h_out = H()
        if wp.static(epsd):
            # elastic-plastic spring-dashpot rolling resistance (Ai et al. 2011, model C)
            m_max = fricr * wp.abs(fn) * r_eff
            kr = F(2.25) * kn * (fricr * r_eff) * (fricr * r_eff)
            mr = mr0 - kr * w_rel * dt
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
                    m = fricr * wp.abs(fn) * r_eff
                    m_cap = wr_len / (dt * inv_i_sum)
                    m = wp.min(m, m_cap)
                    torque = wr * (-m / wr_len)
            if wp.static(has_xi):
                h_out.xi = h
            elif wp.static(not struct_h):
                h_out = h
        if wp.static(resolved):
            h_out.wn = w_new
        return fn * n + ft, ft, torque, h_out

    out = SimpleNamespace()
    out.H = H
    out.normal = normal
    out.normal_resolved = normal_resolved
    out.central = central
    out.frictional = frictional
    out.resolved = resolved
    return out
