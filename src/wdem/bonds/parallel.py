r"""BDFORM = 1: parallel bonds (``ParallelBond``), after Potyondy & Cundall (2004).

A parallel bond is a short elastic beam of cross-section ``A`` glued between spheres a and b
(``a < b``). Notation per bond:

- ``n = (x_b - x_a) / |x_b - x_a|``, the unit normal from a to b;
- bond radius ``R = SFA min(r_a, r_b)`` [length];
- section (``dim=3``, a disc): ``A = pi R^2``, ``I = pi R^4 / 4``, ``J = pi R^4 / 2``;
  (``dim=2``, plane stress, a monolayer plate whose thickness is the bond width ``2R``: a
  square section of side ``2R``): ``A = 4 R^2``, ``I = (2R)^4 / 12``, ``J = 0.1406 (2R)^4``;
- bond point ``x_c = x_a + (r_a + g / 2) n`` with the surface gap ``g = |x_b - x_a| - r_a - r_b``;
- relative velocity of the bond point ``V = (v_b + w_b x (x_c - x_b)) - (v_a + w_a x (x_c - x_a))``,
  normal part ``V_n = V . n``, shear part ``V_s = V - V_n n``; relative spin
  ``dw = w_b - w_a``, twisting part ``dw_n = dw . n``, bending part ``dw_s = dw - dw_n n``.

The bond carries a normal force ``F_n`` (tension > 0), a shear force ``F_s`` (a vector in the
bond plane), a twisting moment ``M_t`` and a bending moment ``M_b`` (a vector in the plane),
updated incrementally from the relative velocities (no orientation state needed), with
PBN = ``k_n``, PBS = ``k_s`` [force/length^3] (stiffness per unit area):

    F_n += k_n A V_n dt          F_s += k_s A V_s dt             [force]
    M_t += k_s J dw_n dt         M_b += k_n I dw_s dt            [force length]

so the four modes have the stiffnesses ``k_n A``, ``k_s A`` [force/length] and ``k_s J``,
``k_n I`` [force length / radian]. Before each increment ``F_s`` and ``M_b`` are carried with
the bond: projected onto the current bond plane (keeping their magnitude) and turned with the
pair's mean spin about ``n``. Forces and moments start at zero: the bonded configuration is
stress-free.

Actions (on a; b takes the opposite force, and the moments with ``(x_c - x_b)``):

    f_a = (F_n + c_n V_n) n + F_s + c_s V_s
    T_a = (x_c - x_a) x f_a + (M_t + c_t dw_n) n + M_b + c_b dw_s

ALPHA: dashpots ``c = 2 ALPHA sqrt(m* k)`` per mode, with the pair's reduced mass ``m*``
(translation) or reduced moment of inertia ``I*`` (rotation); damping forces are not part of the
stored (elastic) bond forces.

Failure (P&C eq. 17): the largest normal and shear stresses on the section,

    sigma = F_n / A + |M_b| R / I          tau = |F_s| / A + |M_t| R / J        (disc)
    sigma = F_n / A + (|M_b . e_1| + |M_b . e_2|) R / I,   tau = |F_s| / A + |M_t| / (0.208 (2R)^3)  (square)

(``e_1`` the plate normal, ``e_2 = n x e_1``). The bond breaks, once and for ever, when
``sigma >= PBN_S`` or ``tau >= PBS_S`` (a strength of 0 is never reached). A compressed bond
(``sigma < 0``) cannot fail in tension. Broken bonds return the pair to ordinary contact.

Creation: spheres of the selection whose surface gap is at most MAXGAP ``min(r_a, r_b)``
(MAXGAP > 0) or ``|MAXGAP|`` (MAXGAP < 0) are bonded, once, at build.

Central-force scenes (FRIC = 0, no rotational state): only the stretching and shearing modes
exist (the shear from the relative translation), the bond applies no torque.
"""


import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import warp as wp

from ..neighbors import Status
from ..particles import ParticleTypes

__all__ = ["ParallelGroup", "plan_parallel", "make_parallel_kernels"]

