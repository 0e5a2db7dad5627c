r"""BDFORM = 2: bonds that make the assembly a linear-elastic, brittle solid (``ElasticBond``).

The paper (section 2.4) asks for bonds whose stiffness LS-DYNA computes "such that the
overall behavior of the bonded particles is equivalent to a linear-elastic material", with a
volumetric and a shear stiffness (scaled by PBK_SF, PBS_SF) and fracture energy release rates
for volumetric and shear deformation (FENRGK, FENRGS). wdem builds this as a particle
discretisation of the *linear peridynamic solid* (Silling et al. 2007, "Peridynamic states
and constitutive modeling"), whose strain energy is split exactly into a volumetric part
(bulk modulus) and a deviatoric part (shear modulus), with an energy-based bond failure rule.

Why not pair springs alone
--------------------------
Central pair springs ``k_n`` on an isotropic network (under affine deformation) give
Cauchy's ``nu = 1/4``; adding non-central shear springs ``k_s`` on the relative
displacement gives ``nu = (k_n - k_s) / (4 k_n + k_s)`` (the Born / distinct lattice spring
model), which is at most 1/4 for ``k_s >= 0``. ``nu = 0.3`` would need ``k_s = -k_n / 6.5``: a
negative spring, unstable. A many-body volumetric term is the standard remedy; with it every
``-1 < nu < 1/2`` is representable with positive stiffnesses.

Notation
--------
Sphere ``i`` of the selection has the reference centre ``X_i`` (at build), the current
centre ``y_i``, a represented volume ``V_i`` [length^3] and the bond family
``B_i = {j : |X_j - X_i| <= BONDR}`` (minus bonds cut by the pre-crack). Per bond:
``xi = X_j - X_i`` (reference), ``Y = y_j - y_i`` (current), extension
``e = |Y| - |xi|`` [length], unit vector ``M = Y / |Y|``. ``D`` is 3, or 2 for ``dim=2``.
Influence function ``omega = 1`` (all bonds of the family weigh alike).

- weighted volume ``m_i = sum_j |xi|^2 V_j`` [length^5], at build (all bonds);
- moduli of sphere i's material (scaled): ``kappa_i = PBK_SF E / (3 (1 - 2 nu))`` (3D) or
  ``PBK_SF E / (2 (1 - nu))`` (plane stress, the 2D bulk modulus), ``mu_i = PBS_SF E / (2 (1 + nu))``;
- deviatoric coefficient ``a_i = c_D mu_i / m_i``, ``c_3 = 15``, ``c_2 = 8``.

Strain energy of sphere i (the continuum energy density times ``V_i``):

    W_i = V_i [ kappa_i theta_i^2 / 2  +  (a_i / 2) sum_j V_j (e^d_ij)^2 ]      [energy]
    e^d_ij = e_ij - theta_i |xi_ij| / D                         (deviatoric extension)

Dilatation ``theta_i`` is taken from the sphere's deformation gradient fitted to its intact
bonds (the shape-tensor estimate of correspondence models):

    K_i = sum_j V_j xi (x) xi,      F_i = (sum_j V_j Y (x) xi) K_i^-1,
    theta_i = (tr(F_i^T F_i) - D) / 2            (the trace of the Green strain; objective)

which is exact for any affine deformation even where the family is cut by a free surface.
(For ``dim=2`` the plane normal ``n_p`` is added to ``K_i`` with weight ``tr K_i / 2``, so
``F_i`` maps the plane and ``theta`` is the areal dilatation.) Where ``K_i`` is nearly
singular (fewer than ``D`` independent bond directions left), the plain peridynamic dilatation
``theta_i = (D / m_i) sum_j V_j |xi| e_ij`` is used instead.

Continuum equivalence. Under an affine strain ``eps`` and an isotropic family
(``sum V |xi|^2 n (x) n = (m / D) I``), ``theta = tr eps`` and
``e^d = |xi| n . dev(eps) . n``; the isotropic average ``<(n . A . n)^2> = 2 A:A / 15`` (3D),
``A:A / 4`` (2D) for a traceless ``A`` turns the deviatoric sum into ``mu dev(eps):dev(eps)``,
so ``W_i / V_i = kappa (tr eps)^2 / 2 + mu dev(eps):dev(eps)``: the isotropic solid with
bulk modulus ``kappa`` and shear modulus ``mu`` (for ``dim=2``: plane stress with ``E``,
``nu``). That is the mapping from (E, nu) to bond stiffness: volumetric bond stiffness
``kappa`` (shared by the family through ``theta``), deviatoric bond stiffness ``a_i V_i V_j``
[force/length] per bond. PBK_SF and PBS_SF scale ``kappa`` and ``mu``; the resulting solid
has ``E' = 9 kappa' mu' / (3 kappa' + mu')`` and ``nu' = (3 kappa' - 2 mu') / (6 kappa' + 2 mu')``.

Forces are the exact gradient of ``sum_i W_i`` (energy is conserved, momentum is conserved,
objective under rotation). With ``S_i = sum_j V_j |xi| e^d_ij`` and
``P_i = kappa_i theta_i - a_i S_i / D``, the force on i through bond j from ``W_i`` is

    h_ij = V_i [ a_i V_j e^d_ij M_ij + P_i g_ij ],    g_ij = d theta_i / d y_j = V_j F_i K_i^-1 xi_ij

(``g_ij = (D V_j |xi| / m_i) M_ij`` for the plain dilatation), ``-h_ij`` acts on j; the bond
carries ``h_ij - h_ji`` on i and the opposite on j. ``g`` is not along the bond: the bond
force is not purely central, but the set of forces has zero net torque (rotation invariance);
spheres take no torque from these bonds and spin freely.

Volumes. ``V_i = (4/3 pi r_i^3) / phi`` with ``phi`` the packing fraction of the selection,
measured between the outermost centres (Delaunay tetrahedra of the centres with edges up to
``max(BONDR, 3.6 r_mean)``, each vertex sphere counted with its solid angle). The assembly then
represents ``sum V_i``; pass ``volume=`` to :meth:`wdem.Scene.add_bonds` to fix the body's
volume instead (e.g. the mesh volume of a :func:`wdem.packing.fill` packing, which is less
dense at its walls). ``dim=2``: a monolayer of thickness ``h = 2 r_mean`` (the plate):
``V_i = (pi r_i^2 / phi_2) h`` with the areal packing fraction ``phi_2`` of the layer.
A quantity to report with results: the bulk density of the solid is ``sum m_i / sum V_i``,
so a bar's wave speed is ``sqrt(E / rho_bulk)``, not ``sqrt(E / rho)``.

Failure (FENRGK, FENRGS) as a critical bond energy
--------------------------------------------------
The energy a bond holds is the work done on it, accumulated every step (the energy-based
failure rule of Foster, Silling & Chen 2011 for peridynamic states):

    w^K_ij += f^K_ij . dY,     w^S_ij += f^S_ij . dY,     dY = (v_j - v_i) dt

with ``f^K`` the volumetric part of the bond's force on i (the ``kappa theta g`` terms) and
``f^S`` the deviatoric part (the ``a e^d M`` and ``-a S g / D`` terms), damping excluded. Because
the forces are the gradient of the total energy, these works partition ``sum W_i`` exactly among
the bonds (to the time-integration error): the energy a breaking bond releases is the energy the
bond was holding, and the released energies never exceed the work put in. A crack
of area ``A`` is crossed by ``N_A A`` bonds; for an isotropic family a bond of length ``l``
crosses a random plane through a unit volume with probability ``l <|cos|> = l / 2`` (2D:
``2 l / pi``), so sphere i's bonds cross unit crack area ``N_A,i = sum_j |xi| / (4 V_i)``
(2D: ``sum_j |xi| / (pi V_i)``) times. A bond holds the critical energies
``w_cK = FENRGK / N_A``, ``w_cS = FENRGS / N_A`` (``N_A`` the mean of its two spheres), and
breaks, once and for ever, when

    max(w^K, 0) / w_cK + w^S / w_cS >= 1        (the FENRGK term only for e > 0, theta_i + theta_j > 0)

(a term whose energy rate is 0 is left out; both 0: unbreakable). When every bond across the
crack breaks with its critical energy, the work per unit crack area is FENRGK if FENRGK =
FENRGS (the linear interaction then releases exactly ``w_c`` per bond), and between the two
rates otherwise; with FENRGS = 0 an opening bond breaks when its volumetric work reaches
``w_cK`` and releases its deviatoric work as well (more than FENRGK per area). The volumetric
work only opens bonds in tension; compression fails through the deviatoric (shear) work.
Equivalent critical stretch: a bond of length ``l`` holding ``(1/2) k (s l)^2`` breaks at
``s_c = sqrt(2 w_c / (k l^2))``, i.e. ``s_c ~ sqrt(G / (E l_eff))`` with ``l_eff`` of the order of
BONDR, as in bond-based peridynamics (Silling & Askari 2005). On a lattice a crack between two
lattice planes crosses fewer bonds than the isotropic ``N_A`` (simple cubic, BONDR 1.5 s: 5
instead of 5.74 per ``s^2``: 0.87 FENRGK per area). Broken bonds return the pair to ordinary
contact.

Damping (ALPHA): a dashpot along ``M`` on each bond, ``c = 2 ALPHA sqrt(m* k)``, with the bond's
axial stiffness ``k = V_i V_j (a_i + a_j + D^2 |xi|^2 (kappa_i V_i / m_i^2 + kappa_j V_j / m_j^2))``
and ``m*`` the pair's reduced mass.

Limits
------
- Poisson's ratio: the formulation is exact for ``-1 < nu < 1/2``; wdem accepts
  ``-0.5 <= nu <= 0.45``, the range verified (lattice and random packings). Towards 1/2
  ``kappa / mu = 2 (1 + nu) / (3 (1 - 2 nu))`` grows without bound: the stable time step
  shrinks like ``sqrt(mu / kappa)`` and coarse packings lock (nu 0.45: ``kappa = 9.7 mu``).
- Surface effects: the fitted dilatation is exact at free surfaces, the deviatoric term is
  right only on average there (the cut family is anisotropic), so a free surface is slightly
  stiff. Measured on a simple cubic lattice with BONDR = 1.5 spacings (18 neighbours):
  a 10 x 10 bar is 2.5% too stiff in tension (6 x 6: 5%), nu within 0.003.
- BONDR relative to the spacing ``s`` (simple cubic lattice; random dense packings with
  the mean centre spacing ``s = 2 r``): BONDR < s: no bonds (error). s <= BONDR < 1.3 s: the
  nearest shell only; random packings are then 20% too soft (non-affine relaxation of a
  sparse network), the simple cubic lattice is not even rigid in shear. BONDR = 1.5 s
  (random: ~12 bonds per sphere): E within 1% in the bulk of a random packing, nu 0.01-0.02 low.
  BONDR = 2 s (~30 bonds): the surface layer thickens (stiffer thin bodies, +8% at 8 spheres
  across). The fracture energy calibration (``N_A``) assumes the isotropic family; cracks
  localise to the scale of BONDR.
- Simple cubic with BONDR in [sqrt(2) s, sqrt(3) s) is an isotropic, affine lattice for this
  model: E and nu are exact in its interior. The FCC nearest-neighbour lattice is not: its
  fourth bond moment has cubic symmetry, so the deviatoric response (E along [100] against
  [111]) depends on the direction.
- Strains are small-strain accurate (linear elasticity); large rotations are handled
  exactly (all measures are objective).
- Precision: strains come from positions, so in float32 a strain is resolved to about
  ``1e-7 |x| / s`` (``|x|`` the size of the coordinates): use float64 for quasi-static
  problems with small strains (a concrete beam sagging under its own weight strains by 1e-8).

Measured (``tests/test_bonds.py``): bar tension E +3.5%, nu -0.005 (simple cubic 8 x 8 x 20),
E +0.2%, nu -0.01 (random dense packing, ~12 bonds per sphere, body volume given); bar wave
speed +2.3% (6 x 6 section); beam on two supports (Fig. 14) 1.31, 1.10, 1.04, 0.997 times
Timoshenko's deflection at 2, 3, 4, 6 spheres per section edge; separation work 0.90 FENRGK
(simple cubic) and 1.17 FENRGK (random packing).
"""


