r"""Macroscopic measures of a packing or flow, from the contact network (:mod:`wdem.analysis.contacts`).

- **Coordination number** ``Z = 2 C / N`` (C sphere-sphere contacts, N spheres), and its
  distribution over the spheres. Wall contacts count for the sphere (``walls=True``) or not.
  The *mechanical* coordination number leaves out rattlers, spheres with fewer than two contacts
  that carry no load (Thornton 2000), ``Z_m = (2 C - N_1) / (N - N_0 - N_1)``.
- **Force distribution** ``P(f / <f>)``: the probability density of the normal contact force
  normalised by its mean (Radjai et al. 1996; Mueth, Jaeger and Nagel 1998): in a static packing
  it is about exponential above the mean and flat to slightly falling below it.
- **Wall pressure profile**: the normal (and shear) traction on a plane or mesh wall, binned
  along a direction (depth below the fill's surface in a silo).
- **Janssen** (1895): in a silo of hydraulic radius ``R_h = A / P`` (area over perimeter of the
  cross-section; ``D / 4`` for a circle of diameter D, ``a / 4`` for an a x a square), a fill of
  bulk density ``rho_b`` with wall friction ``mu_w`` and a ratio ``K`` of horizontal to vertical
  stress carries the vertical stress
  ``sigma_v(z) = rho_b g R_h / (mu_w K) (1 - exp(-z / lambda))``, ``lambda = R_h / (mu_w K)``,
  and the wall pressure ``p_w = K sigma_v`` saturates at ``p_inf = rho_b g R_h / mu_w`` with
  depth ``z``. :func:`fit_janssen` fits ``p_inf`` and ``lambda`` to a measured profile and reports
  ``mu_w = rho_b g R_h / p_inf`` and ``K = R_h / (mu_w lambda)``.
"""

from dataclasses import dataclass

import numpy as np

from .contacts import ContactNetwork, plane_code, wall_code

__all__ = ["Coordination", "coordination_number", "force_distribution", "WallProfile", "wall_pressure_profile",
           "JanssenFit", "fit_janssen", "janssen_pressure"]


@dataclass
class Coordination:
    """Coordination of a packing (:func:`coordination_number`).

    Attributes:
        mean: mean contacts per sphere ``Z`` [-].
        mechanical: ``Z_m``, rattlers (fewer than two contacts) left out [-].
        per_sphere: (N,) contacts of each sphere (by id).
        histogram: (k_max + 1,) number of spheres with 0, 1, ... contacts.
        rattlers: spheres with fewer than two contacts.
    """

    mean: float
    mechanical: float
    per_sphere: np.ndarray
    histogram: np.ndarray
    rattlers: int


