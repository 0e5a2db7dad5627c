r"""Hertz-Mindlin contact: the non-linear elastic law of LIGGGHTS' ``model hertz tangential
history`` and of DEM-Engine's default model, with damping from a coefficient of restitution.

For a contact between sphere i and j (walls: a rigid body of infinite radius and mass), with
overlap ``d > 0`` [length], effective radius ``R* = r_i r_j / (r_i + r_j)`` (``r_i`` against a
wall) and effective mass ``m* = m_i m_j / (m_i + m_j)`` (``m_i``):

- effective moduli [force/length^2] (Johnson, *Contact Mechanics*, 1985, eqs. 4.22 and 7.36):
  ``1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j`` and
  ``1/G* = 2 (2 - nu_i)(1 + nu_i)/E_i + 2 (2 - nu_j)(1 + nu_j)/E_j``, i.e.
  ``(2 - nu_i)/G_i + (2 - nu_j)/G_j``; against a rigid wall only the sphere's terms;
- normal force (Hertz 1882) ``F_n = 4/3 E* sqrt(R*) d^(3/2) - D_n v_n``: the spring is
  ``k_n d`` with the secant stiffness ``k_n = 4/3 E* sqrt(R* d)`` [force/length];
- tangential stiffness (Mindlin 1949, no-slip) ``k_t = 8 G* sqrt(R* d)`` [force/length]:
  the Cundall-Strack spring with history of :mod:`wdem.interactions.mechanics` with this
  stiffness, ``F_t = -k_t xi - D_t v_t``, capped at ``FRIC F_n``;
- damping from the restitution ``e`` (Tsuji et al. 1992 form, as LIGGGHTS and DEM-Engine):
  ``beta = ln(e) / sqrt(ln(e)^2 + pi^2)``, ``D_n = -2 sqrt(5/6) beta sqrt(S_n m*)`` with
  ``S_n = 2 E* sqrt(R* d)`` and ``D_t = -2 sqrt(5/6) beta sqrt(S_t m*)`` with ``S_t = k_t``
  [force time/length]. As a ratio of critical damping ``z = -sqrt(5/6) beta``; ``tdamp``
  sets ``z_t`` directly instead. The dashpots are semi-implicit like the linear law's. With
  this damping the restitution does not depend on the impact speed, and without the clamp it
  is ``e`` itself (Antypov & Elliott 2011, EPL 94, 50004). With ``clamp_normal=True`` the
  contact ends when the force reaches zero, before the overlap does, and the restitution is
  higher (0.397 for e = 0.3, 0.551 for 0.5): :meth:`HertzMindlin.normal_restitution` gives the
  value of either form.
- rolling resistance (FRICR, ``"constant"`` or ``"epsd"`` with ``k_r = 2.25 k_n (FRICR R*)^2``)
  and capillary bridges (CAP = 1, :mod:`wdem.interactions.capillary`) as in the linear law.

Mesh walls and beams (:class:`wdem.SurfaceCoupling`) scale both stiffnesses by SFP; DAMP sets
both damping ratios, FRICS and FRICD the friction and rolling resistance, or ``contact=``
gives the wall a Hertz-Mindlin law of its own.

Critical time step: the Rayleigh time of the smallest free sphere
``t_R = pi r sqrt(rho / G) / (0.1631 nu + 0.8766)`` (Li et al. 2005; the bound LIGGGHTS
checks), ``G = E / (2 (1 + nu))``, and not more than ``t_c / pi`` of the Hertz contact of the
fastest initial pair, ``t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5)`` (Johnson 1985, eq. 11.24),
which is ``1 / omega`` of that contact. ``t_R`` is ``1 / omega`` of a Hertz contact at an
overlap of about 0.6% of the radius, so the default ``dt = 0.2 t_R`` gives about 16 steps per
contact as for the linear law; deeper impacts need smaller steps.

Units: any consistent system (E in force/length^2, densities in mass/length^3).
"""

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import warp as wp

from ..particles import ParticleTypes, make_struct
from .law import ContactLaw, LawFunctions, LawKey, num
from .mechanics import make_mechanics

__all__ = ["HertzMindlin"]