import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import warp as wp

from ..neighbors import Status
from ..particles import ParticleTypes

__all__ = ["ElasticGroup", "plan_elastic", "make_elastic_kernels", "NU_RANGE"]

log = logging.getLogger("wdem")

#: Poisson's ratios accepted by :class:`wdem.ElasticBond` (the verified range, see module doc).
NU_RANGE = (-0.5, 0.45)
_SHAPE_TOL = 1.0e-3  # det(K) / (tr K / 3)^3 below which the plain dilatation is used


@dataclass
class ElasticGroup:
    """Host-side result of bond creation for all ``ElasticBond`` definitions of a scene.

    Per-sphere arrays have one entry per sphere of the scene (zero outside the selections);
    per-bond arrays one per bond, ``pairs[k] = (a, b)`` with ``a < b``.
    """

    pairs: np.ndarray  # (B, 2) int64
    x0: np.ndarray  # (n, 3) reference centres
    vol: np.ndarray  # (n,) represented volume V_i
    m: np.ndarray  # (n,) weighted volume m_i
    kappa: np.ndarray  # (n,) scaled bulk modulus
    alpha: np.ndarray  # (n,) deviatoric coefficient a_i
    dref: np.ndarray  # (n,) D (2 or 3), 0 outside
    nplane: np.ndarray  # (n, 3) plane normal (dim = 2), zero for dim = 3
    damp: np.ndarray  # (B,) dashpot coefficient
    wck: np.ndarray  # (B,) critical volumetric energy (0: off)
    wcs: np.ndarray  # (B,) critical deviatoric energy (0: off)
    lam: np.ndarray  # (n,) Gershgorin bound of the squared frequency per sphere [1/time^2]

    @property
    def count(self) -> int:
        return int(self.pairs.shape[0])