def coordination_number(contacts: ContactNetwork, n: int, *, walls: bool = False, spheres=None) -> Coordination:
    """Coordination of ``n`` spheres (ids ``0 .. n-1``) from their contact network.

    Args:
        contacts: :meth:`wdem.Simulation.contacts`.
        n: number of spheres (ids below it).
        walls: count wall contacts too.
        spheres: optional ids or bool mask of the spheres to average over (e.g. away from the
            walls); the contacts of all spheres count.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"coordination_number: n must be >= 1, got {n}")
    pair = contacts.j >= 0
    per = np.bincount(contacts.i[pair], minlength=n) + np.bincount(contacts.j[pair], minlength=n)
    if walls:
        per = per + np.bincount(contacts.i[~pair], minlength=n)
    per = per[:n]
    sel = per if spheres is None else per[np.asarray(spheres)]
    hist = np.bincount(sel)
    n0, n1 = int(np.sum(sel == 0)), int(np.sum(sel == 1))
    rest = sel.size - n0 - n1
    mech = float((sel.sum() - n1) / rest) if rest > 0 else float("nan")
    return Coordination(float(sel.mean()), mech, per, hist, n0 + n1)


def force_distribution(contacts: ContactNetwork, bins=30, *, walls: bool = False, range_max: float = 5.0):
    """The probability density ``P(f / <f>)`` of the normal force of the repulsive contacts.

    Args:
        contacts: the network.
        bins: number of bins (or bin edges in units of ``<f>``) over ``[0, range_max]``.
        walls: include the wall contacts.
        range_max: the largest ``f / <f>`` binned.

    Returns:
        ``(centres, density, mean_force)``: bin centres of ``f / <f>`` [-], the density [-]
        (it integrates to the fraction of contacts below ``range_max``), ``<f>`` [force].
    """
    keep = (contacts.j >= 0) | walls
    keep = keep & ~contacts.bonded
    fn = contacts.fn[keep]
    fn = fn[fn > 0.0]
    if fn.size == 0:
        raise ValueError("force_distribution: no repulsive contacts")
    mean = float(fn.mean())
    x = fn / mean
    edges = np.linspace(0.0, range_max, int(bins) + 1) if np.ndim(bins) == 0 else np.asarray(bins, float)
    counts, edges = np.histogram(x, bins=edges)
    density = counts / (x.size * np.diff(edges))
    return 0.5 * (edges[1:] + edges[:-1]), density, mean


@dataclass
class WallProfile:
    """Traction on a plane wall binned along a direction (:func:`wall_pressure_profile`).

    Attributes:
        position: (B,) bin centres along ``axis`` [length] (depth below ``top`` when given).
        pressure: (B,) normal traction, compression positive [force/length^2].
        shear: (B,) traction along ``axis`` (the component of the friction force) [force/length^2].
        force: (B,) normal force per bin [force].
        contacts: (B,) contacts per bin.
    """

    position: np.ndarray
    pressure: np.ndarray
    shear: np.ndarray
    force: np.ndarray
    contacts: np.ndarray


def wall_pressure_profile(contacts: ContactNetwork, plane: "int | None", axis, width: float, edges, *,
                          top: "float | None" = None, wall: "int | None" = None) -> WallProfile:
    """Normal pressure and shear traction on a wall as a function of position.

    Args:
        contacts: the network.
        plane: the plane's index (order of :meth:`wdem.Scene.add_plane`), or None with ``wall``.
        axis: direction along the wall (a unit 3-vector, or 0, 1, 2 for x, y, z).
        width: the wall's extent across ``axis`` [length] (bin area = width x bin height; the
            perimeter for a cylindrical mesh wall along ``axis``).
        edges: bin edges along ``axis`` [length] (depth below ``top`` when ``top`` is given).
        top: the fill's surface coordinate along ``axis`` [length]: positions become depths
            ``top - x . axis``.
        wall: instead of a plane, mesh wall or beam set ``wall`` (the index of
            :meth:`wdem.Simulation.wall_load`); the traction is the contacts' normal force
            ``force_n . normal`` per bin area, whatever the wall's local orientation.
    """
    if np.ndim(axis) == 0:
        e = np.zeros(3)
        e[int(axis)] = 1.0
    else:
        e = np.asarray(axis, dtype=np.float64)
        e = e / np.linalg.norm(e)
    if not width > 0.0:
        raise ValueError(f"wall_pressure_profile: width must be > 0 [length], got {width!r}")
    if (plane is None) == (wall is None):
        raise ValueError("wall_pressure_profile: give a plane index or wall= (a mesh wall), not both or neither")
    code = plane_code(int(plane)) if wall is None else wall_code(int(wall), contacts.n_planes)
    c = contacts.select((contacts.j == code) & ~contacts.bonded)
    s = c.point @ e
    if top is not None:
        s = float(top) - s
    edges = np.asarray(edges, dtype=np.float64)
    fn = c.fn
    ft = c.force_t @ e
    force, _ = np.histogram(s, bins=edges, weights=fn)
    shear, _ = np.histogram(s, bins=edges, weights=ft)
    count, _ = np.histogram(s, bins=edges)
    area = float(width) * np.diff(edges)
    return WallProfile(0.5 * (edges[1:] + edges[:-1]), force / area, shear / area, force, count)


def janssen_pressure(depth, p_inf: float, length: float) -> np.ndarray:
    """Janssen's wall pressure ``p_inf (1 - exp(-z / lambda))`` [force/length^2] at depths ``z`` [length]."""
    return p_inf * (1.0 - np.exp(-np.asarray(depth, dtype=np.float64) / length))


@dataclass
class JanssenFit:
    """Janssen's (1895) law fitted to a wall pressure profile (:func:`fit_janssen`).

    Attributes:
        p_inf: saturation pressure [force/length^2].
        length: decay length ``lambda = R_h / (mu_w K)`` [length].
        wall_friction: ``mu_w = rho_b g R_h / p_inf`` [-] (the mobilised wall friction).
        k: Janssen's stress ratio ``K = R_h / (mu_w lambda)`` [-].
        rms: root-mean-square residual of the fit relative to ``p_inf`` [-].
    """

    p_inf: float
    length: float
    wall_friction: float
    k: float
    rms: float


def fit_janssen(depth, pressure, *, bulk_density: float, gravity: float, hydraulic_radius: float,
                weights=None) -> JanssenFit:
    """Fit Janssen's ``p_w(z) = p_inf (1 - exp(-z / lambda))`` by least squares.

    Args:
        depth: (B,) depths below the fill's surface [length].
        pressure: (B,) wall pressures [force/length^2].
        bulk_density: ``rho_b`` of the fill [mass/length^3] (mass over filled volume).
        gravity: ``|g|`` [length/time^2].
        hydraulic_radius: ``R_h = A / P`` of the silo's cross-section [length].
        weights: optional (B,) weights of the points.
    """
    from scipy.optimize import curve_fit

    z = np.asarray(depth, dtype=np.float64)
    p = np.asarray(pressure, dtype=np.float64)
    ok = np.isfinite(z) & np.isfinite(p)
    z, p = z[ok], p[ok]
    if z.size < 3:
        raise ValueError("fit_janssen: need at least three finite (depth, pressure) points")
    sigma = None
    if weights is not None:
        wts = np.asarray(weights, dtype=np.float64)[ok]
        sigma = 1.0 / np.sqrt(np.maximum(wts, 1e-300))
    p0 = (max(float(p.max()), 1e-300), max(float(z.max()) / 2.0, 1e-300))
    (p_inf, lam), _ = curve_fit(janssen_pressure, z, p, p0=p0, sigma=sigma, maxfev=20000)
    mu = bulk_density * gravity * hydraulic_radius / p_inf
    k = hydraulic_radius / (mu * lam)
    rms = float(np.sqrt(np.mean((janssen_pressure(z, p_inf, lam) - p) ** 2)) / p_inf)
    return JanssenFit(float(p_inf), float(lam), float(mu), float(k), rms)