def damping_ratio(e: float) -> float:
    """``-sqrt(5/6) beta`` with ``beta = ln(e) / sqrt(ln(e)^2 + pi^2)`` [-]: 0 for e = 1."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -math.sqrt(5.0 / 6.0) * le / math.sqrt(le * le + math.pi * math.pi)


@dataclass(frozen=True)
class HertzMindlin(ContactLaw):
    """Hertz-Mindlin contact with history (LIGGGHTS ``model hertz tangential history``).

    The elastic constants come from each sphere's :class:`wdem.Material` (E, nu); walls are
    rigid. A frozen description: use :func:`dataclasses.replace` for a variant.

    Args:
        restitution: normal coefficient of restitution ``e`` [-], in (0, 1]; sets the normal
            (and, with ``tdamp=None``, the tangential) damping.
        fric: Coulomb friction coefficient [-], >= 0 (0: a central force system, 3 DOF).
        fricr: rolling-resistance coefficient [-], >= 0 (needs ``fric > 0``).
        rolling: ``"constant"`` (constant torque, Ai et al. 2011 model A) or ``"epsd"``.
        tdamp: tangential damping as a ratio of critical [-] in [0, 1], against ``S_t``; None:
            the restitution's ``-sqrt(5/6) beta``, as LIGGGHTS.
        cap, gamma, capvol, capang: capillary bridges (CAP = 1; see :class:`wdem.ContactModel`).
        rolling_damping: EPSD rolling damping ratio [-], in [0, 1].
        clamp_normal: clamp the total normal force at zero (no attraction from the dashpot at
            the end of a contact). Default False, as LIGGGHTS (``limitForce off``).
        scheme: ``"resolved"`` (default): contact onset and release resolved inside the step,
            the dashpot ``D_n(d) u`` integrated in closed form over the part of the step in contact
            at the rate predicted at the full step (:mod:`wdem.interactions.mechanics`);
            ``"plain"``: the force of the overlap at the step (LIGGGHTS' scheme).

    Unknown keywords raise ``TypeError``.
    """

    restitution: float
    fric: float
    fricr: float = 0.0
    rolling: str = "constant"
    tdamp: float | None = None
    cap: int = 0
    gamma: float = 0.0
    capvol: float = 0.0
    capang: float = 0.0
    rolling_damping: float = 0.3
    clamp_normal: bool = False
    scheme: str = "resolved"

    family = "hertz_mindlin"

    def __post_init__(self) -> None:
        c = "HertzMindlin"
        e = num(c, "restitution", self.restitution)
        if not 0.0 < e <= 1.0:
            raise ValueError(f"{c}.restitution must lie in (0, 1], got {self.restitution!r}")
        self._set("restitution", e)
        if self.tdamp is not None:
            t = num(c, "tdamp", self.tdamp)
            if not 0.0 <= t <= 1.0:
                raise ValueError(f"{c}.tdamp is a ratio of critical damping in [0, 1] (or None), got {t!r}")
            self._set("tdamp", t)
        self._validate_shared()

    @property
    def normal_damping_ratio(self) -> float:
        """``z_n = -sqrt(5/6) beta(e)`` [-]."""
        return damping_ratio(self.restitution)

    @property
    def tangential_damping_ratio(self) -> float:
        """``z_t``: ``tdamp``, or ``z_n`` when it is None [-]."""
        return self.normal_damping_ratio if self.tdamp is None else self.tdamp

    def normal_restitution(self) -> float:
        """The restitution of an isolated normal impact: ``e`` without the clamp; with it, that of
        the clamped damped Hertz oscillator, integrated once here (it depends on ``e`` alone)."""
        if not self.clamp_normal or self.restitution >= 1.0:
            return self.restitution
        return _clamped_restitution(self.normal_damping_ratio)

    @staticmethod
    def _wall_modulus(material, materials) -> np.ndarray:
        """``E* = E / (1 - nu^2)`` of a sphere against a rigid wall [force/length^2]."""
        ie = np.array([HertzMindlin._constants(m)[0] for m in materials], dtype=np.float64)
        return 1.0 / ie[np.asarray(material)]

    def wall_overlap(self, force, radius, material, materials):
        """Hertz's static overlap ``(3 F / (4 E* sqrt r))^(2/3)`` [length] against a rigid wall."""
        e_star = self._wall_modulus(material, materials)
        return (3.0 * np.asarray(force, dtype=np.float64) / (4.0 * e_star * np.sqrt(radius))) ** (2.0 / 3.0)

    def elastic_energy(self, overlap, radius, material, materials):
        """``8/15 E* sqrt(r) d^(5/2)`` [energy] against a rigid wall."""
        d = np.asarray(overlap, dtype=np.float64)
        return 8.0 / 15.0 * self._wall_modulus(material, materials) * np.sqrt(radius) * d ** 2.5

    def stiffness_hint(self, factor: float) -> str:
        """Hertz overlaps scale as ``E^(-2/3)``: the Young's modulus that shrinks them by ``factor``."""
        return (f"Hertz's overlap scales as E^(-2/3): a Young's modulus {factor ** -1.5:.3g} times the material's "
                "(wdem.Material(youngs_modulus=...)) keeps it under 1%.")

    # ---------------------------------------------------------------- protocol (host)
    def compile_options(self) -> tuple:
        return (("scheme", self.scheme),)

    @staticmethod
    @lru_cache(maxsize=None)
    def params_struct(F) -> type:
        return make_struct(f"HertzMindlinParams_{'f32' if F is wp.float32 else 'f64'}", {
            "kscale": F,  # stiffness scale [-]: 1 between spheres, SFP against a mesh wall or beam
            "zn": F,  # normal damping ratio -sqrt(5/6) beta [-]
            "zt": F,  # tangential damping ratio [-]
            "fric": F, "fricr": F, "rdamp": F,  # Coulomb, rolling, EPSD rolling damping [-]
            "gamma": F, "cos_ang": F, "vfac": F, "crit": F,  # capillary bridges (CAP = 1)
        }, __name__)

    def params(self, F):
        prm = self.params_struct(F)()
        prm.kscale = F(1.0)
        prm.zn = F(self.normal_damping_ratio)
        prm.zt = F(self.tangential_damping_ratio)
        self.shared_params(prm, F)
        return prm

    def wall_params(self, coupling, F):
        own = getattr(coupling, "contact", None)
        prm = (own if own is not None else self).params(F)
        prm.kscale = F(coupling.sfp)
        if own is None:
            prm.zn = F(coupling.damp)
            prm.zt = F(coupling.damp)
            self.coupling_friction(prm, coupling, F)
        return prm

    @staticmethod
    def sphere_fields(F) -> dict:
        return {"ie": F,  # (1 - nu^2) / E [length^2/force]
                "ig": F}  # 2 (2 - nu)(1 + nu) / E = (2 - nu) / G [length^2/force]

    @staticmethod
    def _constants(material) -> tuple[float, float]:
        e, nu = material.youngs_modulus, material.poisson_ratio
        return (1.0 - nu * nu) / e, 2.0 * (2.0 - nu) * (1.0 + nu) / e

    @classmethod
    def sphere_values(cls, radius: np.ndarray, materials, material: np.ndarray) -> dict:
        if not len(materials):
            return {"ie": np.zeros_like(radius), "ig": np.zeros_like(radius)}
        c = np.array([cls._constants(m) for m in materials], dtype=np.float64)
        return {"ie": c[material, 0], "ig": c[material, 1]}

    @staticmethod
    @lru_cache(maxsize=None)
    def material_struct(F) -> type:
        return make_struct(f"HertzMaterial_{'f32' if F is wp.float32 else 'f64'}", {"ie": F, "ig": F}, __name__)

    @classmethod
    def material_row(cls, material, F):
        row = cls.material_struct(F)()
        ie, ig = cls._constants(material)
        row.ie, row.ig = F(ie), F(ig)
        return row

    def critical_time_step(self, spheres: dict, materials, wall_scale: float = 1.0) -> float:
        free = ~spheres["fixed"]
        if not free.any() or not len(materials):
            return math.inf
        r = spheres["radius"][free]
        m = spheres["mass"][free]
        mat = spheres["material"][free]
        e = np.array([x.youngs_modulus for x in materials])[mat]
        nu = np.array([x.poisson_ratio for x in materials])[mat]
        rho = m / (4.0 / 3.0 * math.pi * r**3)  # the density the mass implies (explicit masses too)
        g = e / (2.0 * (1.0 + nu))
        t_r = float(np.min(math.pi * r * np.sqrt(rho / g) / (0.1631 * nu + 0.8766)))
        v = float(np.sqrt((spheres["velocity"][free] ** 2).sum(axis=1)).max())
        if v > 0.0:
            # the fastest sphere against a copy of the lightest, softest one: Hertz's contact time
            e_star = float(np.min(e / (2.0 * (1.0 - nu * nu))))
            m_star, r_star = 0.5 * float(m.min()), 0.5 * float(r.min())
            t_c = 2.868 * (m_star**2 / (r_star * e_star**2 * 2.0 * v)) ** 0.2
            t_r = min(t_r, t_c / math.pi)
        return t_r / math.sqrt(max(1.0, float(wall_scale)))

    # ---------------------------------------------------------------- protocol (device)
    @staticmethod
    def make_functions(types: ParticleTypes, key: LawKey):
        return _make_functions(types, key)


@lru_cache(maxsize=None)
def _clamped_restitution(z: float, steps: int = 40000) -> float:
    """Rebound speed of ``u'' = -(u^(3/2) + 2 z sqrt(3/2) u^(1/4) u')`` from ``u = 0, u' = 1`` until the
    force vanishes (the damped Hertz contact in units where ``4/3 E* sqrt(R*) / m* = 1`` and the
    impact speed is 1), by classical Runge-Kutta with a step of 1e-4 of the undamped duration."""
    c = 2.0 * z * math.sqrt(1.5)

    def acc(u, v):
        up = max(u, 0.0)
        return -(up**1.5 + c * up**0.25 * v)

    h = 3.22 / steps  # the undamped duration is 3.218 in these units
    u, v = 0.0, 1.0
    for _ in range(40 * steps):
        k1u, k1v = v, acc(u, v)
        k2u, k2v = v + 0.5 * h * k1v, acc(u + 0.5 * h * k1u, v + 0.5 * h * k1v)
        k3u, k3v = v + 0.5 * h * k2v, acc(u + 0.5 * h * k2u, v + 0.5 * h * k2v)
        k4u, k4v = v + h * k3v, acc(u + h * k3u, v + h * k3v)
        u_new = u + h / 6.0 * (k1u + 2 * k2u + 2 * k3u + k4u)
        v_new = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if u_new > 0.0 and acc(u_new, v_new) < 0.0:
            u, v = u_new, v_new
            continue
        # the force (or the overlap) reached zero within this step: interpolate the speed there
        f0, f1 = acc(u, v), acc(u_new, v_new) if u_new > 0.0 else 0.0
        s = f0 / (f0 - f1) if f0 != f1 else 1.0
        return -(v + s * (v_new - v))
    raise RuntimeError("clamped Hertz restitution: the contact did not end")


@lru_cache(maxsize=None)
def _make_functions(types: ParticleTypes, key: LawKey):
    F = types.F
    V = types.V
    Props = types.Props
    Params = HertzMindlin.params_struct(F)
    Row = HertzMindlin.material_struct(F)
    resolved = dict(key.options).get("scheme", "plain") == "resolved"
    mech = make_mechanics(types, key.clamp, key.rolling, key.epsd, key.cap, resolved, 1.5, 0.25)
    H = mech.H
    zero = F(0.0)
    one = F(1.0)
    two = F(2.0)
    four_thirds = F(4.0 / 3.0)
    eight = F(8.0)

    @wp.func
    def coefficients(m_eff: F, e_star: F, r_eff: F, prm: Params):
        # F_n = kh d^(3/2) + ch d^(1/4) u: the spring and the dashpot's d-dependence pulled out
        rs = wp.sqrt(r_eff) * prm.kscale
        return four_thirds * e_star * rs, two * prm.zn * wp.sqrt(m_eff * two * e_star * rs)

    @wp.func
    def contact(n: V, d: F, v_rel: V, w_rel: V, m_eff: F, inv_m: F, inv_m_t: F, e_star: F, g_star: F, r_eff: F,
                inv_i_sum: F, hist: H, prm: Params, dt: F, late: int):
        a = wp.sqrt(r_eff * wp.max(d, zero)) * prm.kscale  # contact radius [length], times the wall's SFP
        kn = four_thirds * e_star * a  # secant: F_n = 4/3 E* sqrt(R*) d^(3/2)
        dn = two * prm.zn * wp.sqrt(m_eff * two * e_star * a)  # S_n = 2 E* sqrt(R* d)
        kt = eight * g_star * a
        dtd = two * prm.zt * wp.sqrt(m_eff * kt)
        kh, ch = coefficients(m_eff, e_star, r_eff, prm)
        return mech.frictional(n, d, v_rel, w_rel, inv_m, inv_m_t, kn, dn, kh, ch, kt, dtd, prm.fric, prm.fricr,
                               prm.rdamp, r_eff, inv_i_sum, hist, dt, late)

    @wp.func
    def normal(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, e_star: F, r_eff: F, prm: Params, dt: F):
        a = wp.sqrt(r_eff * wp.max(d, zero)) * prm.kscale
        kn = four_thirds * e_star * a
        dn = two * prm.zn * wp.sqrt(m_eff * two * e_star * a)
        return mech.normal(n, d, v_rel, inv_m, kn, dn, dt)

    @wp.func
    def normal_h(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, e_star: F, r_eff: F, hist: H, prm: Params, dt: F,
                 late: int):
        a = wp.sqrt(r_eff * wp.max(d, zero)) * prm.kscale
        kn = four_thirds * e_star * a
        dn = two * prm.zn * wp.sqrt(m_eff * two * e_star * a)
        kh, ch = coefficients(m_eff, e_star, r_eff, prm)
        return mech.central(n, d, v_rel, inv_m, kn, dn, kh, ch, hist, dt, late)

    @wp.func
    def pair(n: V, d: F, v_rel: V, w_rel: V, m_eff: F, inv_m: F, inv_m_t: F, r_eff: F, inv_i_sum: F, pi: Props,
             pj: Props, hist: H, prm: Params, dt: F):
        return contact(n, d, v_rel, w_rel, m_eff, inv_m, inv_m_t, one / (pi.ie + pj.ie), one / (pi.ig + pj.ig),
                       r_eff, inv_i_sum, hist, prm, dt, 1)

    @wp.func
    def pair_central(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, r_eff: F, pi: Props, pj: Props, prm: Params, dt: F):
        return normal(n, d, v_rel, m_eff, inv_m, one / (pi.ie + pj.ie), r_eff, prm, dt)

    @wp.func
    def wall(n: V, d: F, v_rel: V, w_rel: V, m: F, inv_m: F, inv_m_t: F, r: F, inv_i_share: F, p: Props, hist: H,
             prm: Params, dt: F):
        return contact(n, d, v_rel, w_rel, m, inv_m, inv_m_t, one / p.ie, one / p.ig, r, inv_i_share, hist, prm, dt,
                       0)

    @wp.func
    def wall_central(n: V, d: F, v_rel: V, m: F, inv_m: F, r: F, p: Props, prm: Params, dt: F):
        return normal(n, d, v_rel, m, inv_m, one / p.ie, r, prm, dt)

    @wp.func
    def pair_central_h(n: V, d: F, v_rel: V, m_eff: F, inv_m: F, r_eff: F, pi: Props, pj: Props, hist: H,
                       prm: Params, dt: F):
        return normal_h(n, d, v_rel, m_eff, inv_m, one / (pi.ie + pj.ie), r_eff, hist, prm, dt, 1)

    @wp.func
    def wall_central_h(n: V, d: F, v_rel: V, m: F, inv_m: F, r: F, p: Props, hist: H, prm: Params, dt: F):
        return normal_h(n, d, v_rel, m, inv_m, one / p.ie, r, hist, prm, dt, 0)

    @wp.func
    def init_sphere(p: Props, r: F, row: Row):
        q = p
        q.ie = row.ie
        q.ig = row.ig
        return q

    return LawFunctions(Params, Row, H, pair, pair_central, wall, wall_central, init_sphere, pair_central_h,
                        wall_central_h)