J_SQUARE = 0.1406  # Saint-Venant torsion constant of a square: J = 0.1406 a^4
TAU_SQUARE = 0.208  # largest torsional shear stress of a square: tau = T / (0.208 a^3)


@dataclass
class ParallelGroup:
    """Host-side result of bond creation for all ``ParallelBond`` definitions of a scene."""

    pairs: np.ndarray  # (B, 2) int64, a < b
    radius: np.ndarray  # bond radius R
    area: np.ndarray
    inertia: np.ndarray  # I (bending)
    polar: np.ndarray  # J (twisting)
    kn: np.ndarray  # k_n A [force/length]
    ks: np.ndarray  # k_s A
    kb: np.ndarray  # k_n I [force length]
    kt: np.ndarray  # k_s J
    sn: np.ndarray  # tensile strength (0: none)
    ss: np.ndarray  # shear strength (0: none)
    cn: np.ndarray  # dashpots
    cs: np.ndarray
    cb: np.ndarray
    ct: np.ndarray
    square: np.ndarray  # 1 for dim = 2 (square section)
    plate: np.ndarray  # (B, 3) plate normal for dim = 2
    lam: np.ndarray  # (n,) bound of the squared frequency per sphere

    @property
    def count(self) -> int:
        return int(self.pairs.shape[0])