# ----------------------------------------------------------------------------- creation (host)
def _selection_mesh_phi(x: np.ndarray, r: np.ndarray, dim: int, cut: float, basis: np.ndarray | None) -> float:
    """Packing fraction between the outermost centres (see the module doc)."""
    from scipy.spatial import Delaunay, QhullError

    pts = x if dim == 3 else x @ basis.T  # in-plane coordinates for dim = 2
    try:
        tri = Delaunay(pts, qhull_options="QJ")
    except (QhullError, ValueError) as exc:
        raise ValueError(
            f"add_bonds: could not measure the packing fraction of the {len(x)} selected spheres ({exc}); "
            + ("they may be (nearly) coplanar: use dim=2 for a single layer, or " if dim == 3 else "")
            + "pass volume= (the volume of the body they represent [length^3])"
        ) from None
    s = tri.simplices
    p = pts[s]  # (T, D+1, D)
    edges = [(a, b) for a in range(dim + 1) for b in range(a + 1, dim + 1)]
    longest = np.max([np.linalg.norm(p[:, a] - p[:, b], axis=1) for a, b in edges], axis=0)
    keep = longest <= cut
    p, s = p[keep], s[keep]
    if len(s) == 0:
        raise ValueError("add_bonds: the selected spheres span no volume (no Delaunay cell with edges within "
                         f"{cut:.4g}); pass volume= (the volume of the body they represent [length^3])")
    if dim == 3:
        a, b, c, d = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
        vol = np.abs(np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)) / 6.0
        solid = 0.0
        for k in range(4):
            o = p[:, k]
            q = [p[:, m] - o for m in range(4) if m != k]
            n1, n2, n3 = (np.linalg.norm(v, axis=1) for v in q)
            num = np.abs(np.einsum("ij,ij->i", q[0], np.cross(q[1], q[2])))
            den = (n1 * n2 * n3 + np.einsum("ij,ij->i", q[0], q[1]) * n3 + np.einsum("ij,ij->i", q[0], q[2]) * n2
                   + np.einsum("ij,ij->i", q[1], q[2]) * n1)
            omega = 2.0 * np.arctan2(num, den)
            omega = np.where(omega < 0.0, omega + 2.0 * np.pi, omega)
            solid = solid + omega / (4.0 * np.pi) * (4.0 / 3.0 * np.pi * r[s[:, k]] ** 3)
        return float(np.sum(solid) / np.sum(vol))
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    covered = 0.0
    for k in range(3):
        o = p[:, k]
        u, v = [p[:, m] - o for m in range(3) if m != k]
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)),
                                -1.0, 1.0))
        covered = covered + ang / (2.0 * np.pi) * np.pi * r[s[:, k]] ** 2
    return float(np.sum(covered) / np.sum(area))


