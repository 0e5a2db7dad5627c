r"""The LS-DYNA linear contact law, ``*CONTROL_DISCRETE_ELEMENT`` (paper section 2.2).

The description :class:`ContactModel` and its Warp functions (the protocol of
:mod:`wdem.interactions.law`). The spring-dashpot, Coulomb and rolling mechanics it shares
with other laws are in :mod:`wdem.interactions.mechanics`.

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

Contact onset and release inside the step (``ContactModel.scheme``, default ``"resolved"``):
the force above, evaluated at the step's overlap (``scheme="plain"``, LS-DYNA's), acts for whole
steps, so a contact that starts or ends inside a step gets its spring and above all its dashpot
for too long or too short, and the dashpot sees the rate half a step late (a stiffening by
``NDAMP omega dt``): damped impacts converge at first order (at the default step NDAMP 0.7 is
8% high in restitution on average over touch-down phases, 21% in the worst, the contact 8%
short). The resolved scheme keeps the spring ``K_n d`` of the step's overlap (undamped contacts
are the plain, symplectic scheme), gives the dashpot only the part of the step in contact, at
the rate predicted at the full step from a per-contact memory of the last step, and scales the
friction by the fraction in contact
(:mod:`wdem.interactions.mechanics`); settled contacts see the plain values, restitution and
duration are then within 1% at the default step for NDAMP up to 0.9 (clamped) and 0.7 (plain).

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

EPSD rolling resistance (``ContactModel(rolling="epsd")``, Ai et al. 2011 model C; in
LIGGGHTS terms ``rolling_friction epsd`` with ``torsionTorque on``, not ``epsd2``, whose
rolling stiffness is ``k_t R*^2`` with no dashpot and no twisting part): a rolling spring
torque ``M_r`` kept per contact,
``M_r <- M_r - k_r w_r dt`` with ``k_r = 2.25 K_n (FRICR R*)^2`` [force length],
capped at ``|M_r| <= FRICR F_n R*``; below the cap a dashpot
``-C_r w_r``, ``C_r = 2 ROLLING_DAMPING sqrt(I* k_r)``, with the pair's rotational
inertia ``I* = 1 / (1/I_i + 1/I_j)`` (shared among the contacts as above). A
resting sphere then sits in an elastic well and piles come to rest.

Every term is odd under the exchange i <-> j, so each of the two directed copies of
a contact (one in each sphere's neighbour row) computes the exact opposite force:
momentum is conserved and the per-sphere gather needs no atomics.

Walls (planes, mesh walls, beams) are spheres of infinite radius and mass: ``K_n = NORMK k_i r_i``
(``|NORMK|`` absolute), ``m* = m_i``, ``R* = r_i``; a mesh wall's
:class:`wdem.SurfaceCoupling` scales the stiffness by SFP and gives DAMP (both dashpots),
FRICS and FRICD (rolling), or a whole law of its own (``contact=``).

Critical time step: :func:`wdem.timestep.critical_time_step`.
"""


import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import warp as wp

from ..particles import ParticleTypes, make_struct
from .law import ContactLaw, LawFunctions, LawKey, num
from .mechanics import make_mechanics

__all__ = ["ContactModel"]