def plan_parallel(defs, spheres: dict, rotational: bool) -> ParallelGroup | None:
    """Create the BDFORM = 1 bonds of ``defs`` (a list of ``(ids, ParallelBond, dim, volume)``)."""
    from scipy.spatial import cKDTree

    if not defs:
        return None
    x = spheres["position"]
    r = spheres["radius"]
    mass = spheres["mass"]
    inertia_s = spheres["inertia"]
    fixed = spheres["fixed"]
    n = x.shape[0]
    cols = {k: [] for k in ("pairs", "radius", "area", "inertia", "polar", "kn", "ks", "kb", "kt", "sn", "ss",
                            "alpha", "square", "plate")}
    for ids, model, dim, _ in defs:
        if len(ids) < 2:
            raise ValueError(f"add_bonds: ParallelBond needs at least 2 selected spheres, got {len(ids)}")
        xs, rs = x[ids], r[ids]
        reach = 2.0 * float(rs.max()) + float(model.gap_limit(rs.max(), rs.max()))
        tree = cKDTree(xs)
        loc = tree.query_pairs(reach, output_type="ndarray").astype(np.int64)
        if len(loc):
            i, j = loc[:, 0], loc[:, 1]
            gap = np.linalg.norm(xs[i] - xs[j], axis=1) - rs[i] - rs[j]
            loc = loc[gap <= model.gap_limit(rs[i], rs[j]) * (1.0 + 1e-12)]
        if len(loc) == 0:
            dist, _ = tree.query(xs, k=2)
            gap_nn = dist[:, 1] - rs - rs[_[:, 1]]
            raise ValueError(
                f"ParallelBond(maxgap={model.maxgap:g}): no two selected spheres are within the bonding gap; the "
                f"smallest surface gap is {gap_nn.min():.4g}: raise maxgap (> 0: a multiple of the smaller radius, "
                "< 0: an absolute gap [length])"
            )
        a, b = ids[loc[:, 0]], ids[loc[:, 1]]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        rad = model.sfa * np.minimum(r[lo], r[hi])
        if dim == 3:
            area, inert, polar = math.pi * rad**2, math.pi * rad**4 / 4.0, math.pi * rad**4 / 2.0
            plate = np.zeros((len(lo), 3))
        else:
            from .elastic import _plane

            normal, _ = _plane(xs)
            w = 2.0 * rad
            area, inert, polar = w * w, w**4 / 12.0, J_SQUARE * w**4
            plate = np.tile(normal, (len(lo), 1))
        cols["pairs"].append(np.stack([lo, hi], axis=1))
        cols["radius"].append(rad)
        cols["area"].append(area)
        cols["inertia"].append(inert)
        cols["polar"].append(polar)
        cols["kn"].append(model.pbn * area)
        cols["ks"].append(model.pbs * area)
        cols["kb"].append(model.pbn * inert)
        cols["kt"].append(model.pbs * polar)
        cols["sn"].append(np.full(len(lo), model.pbn_s))
        cols["ss"].append(np.full(len(lo), model.pbs_s))
        cols["alpha"].append(np.full(len(lo), model.alpha))
        cols["square"].append(np.full(len(lo), 1 if dim == 2 else 0, dtype=np.int32))
        cols["plate"].append(plate)
    c = {k: np.concatenate(v) for k, v in cols.items()}
    a, b = c["pairs"][:, 0], c["pairs"][:, 1]
    inv_m = np.where(fixed, 0.0, 1.0 / mass)
    inv_i = np.where(fixed, 0.0, 1.0 / inertia_s)

    def reduced(inv):
        s = inv[a] + inv[b]
        return np.where(s > 0.0, 1.0 / np.where(s > 0.0, s, 1.0), 0.0)

    m_red, i_red = reduced(inv_m), reduced(inv_i)
    al = c["alpha"]
    cn = 2.0 * al * np.sqrt(m_red * c["kn"])
    cs = 2.0 * al * np.sqrt(m_red * c["ks"])
    cb = 2.0 * al * np.sqrt(i_red * c["kb"])
    ct = 2.0 * al * np.sqrt(i_red * c["kt"])
    # block-Gershgorin bound of the squared frequencies (translation and rotation rows summed)
    sq_m = np.where(fixed, np.inf, np.sqrt(mass))
    sq_i = np.where(fixed, np.inf, np.sqrt(inertia_s))
    lam = np.zeros(n)
    kt_ = c["kn"] + c["ks"]
    for p_, q_ in ((a, b), (b, a)):
        lam += np.bincount(p_, kt_ * (1.0 / sq_m[p_] ** 2 + 1.0 / (sq_m[p_] * sq_m[q_])), minlength=n)
        if rotational:
            lever = r[p_] + 0.5 * (np.linalg.norm(x[b] - x[a], axis=1) - r[a] - r[b])
            kr = c["ks"] * lever**2 + c["kb"] + c["kt"]
            lam += np.bincount(p_, kr * (1.0 / sq_i[p_] ** 2 + 1.0 / (sq_i[p_] * sq_i[q_])), minlength=n)
            # translation-rotation coupling of the shear spring (lever k_s)
            lam += np.bincount(p_, c["ks"] * lever * 2.0 / (sq_m[p_] * sq_i[p_]), minlength=n)
    lam = np.where(fixed, 0.0, lam)
    return ParallelGroup(pairs=c["pairs"], radius=c["radius"], area=c["area"], inertia=c["inertia"],
                         polar=c["polar"], kn=c["kn"], ks=c["ks"], kb=c["kb"], kt=c["kt"], sn=c["sn"], ss=c["ss"],
                         cn=cn, cs=cs, cb=cb, ct=ct, square=c["square"], plate=c["plate"], lam=lam)


@lru_cache(maxsize=None)
def parallel_types(F):
    V = wp.types.vector(3, F)

    @wp.struct
    class PBond:
        a: wp.int32
        b: wp.int32
        square: wp.int32
        radius: F
        area: F
        inertia: F
        polar: F
        kn: F
        ks: F
        kb: F
        kt: F
        sn: F
        ss: F
        cn: F
        cs: F
        cb: F
        ct: F
        plate: V

    @wp.struct
    class PState:
        fn: F  # normal force, tension > 0
        fs: V  # shear force on a
        mt: F  # twisting moment on a (about n)
        mb: V  # bending moment on a

    return SimpleNamespace(PBond=PBond, PState=PState, V=V)