def _plane(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best-fit plane of a monolayer: (normal, 2 x 3 in-plane basis); error if not planar."""
    c = x - x.mean(axis=0)
    _, sv, vt = np.linalg.svd(c, full_matrices=False)
    if len(x) < 3 or sv[1] <= 0.0:
        raise ValueError("add_bonds(dim=2): the selected spheres must span a plane (at least 3, not collinear)")
    normal = vt[2]
    dev = float(np.abs(c @ normal).max())
    ext = float(np.ptp(c @ vt[0]))
    if dev > 1e-6 * max(ext, 1e-300):
        raise ValueError(
            f"add_bonds(dim=2) models a plane-stress plate: the selected spheres must lie in one plane (a monolayer), "
            f"but their centres deviate from the best-fit plane by up to {dev:.4g}; use dim=3 for a solid body"
        )
    return normal, vt[:2]


def _segments_cross(p0: np.ndarray, p1: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mask of segments p0 -> p1 that intersect a triangle of the shell (Moller-Trumbore,
    pre-filtered by bounding spheres)."""
    from scipy.spatial import cKDTree

    hit = np.zeros(len(p0), dtype=bool)
    if len(p0) == 0:
        return hit
    tri = verts[faces]
    centre = tri.mean(axis=1)
    rad = np.linalg.norm(tri - centre[:, None, :], axis=2).max(axis=1)
    mid = 0.5 * (p0 + p1)
    half = 0.5 * float(np.linalg.norm(p1 - p0, axis=1).max())
    tree = cKDTree(mid)
    eps = 1e-12
    for t in range(len(faces)):
        cand = np.asarray(tree.query_ball_point(centre[t], rad[t] + half), dtype=np.int64)
        if cand.size == 0:
            continue
        v0, v1, v2 = tri[t]
        e1, e2 = v1 - v0, v2 - v0
        o = p0[cand]
        d = p1[cand] - o
        h = np.cross(d, e2)
        a = h @ e1
        ok = np.abs(a) > eps * (np.linalg.norm(e1) * np.linalg.norm(e2) * np.linalg.norm(d, axis=1))
        f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
        s = o - v0
        u = f * np.einsum("ij,ij->i", s, h)
        q = np.cross(s, e1)
        v = f * np.einsum("ij,ij->i", d, q)
        tt = f * (q @ e2)
        inside = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (tt >= 0.0) & (tt <= 1.0)
        hit[cand[inside]] = True
    return hit


def plan_elastic(defs, spheres: dict, materials) -> ElasticGroup | None:
    """Create the BDFORM = 2 bonds of ``defs`` (a list of ``(ids, ElasticBond, dim, volume)``)."""
    from scipy.spatial import cKDTree

    if not defs:
        return None
    x = spheres["position"]
    r = spheres["radius"]
    mass = spheres["mass"]
    fixed = spheres["fixed"]
    mat = spheres["material"]
    n = x.shape[0]
    vol = np.zeros(n)
    kappa = np.zeros(n)
    mu = np.zeros(n)
    dref = np.zeros(n)
    nplane = np.zeros((n, 3))
    member = np.full(n, -1, dtype=np.int64)
    pairs_all, gk_all, gs_all, ratio_all = [], [], [], []
    for g, (ids, model, dim, volume) in enumerate(defs):
        clash = ids[member[ids] >= 0]
        if clash.size:
            raise ValueError(
                f"add_bonds: sphere {int(clash[0])} is selected by two ElasticBond definitions (#{member[clash[0]]} and "
                f"#{g}); a sphere belongs to one elastic solid: make the selections disjoint"
            )
        member[ids] = g
        for mi in np.unique(mat[ids]):
            nu = materials[int(mi)].poisson_ratio
            if not NU_RANGE[0] <= nu <= NU_RANGE[1]:
                raise ValueError(
                    f"ElasticBond: material {materials[int(mi)].name or int(mi)} has poisson_ratio {nu:g}, outside the "
                    f"range {NU_RANGE[0]:g} <= nu <= {NU_RANGE[1]:g} the elastic bond model supports (towards 0.5 the "
                    "volumetric stiffness diverges and coarse packings lock); use a Poisson's ratio in that range"
                )
        xs, rs = x[ids], r[ids]
        if len(ids) < 2:
            raise ValueError(f"add_bonds: ElasticBond needs at least 2 selected spheres, got {len(ids)}")
        tree = cKDTree(xs)
        dist_nn, _ = tree.query(xs, k=2)
        nn = dist_nn[:, 1]
        loc = tree.query_pairs(model.bondr, output_type="ndarray").astype(np.int64)
        if len(loc) == 0:
            raise ValueError(
                f"ElasticBond(bondr={model.bondr:g}): no two selected spheres have centres within bondr; the nearest-"
                f"neighbour centre distance is {nn.min():.4g} (median {np.median(nn):.4g}). BONDR is an absolute centre "
                f"distance: use about 1.5 x the spacing, e.g. bondr={1.5 * np.median(nn):.4g}"
            )
        pa, pb = ids[loc[:, 0]], ids[loc[:, 1]]
        if model.precrack is not None:
            cut = _segments_cross(x[pa], x[pb], *model.precrack)
            log.info("wdem: pre-crack removes %d of %d elastic bonds", int(cut.sum()), len(pa))
            pa, pb = pa[~cut], pb[~cut]
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        pairs = np.stack([lo, hi], axis=1)
        deg = np.bincount(pairs.ravel(), minlength=n)[ids]
        few = int(np.sum(deg < dim + 1))
        if few > 0.05 * len(ids):
            log.warning(
                "wdem: ElasticBond(bondr=%g): %d of %d spheres have fewer than %d bonds; the solid may be floppy "
                "(BONDR is close to the nearest-neighbour distance, median %.4g): use about 1.5 x the spacing",
                model.bondr, few, len(ids), dim + 1, float(np.median(nn)))
        # represented volumes
        if dim == 2:
            normal, basis = _plane(xs)
            h = 2.0 * float(rs.mean())
            nplane[ids] = normal
        else:
            basis = None
        if volume is None:
            phi = _selection_mesh_phi(xs, rs, dim, max(model.bondr, 3.6 * float(rs.mean())), basis)
            v_i = (4.0 / 3.0 * math.pi * rs**3 / phi) if dim == 3 else (math.pi * rs**2 / phi) * h
        else:
            base = (4.0 / 3.0 * math.pi * rs**3) if dim == 3 else math.pi * rs**2
            v_i = base * (float(volume) / float(base.sum()))
        vol[ids] = v_i
        dref[ids] = dim
        for mi in np.unique(mat[ids]):
            sel = ids[mat[ids] == mi]
            e_mod, nu = materials[int(mi)].youngs_modulus, materials[int(mi)].poisson_ratio
            k_d = e_mod / (3.0 * (1.0 - 2.0 * nu)) if dim == 3 else e_mod / (2.0 * (1.0 - nu))
            kappa[sel] = model.pbk_sf * k_d
            mu[sel] = model.pbs_sf * e_mod / (2.0 * (1.0 + nu))
        pairs_all.append(pairs)
        gk_all.append(np.full(len(pairs), model.fenrgk))
        gs_all.append(np.full(len(pairs), model.fenrgs))
        ratio_all.append(np.full(len(pairs), model.alpha))
    pairs = np.concatenate(pairs_all)
    gk = np.concatenate(gk_all)
    gs = np.concatenate(gs_all)
    dmp_ratio = np.concatenate(ratio_all)
    a, b = pairs[:, 0], pairs[:, 1]
    xi = x[b] - x[a]
    length = np.linalg.norm(xi, axis=1)
    m = np.bincount(a, length**2 * vol[b], minlength=n) + np.bincount(b, length**2 * vol[a], minlength=n)
    safe_m = np.where(m > 0.0, m, 1.0)
    c_d = np.where(dref == 3, 15.0, 8.0)
    alpha = np.where(m > 0.0, c_d * mu / safe_m, 0.0)
    # bond crossings per unit crack area and the critical energies
    isotropic = np.where(dref == 3, 0.25, 1.0 / math.pi)
    lsum = np.bincount(a, length, minlength=n) + np.bincount(b, length, minlength=n)
    n_a = np.where(vol > 0.0, isotropic * lsum / np.where(vol > 0.0, vol, 1.0), 0.0)
    n_bond = 0.5 * (n_a[a] + n_a[b])
    wck = np.where(gk > 0.0, gk / n_bond, 0.0)
    wcs = np.where(gs > 0.0, gs / n_bond, 0.0)
    # axial stiffness, damping
    d_a, d_b = dref[a], dref[b]
    k_ax = vol[a] * vol[b] * (alpha[a] + alpha[b] + length**2 * (
        d_a**2 * kappa[a] * vol[a] / safe_m[a] ** 2 + d_b**2 * kappa[b] * vol[b] / safe_m[b] ** 2))
    inv_m = np.where(fixed, 0.0, 1.0 / mass)
    inv_sum = inv_m[a] + inv_m[b]
    m_red = np.where(inv_sum > 0.0, 1.0 / np.where(inv_sum > 0.0, inv_sum, 1.0), 0.0)
    damp = 2.0 * dmp_ratio * np.sqrt(m_red * k_ax)
    lam = _frequency_bound(x, pairs, vol, m, kappa, alpha, dref, nplane, mass, fixed, k_ax)
    return ElasticGroup(pairs=pairs, x0=x.copy(), vol=vol, m=m, kappa=kappa, alpha=alpha, dref=dref, nplane=nplane,
                        damp=damp, wck=wck, wcs=wcs, lam=lam)


def _frequency_bound(x, pairs, vol, m, kappa, alpha, dref, nplane, mass, fixed, k_ax) -> np.ndarray:
    """Block-Gershgorin bound of the squared angular frequencies of the linearised bond system,
    per sphere: the deviatoric part as springs of stiffness ``2 a_i V_i V_j`` (each side, the
    factor 2 bounds the coupling through theta), the volumetric part as the rank-one terms
    ``(kappa_k + 2 a_k m_k / D^2) V_k grad(theta_k) grad(theta_k)^T`` (plain dilatation gradients)."""
    n = x.shape[0]
    a, b = pairs[:, 0], pairs[:, 1]
    length = np.linalg.norm(x[b] - x[a], axis=1)
    free = ~fixed
    sq = np.where(free, np.sqrt(mass), np.inf)  # fixed spheres: infinite mass
    lam = np.zeros(n)
    # deviatoric springs: row p gets k/m_p + k/sqrt(m_p m_q)
    k_dev = 2.0 * vol[a] * vol[b] * (alpha[a] + alpha[b])
    for p_, q_ in ((a, b), (b, a)):
        lam += np.bincount(p_, k_dev * (1.0 / sq[p_] ** 2 + 1.0 / (sq[p_] * sq[q_])), minlength=n)
    # volumetric rank-one terms: |g_kj| = D V_j |xi| / m_k; the self entry is bounded by the sum
    safe_m = np.where(m > 0.0, m, 1.0)
    coef = (kappa + 2.0 * alpha * m / np.where(dref > 0, dref, 1.0) ** 2) * vol
    g_ab = dref[a] * vol[b] * length / safe_m[a]  # entry of grad(theta_a) on b
    g_ba = dref[b] * vol[a] * length / safe_m[b]
    gsum = np.bincount(a, g_ab, minlength=n) + np.bincount(b, g_ba, minlength=n)  # |self entry| <= gsum
    s = gsum / sq + np.bincount(a, g_ab / sq[b], minlength=n) + np.bincount(b, g_ba / sq[a], minlength=n)
    lam += coef * gsum / sq * s  # self entries (p = k)
    lam += np.bincount(b, coef[a] * g_ab / sq[b] * s[a], minlength=n)
    lam += np.bincount(a, coef[b] * g_ba / sq[a] * s[b], minlength=n)
    return np.where(free, lam, 0.0)


# ------------------------------------------------------------------------------------ kernels
@lru_cache(maxsize=None)
def elastic_types(F):
    """Warp structs of the elastic bonds for scalar type ``F``."""
    V = wp.types.vector(3, F)
    M = wp.types.matrix((3, 3), F)

    @wp.struct
    class EPart:
        x0: V  # reference centre
        vol: F  # represented volume V_i
        m: F  # weighted volume m_i
        kappa: F
        alpha: F  # deviatoric coefficient a_i
        dref: F  # D (0: not in an elastic solid)
        nplane: V  # plane normal (dim = 2)

    @wp.struct
    class EState:
        b: M  # F_i K_i^-1
        theta: F
        pd: F  # -a S / D (the deviatoric energy's theta derivative)
        shape: wp.int32  # 1: fitted dilatation, 0: plain

    @wp.struct
    class EBond:
        a: wp.int32
        b: wp.int32
        damp: F
        wck: F
        wcs: F
        wk: F  # volumetric work done on the bond
        ws: F  # deviatoric work done on the bond
        w_break: F  # energy of the bond when it broke (output)
        force: F  # axial force of the last step, tension > 0 (output)

    return SimpleNamespace(EPart=EPart, EState=EState, EBond=EBond, V=V, M=M)


@lru_cache(maxsize=None)
def make_elastic_kernels(types: ParticleTypes):
    """``particles`` (per sphere: dilatation and the force coefficients) and ``bonds``
    (per bond: force, damping, failure) for one precision."""
    F = types.F
    V = types.V
    State = types.State
    et = elastic_types(F)
    EPart, EState, EBond, M = et.EPart, et.EState, et.EBond, et.M
    zero = F(0.0)
    half = F(0.5)
    shape_tol = F(_SHAPE_TOL)

    @wp.kernel(module="unique", enable_backward=False)
    def particles(
        src: wp.array(dtype=State),
        part: wp.array(dtype=EPart),
        row_off: wp.array(dtype=wp.int32),
        row_cnt: wp.array(dtype=wp.int32),
        row_j: wp.array(dtype=wp.int32),
        row_bond: wp.array(dtype=wp.int32),
        broken: wp.array(dtype=wp.int32),
        first: int,
        status: wp.array(dtype=wp.int32),
        est: wp.array(dtype=EState),
    ):
        i = wp.tid()
        if status[Status.HALT] != 0:
            return
        pi = part[i]
        if pi.dref == zero:
            return
        xi_i = src[i].x
        kk = M()
        nn = M()
        lsum = zero
        start = row_off[i]
        for k in range(start, start + row_cnt[i]):
            g = row_bond[k]
            if g < first or broken[g] != 0:
                continue
            j = row_j[k]
            pj = part[j]
            xi = pj.x0 - pi.x0
            y = src[j].x - xi_i
            ln = wp.length(xi)
            kk += pj.vol * wp.outer(xi, xi)
            nn += pj.vol * wp.outer(y, xi)
            lsum += pj.vol * ln * (wp.length(y) - ln)
        tr = wp.trace(kk)
        if pi.dref < F(2.5):
            kk += (half * tr) * wp.outer(pi.nplane, pi.nplane)
            tr = tr + half * tr
        s = EState()
        ref = tr / F(3.0)
        theta = zero
        full_rank = False
        kinv_n = M()
        inv_ref = zero
        if tr > zero:
            # scaled to O(1) first: K ~ V r^2 ~ r^5, so det K ~ r^15 leaves float32's range at
            # millimetre radii in SI units (1e-45)
            inv_ref = F(1.0) / ref
            kn = kk * inv_ref
            if wp.determinant(kn) > shape_tol:
                full_rank = True
                kinv_n = wp.inverse(kn)  # = ref K^-1
        if full_rank:
            fg = (nn * inv_ref) * kinv_n  # N K^-1
            theta = half * (wp.trace(wp.transpose(fg) * fg) - pi.dref)
            s.b = (fg * kinv_n) * inv_ref  # N K^-1 K^-1
            s.shape = 1
        else:
            if pi.m > zero:
                theta = pi.dref * lsum / pi.m
            s.shape = 0
        ssum = zero
        for k in range(start, start + row_cnt[i]):
            g = row_bond[k]
            if g < first or broken[g] != 0:
                continue
            j = row_j[k]
            pj = part[j]
            ln = wp.length(pj.x0 - pi.x0)
            e = wp.length(src[j].x - xi_i) - ln
            ssum += pj.vol * ln * (e - theta * ln / pi.dref)
        s.theta = theta
        s.pd = -pi.alpha * ssum / pi.dref
        est[i] = s

    @wp.func
    def grad_theta(s: EState, p: EPart, xi: V, mdir: V, vol_other: F):
        """d theta_i / d y_j for the bond with reference vector xi (from i) and current direction mdir."""
        g = V(zero, zero, zero)
        if s.shape == 1:
            g = vol_other * (s.b * xi)
        elif p.m > zero:
            g = (p.dref * vol_other * wp.length(xi) / p.m) * mdir
        return g

    @wp.kernel(module="unique", enable_backward=False)
    def bonds(
        src: wp.array(dtype=State),
        part: wp.array(dtype=EPart),
        est: wp.array(dtype=EState),
        eb: wp.array(dtype=EBond),
        first: int,
        broken: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
        dt: F,
        bf: wp.array(dtype=V),
    ):
        k = wp.tid()
        g = first + k
        if status[Status.HALT] != 0:
            return
        if broken[g] != 0:
            bf[g] = V(zero, zero, zero)
            return
        bd = eb[k]
        a = bd.a
        b = bd.b
        sa = src[a]
        sb = src[b]
        pa = part[a]
        pb = part[b]
        ta = est[a]
        tb = est[b]
        y = sb.x - sa.x
        ly = wp.length(y)
        mdir = y / ly
        xi = pb.x0 - pa.x0
        ln = wp.length(xi)
        e = ly - ln
        eda = e - ta.theta * ln / pa.dref
        edb = e - tb.theta * ln / pb.dref
        ga = grad_theta(ta, pa, xi, mdir, pb.vol)
        gb = grad_theta(tb, pb, -xi, -mdir, pa.vol)
        # force on a: from W_a through this bond, minus the force on b from W_b
        fk = (pa.vol * pa.kappa * ta.theta) * ga - (pb.vol * pb.kappa * tb.theta) * gb
        fd = (pa.vol * (pa.alpha * pb.vol * eda * mdir + ta.pd * ga)
              - pb.vol * (pb.alpha * pa.vol * edb * (-mdir) + tb.pd * gb))
        dv = sb.v - sa.v
        fa = fk + fd + (bd.damp * wp.dot(dv, mdir)) * mdir
        # the work done on the bond over the last step (elastic forces), and the failure rule
        wk = bd.wk + wp.dot(fk, dv) * dt
        ws = bd.ws + wp.dot(fd, dv) * dt
        eb[k].wk = wk
        eb[k].ws = ws
        crit = zero
        if bd.wck > zero and e > zero and ta.theta + tb.theta > zero and wk > zero:
            crit += wk / bd.wck
        if bd.wcs > zero and ws > zero:
            crit += ws / bd.wcs
        if crit >= F(1.0):
            broken[g] = 1
            status[Status.REBUILD] = 1
            eb[k].w_break = wp.max(wk, zero) + ws
            eb[k].force = zero
            bf[g] = V(zero, zero, zero)
            return
        eb[k].force = wp.dot(fa, mdir)
        bf[g] = fa

    return SimpleNamespace(particles=particles, bonds=bonds, types=et)