@dataclass(frozen=True)
class ContactModel(ContactLaw):
    """Particle-particle contact, after ``*CONTROL_DISCRETE_ELEMENT`` (paper section 2.2).

    A frozen description: use :func:`dataclasses.replace` for a variant.

    Args:
        ndamp: NDAMP, normal damping as a ratio of critical damping [-], in [0, 1] (eq. 5).
        tdamp: TDAMP, tangential damping as a ratio of critical damping [-], in [0, 1].
        fric: FRIC (newer manuals: FRICS), Coulomb friction coefficient [-], >= 0.
            ``fric = 0`` makes a central force system: spheres have 3 translational
            degrees of freedom only and no rotational state is stored.
        fricr: FRICR, rolling-resistance coefficient [-], >= 0 (needs ``fric > 0``).
        normk: NORMK. > 0: scale factor of the stiffness from the bulk moduli (eq. 3);
            < 0: ``|normk|`` is the normal stiffness itself [force/length]. Default 0.01.
        sheark: SHEARK, tangential stiffness as a fraction of the normal one [-], > 0.
        cap: CAP, 1 switches capillary bridges on (wet particles).
        mxnsc: MXNSC, kept for deck compatibility (LS-DYNA's maximum number of
            contacts per sphere); wdem's neighbour lists grow as needed.
        gamma: GAMMA, liquid surface tension [force/length] (CAP = 1).
        capvol: CAPVOL, liquid-bridge volume factor [-] (eq. 7).
        capang: CAPANG, contact angle [radians] (eqs. 8, 9).
        rolling: rolling-resistance model: ``"constant"`` (a constant torque FRICR F_n R*
            opposing the relative spin, limited so as not to reverse it) or ``"epsd"``
            (elastic-plastic spring-dashpot, which holds resting piles still).
        rolling_damping: EPSD rolling damping ratio [-], in [0, 1].
        clamp_normal: if True (default) the total normal force spring + dashpot is
            clamped at zero: the dashpot never pulls spheres together. If False the
            linear spring-dashpot acts for as long as the spheres overlap.
        scheme: ``"resolved"`` (default): contact onset and release resolved inside the step
            and the dashpot's rate predicted at the full step, so that damped impacts converge
            at second order (:mod:`wdem.interactions.mechanics`); ``"plain"``: LS-DYNA's
            scheme (the force of the overlap at the step, first order for damped impacts), for
            results identical to earlier wdem versions. Settled contacts are the same in both.
        frics: alias of ``fric`` (newer manuals' name).

    Unknown keywords raise ``TypeError``.
    """

    ndamp: float = 0.0
    tdamp: float = 0.0
    fric: float = 0.0
    fricr: float = 0.0
    normk: float = 0.01
    sheark: float = 2.0 / 7.0
    cap: int = 0
    mxnsc: int = 0
    gamma: float = 0.0
    capvol: float = 0.0
    capang: float = 0.0
    clamp_normal: bool = True
    rolling: str = "constant"
    rolling_damping: float = 0.3
    scheme: str = "resolved"
    frics: float | None = field(default=None, repr=False)

    family = "linear"

    def __post_init__(self) -> None:
        c = "ContactModel"
        if self.frics is not None:
            frics = num(c, "frics", self.frics)
            if num(c, "fric", self.fric) not in (0.0, frics):
                raise ValueError(f"{c}: give fric or its alias frics, not both ({self.fric!r} vs {self.frics!r})")
            self._set("fric", frics)
            self._set("frics", None)
        for name in ("ndamp", "tdamp", "normk", "sheark"):
            self._set(name, num(c, name, getattr(self, name)))
        self._validate_shared()
        for name in ("ndamp", "tdamp"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{c}.{name} is a ratio of critical damping and must lie in [0, 1], got {v!r}")
        if self.normk == 0.0:
            raise ValueError(f"{c}.normk must be > 0 (scale factor) or < 0 (absolute stiffness), not 0")
        if self.sheark <= 0.0:
            raise ValueError(f"{c}.sheark must be > 0, got {self.sheark!r}")
        if self.fric == 0.0 and (self.fricr > 0.0 or self.tdamp > 0.0):
            import warnings

            warnings.warn(
                "ContactModel: fric=0 makes a central force system (3 DOF per sphere); "
                "tdamp and fricr have no effect without friction",
                stacklevel=3,
            )

    # ---------------------------------------------------------------- protocol (host)
    def compile_options(self) -> tuple:
        return (("normk_absolute", self.normk < 0), ("scheme", self.scheme))

    @staticmethod
    @lru_cache(maxsize=None)
    def params_struct(F) -> type:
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

    def params(self, F):
        prm = self.params_struct(F)()
        prm.normk = F(abs(self.normk))
        prm.sheark = F(self.sheark)
        prm.ndamp = F(self.ndamp)
        prm.tdamp = F(self.tdamp)
        self.shared_params(prm, F)
        return prm

    def wall_params(self, coupling, F):
        """Against a mesh wall or beam: ``SFP |NORMK|``, DAMP on both dashpots, FRICS, FRICD
        (rolling), SHEARK and the capillary constants of this law; or the coupling's own law
        (``SurfaceCoupling(contact=...)``) with its stiffness scaled by SFP."""
        own = getattr(coupling, "contact", None)
        if own is not None:
            prm = own.params(F)
            prm.normk = F(coupling.sfp * abs(own.normk))
            return prm
        prm = self.params(F)
        prm.normk = F(coupling.sfp * abs(self.normk))
        prm.ndamp = F(coupling.damp)
        prm.tdamp = F(coupling.damp)
        self.coupling_friction(prm, coupling, F)
        return prm

    @staticmethod
    def sphere_fields(F) -> dict:
        return {"kr": F}  # kappa r, the sphere's stiffness scale of eq. 3 [force/length]

    @staticmethod
    def sphere_values(radius: np.ndarray, materials, material: np.ndarray) -> dict:
        kappa = np.array([m.bulk_modulus for m in materials], dtype=np.float64)
        return {"kr": kappa[material] * radius} if len(materials) else {"kr": np.zeros_like(radius)}

    @staticmethod
    @lru_cache(maxsize=None)
    def material_struct(F) -> type:
        return make_struct(f"LinearMaterial_{'f32' if F is wp.float32 else 'f64'}", {"kappa": F}, __name__)

    @classmethod
    def material_row(cls, material, F):
        row = cls.material_struct(F)()
        row.kappa = F(material.bulk_modulus)
        return row

    def critical_time_step(self, spheres: dict, materials, wall_scale: float = 1.0) -> float:
        from ..timestep import critical_time_step

        return critical_time_step(spheres, self, wall_scale)

    def normal_restitution(self) -> float | None:
        """The normal restitution coefficient of this law's NDAMP: :meth:`restitution` with
        its ``clamp_normal``."""
        return ContactModel.restitution(self.ndamp, self.clamp_normal)

    def _wall_stiffness(self, radius, material, materials) -> np.ndarray:
        """Normal stiffness against a plane [force/length]: ``NORMK kappa r``, or ``|NORMK|``."""
        radius = np.asarray(radius, dtype=np.float64)
        if self.normk < 0.0:
            return np.full_like(radius, abs(self.normk))
        kappa = np.array([m.bulk_modulus for m in materials], dtype=np.float64)[np.asarray(material)]
        return self.normk * kappa * radius

    def wall_overlap(self, force, radius, material, materials):
        """Static overlap ``F / K_n`` [length] against a plane (see :meth:`ContactLaw.wall_overlap`)."""
        return np.asarray(force, dtype=np.float64) / self._wall_stiffness(radius, material, materials)

    def elastic_energy(self, overlap, radius, material, materials):
        """``1/2 K_n d^2`` [energy] against a plane."""
        d = np.asarray(overlap, dtype=np.float64)
        return 0.5 * self._wall_stiffness(radius, material, materials) * d * d

    def stiffness_hint(self, factor: float) -> str:
        """The NORMK that shrinks the static overlaps by ``factor`` (the overlap is ``F / K_n``)."""
        what = "|NORMK| (the stiffness itself)" if self.normk < 0.0 else "NORMK"
        return (f"Raise {what} from {abs(self.normk):.4g} to at least {abs(self.normk) / factor:.4g} "
                f"(ContactModel(normk={self.normk / factor:.4g})) to keep it under 1%.")

    @staticmethod
    def restitution(ndamp: float, clamp_normal: bool = True) -> float:
        """Normal restitution coefficient [-] of the linear spring-dashpot with damping ratio
        ``ndamp`` (NDAMP: ``c = 2 NDAMP sqrt(m* k)``), exact in continuous time.

        - ``clamp_normal=False`` (the contact lasts until the overlap is zero):
          ``e = exp(-pi z / sqrt(1 - z^2))`` for ``z < 1``, 0 from ``z = 1`` on (no rebound).
        - ``clamp_normal=True`` (wdem's default: the force never pulls, so the contact ends when
          it reaches zero, before the overlap does), after Schwager & Pöschel (2007),
          *Coefficient of restitution and linear-dashpot model revisited*, Granular Matter 9:
          with ``w = sqrt(1 - z^2)``, ``e = exp(-z/w (pi - atan(2 z w / (w^2 - z^2))))`` for
          ``z < 1/sqrt(2)``, ``exp(-z/w atan(2 z w / (z^2 - w^2)))`` up to ``z = 1``, ``exp(-2)``
          at 1 and ``exp(-z/W ln((z + W) / (z - W)))`` with ``W = sqrt(z^2 - 1)`` above: the
          clamped law rebounds at any damping (0.210 at NDAMP 0.7, against 0.046 unclamped;
          values of ``ndamp`` above 1, outside :class:`ContactModel`'s range, are accepted here).
        """
        z = float(ndamp)
        if not math.isfinite(z) or z < 0.0:
            raise ValueError(f"restitution: ndamp must be finite and >= 0, got {ndamp!r}")
        if z == 0.0:
            return 1.0
        if not clamp_normal:
            return math.exp(-math.pi * z / math.sqrt(1.0 - z * z)) if z < 1.0 else 0.0
        if z < 1.0:
            w = math.sqrt(1.0 - z * z)
            # atan2 covers both branches: the angle of the force's zero lies in (0, pi)
            return math.exp(-z / w * math.atan2(2.0 * z * w, z * z - w * w))
        if z == 1.0:
            return math.exp(-2.0)
        big_w = math.sqrt(z * z - 1.0)
        return math.exp(-z / big_w * math.log((z + big_w) / (z - big_w)))

    @staticmethod
    def ndamp_for_restitution(e: float, clamp_normal: bool = True) -> float:
        """The NDAMP [-] that gives normal restitution ``e`` (inverse of :meth:`restitution`):
        closed form for ``clamp_normal=False`` (``z = -ln e / sqrt(pi^2 + ln^2 e)``), a bracketed
        root of the Schwager & Pöschel (2007) expression with the clamp. ``e`` in (0, 1]; with the
        clamp at least ``exp(-2) = 0.1353``, its value at NDAMP = 1 (ValueError below: NDAMP is a
        ratio of critical damping in [0, 1])."""
        e = float(e)
        if not (0.0 < e <= 1.0):
            raise ValueError(f"ndamp_for_restitution: e must lie in (0, 1], got {e!r}")
        if e == 1.0:
            return 0.0
        if not clamp_normal:
            ln = math.log(e)
            return -ln / math.sqrt(math.pi ** 2 + ln * ln)
        from scipy.optimize import brentq

        if e < math.exp(-2.0):  # e(z) falls monotonically to exp(-2) at NDAMP = 1, the range's end
            raise ValueError(f"ndamp_for_restitution: the clamped law cannot reach e = {e:.4g} with NDAMP <= 1 "
                             f"(its smallest restitution is exp(-2) = {math.exp(-2.0):.4f}); use "
                             "clamp_normal=False for lower restitution")
        return brentq(lambda z: ContactModel.restitution(z, True) - e, 0.0, 1.0, xtol=1e-15, rtol=1e-15,
                      maxiter=500)

    # ---------------------------------------------------------------- protocol (device)
    @staticmethod
    def make_functions(types: ParticleTypes, key: LawKey):
        return _make_functions(types, key)


@lru_cache(maxsize=None)
def _make_functions(types: ParticleTypes, key: LawKey):
    F = types.F
    V = types.V
    Props = types.Props
    Params = ContactModel.params_struct(F)
    Row = ContactModel.material_struct(F)
    opts = dict(key.options)
    mech = make_mechanics(types, key.clamp, key.rolling, key.epsd, key.cap, opts.get("scheme", "plain") == "resolved")
    H = mech.H
    normk_absolute = opts["normk_absolute"]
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
    def contact(n: V, d: F, v_rel: V, w_rel: V, m_eff: F, inv_m: F, inv_m_t: F, kn: F, r_eff: F, inv_i_sum: F,
                hist: H, prm: Params, dt: F, late: int):
        # one square root serves both dashpots: D_t = 2 TDAMP sqrt(SHEARK) sqrt(m* K_n)
        sq = wp.sqrt(m_eff * kn)
        dn = two * prm.ndamp * sq
        kt = prm.sheark * kn
        dtd = two * prm.tdamp * wp.sqrt(prm.sheark) * sq
        return mech.frictional(n, d, v_rel, w_rel, inv_m, inv_m_t, kn, dn, kn, dn, kt, dtd, prm.fric, prm.fricr,
                               prm.rdamp, r_eff, inv_i_sum, hist, dt, late)

    @wp.func
    def pair(n: V, d: F, v_rel: V, w_rel: V, m_eff: F, inv_m: F, inv_m_t: F, r_eff: F, inv_i_sum: F, pi: Props,
             pj: Props, hist: H, prm: Params, dt: F):
        return contact(n, d, v_rel, w_rel, m_eff, inv_m, inv_m_t, stiffness(pi.kr, pj.kr, prm), r_eff, inv_i_sum,
                       hist, prm, dt, 1)

    @wp.func
    def pair_central(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, r_eff: F, pi: Props, pj: Props, prm: Params, dt: F):
        kn = stiffness(pi.kr, pj.kr, prm)
        return mech.normal(n, d, v_rel, inv_m, kn, two * prm.ndamp * wp.sqrt(m_eff * kn), dt)

    @wp.func
    def wall(n: V, d: F, v_rel: V, w_rel: V, m: F, inv_m: F, inv_m_t: F, r: F, inv_i_share: F, p: Props, hist: H,
             prm: Params, dt: F):
        return contact(n, d, v_rel, w_rel, m, inv_m, inv_m_t, stiffness_wall(p.kr, prm), r, inv_i_share, hist, prm,
                       dt, 0)

    @wp.func
    def wall_central(n: V, d: F, v_rel: V, m: F, inv_m: F, r: F, p: Props, prm: Params, dt: F):
        kn = stiffness_wall(p.kr, prm)
        return mech.normal(n, d, v_rel, inv_m, kn, two * prm.ndamp * wp.sqrt(m * kn), dt)

    @wp.func
    def pair_central_h(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, r_eff: F, pi: Props, pj: Props, hist: H,
                       prm: Params, dt: F):
        kn = stiffness(pi.kr, pj.kr, prm)
        dn = two * prm.ndamp * wp.sqrt(m_eff * kn)
        return mech.central(n, d, v_rel, inv_m, kn, dn, kn, dn, hist, dt, 1)

    @wp.func
    def wall_central_h(n: V, d: F, v_rel: V, m: F, inv_m: F, r: F, p: Props, hist: H, prm: Params, dt: F):
        kn = stiffness_wall(p.kr, prm)
        dn = two * prm.ndamp * wp.sqrt(m * kn)
        return mech.central(n, d, v_rel, inv_m, kn, dn, kn, dn, hist, dt, 0)

    @wp.func
    def init_sphere(p: Props, r: F, row: Row):
        q = p
        q.kr = row.kappa * r
        return q

    return LawFunctions(Params, Row, H, pair, pair_central, wall, wall_central, init_sphere, pair_central_h,
                        wall_central_h)