@lru_cache(maxsize=None)
def make_parallel_kernels(types: ParticleTypes):
    """``update`` (one thread per parallel bond): bond forces, failure, actions on both spheres."""
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    pt = parallel_types(F)
    PBond, PState = pt.PBond, pt.PState
    zero = F(0.0)
    half = F(0.5)
    tau_square = F(TAU_SQUARE)

    @wp.func
    def carry(u: V, n: V, spin: F, dt: F):
        """Keep an in-plane vector with the bond: project on the plane normal to n (same
        length), then turn it by the pair's mean spin about n."""
        mag = wp.length(u)
        p = u - wp.dot(u, n) * n
        lp = wp.length(p)
        out = V(zero, zero, zero)
        if lp > zero:
            out = p * (mag / lp)
        return out + (spin * dt) * wp.cross(n, out)

    @wp.kernel(module="unique", enable_backward=False)
    def update(
        src: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        pb: wp.array(dtype=PBond),
        ps: wp.array(dtype=PState),
        broken: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
        dt: F,
        bf: wp.array(dtype=V),
        bta: wp.array(dtype=V),
        btb: wp.array(dtype=V),
    ):
        k = wp.tid()
        if status[Status.HALT] != 0:
            return
        if broken[k] != 0:
            bf[k] = V(zero, zero, zero)
            bta[k] = V(zero, zero, zero)
            btb[k] = V(zero, zero, zero)
            return
        bd = pb[k]
        sa = src[bd.a]
        sb = src[bd.b]
        ra = props[bd.a].radius
        rb = props[bd.b].radius
        d = sb.x - sa.x
        dist = wp.length(d)
        n = d / dist
        ca = (ra + half * (dist - ra - rb)) * n  # x_c - x_a
        cb = ca - d  # x_c - x_b
        va = sa.v
        vb = sb.v
        spin = zero
        dw = V(zero, zero, zero)
        if wp.static(rot):
            va = va + wp.cross(sa.w, ca)
            vb = vb + wp.cross(sb.w, cb)
            spin = half * wp.dot(sa.w + sb.w, n)
            dw = sb.w - sa.w
        vrel = vb - va
        vn = wp.dot(vrel, n)
        vs = vrel - vn * n
        st = ps[k]
        fs = carry(st.fs, n, spin, dt)
        fn = st.fn + bd.kn * vn * dt
        fs = fs + bd.ks * dt * vs
        mt = st.mt
        mb = V(zero, zero, zero)
        dwn = zero
        dws = V(zero, zero, zero)
        if wp.static(rot):
            mb = carry(st.mb, n, spin, dt)
            dwn = wp.dot(dw, n)
            dws = dw - dwn * n
            mt = mt + bd.kt * dwn * dt
            mb = mb + bd.kb * dt * dws
        # largest stresses on the section
        sigma = fn / bd.area
        tau = wp.length(fs) / bd.area
        if bd.square == 0:
            sigma += wp.length(mb) * bd.radius / bd.inertia
            tau += wp.abs(mt) * bd.radius / bd.polar
        else:
            e2 = wp.cross(n, bd.plate)
            sigma += (wp.abs(wp.dot(mb, bd.plate)) + wp.abs(wp.dot(mb, e2))) * bd.radius / bd.inertia
            w = F(2.0) * bd.radius
            tau += wp.abs(mt) / (tau_square * w * w * w)
        if (bd.sn > zero and sigma >= bd.sn) or (bd.ss > zero and tau >= bd.ss):
            broken[k] = 1
            status[Status.REBUILD] = 1
            bf[k] = V(zero, zero, zero)
            bta[k] = V(zero, zero, zero)
            btb[k] = V(zero, zero, zero)
            return
        out = PState()
        out.fn = fn
        out.fs = fs
        out.mt = mt
        out.mb = mb
        ps[k] = out
        fa = (fn + bd.cn * vn) * n + fs + bd.cs * vs
        bf[k] = fa
        if wp.static(rot):
            ma = (mt + bd.ct * dwn) * n + mb + bd.cb * dws
            bta[k] = wp.cross(ca, fa) + ma
            btb[k] = wp.cross(cb, -fa) - ma

    return SimpleNamespace(update=update, types=pt)
