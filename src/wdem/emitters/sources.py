"""Scene description of particle sources and active regions, pure Python.

- :class:`Injection` mirrors ``*DEFINE_DE_INJECTION``: a rectangle (centre, lengths,
  orientation) that emits spheres of radii in [RMIN, RMAX] at a mass flow rate RMASS with
  an initial velocity, from TBEG to TEND.
- :class:`ActiveRegion` mirrors ``*DEFINE_DE_ACTIVE_REGION``: a box with margins outside
  which spheres are deleted (their slot reused) or frozen.

The device side is :mod:`wdem.emitters.pool`; the algorithm is described in
:mod:`wdem.emitters.kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..materials import Material

__all__ = ["Injection", "ActiveRegion"]

CELL_PITCH = 2.1  # injection cells are CELL_PITCH x RMAX apart (spheres of one batch never touch)
MAX_CELLS = 1 << 24  # cells of one source (one sphere each per batch): beyond, the sizes are surely a unit slip


def _vec(name: str, value, n: int = 3) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected {n} finite numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}")
    return arr


@dataclass
class Injection:
    """A rectangular particle source (``*DEFINE_DE_INJECTION``).

    Args:
        center: XC, YC, ZC, the rectangle's centre [length].
        size: (XL, YL), its side lengths along its two in-plane axes [length].
        orientation: None (the rectangle lies in the xy plane, emitting along +-z), a 3x3
            rotation matrix whose rows are the in-plane axes u, v and the normal n, or the
            normal alone (u, v are then chosen perpendicular to it).
        mass_rate: RMASS, mass flow rate [mass/time], > 0.
        rmin, rmax: RMIN, RMAX, radius range [length], 0 < rmin <= rmax.
        velocity: VX, VY, VZ, initial velocity of new spheres [length/time].
        t_begin, t_end: TBEG, TEND, active interval [time]; injected mass follows
            ``mass_rate (t - t_begin)`` inside it.
        material: the new spheres' :class:`wdem.Material`.
        distribution: ``"uniform"`` radii in [rmin, rmax], or ``"gaussian"`` (mean
            ``(rmin + rmax) / 2``, standard deviation ``sigma``, truncated to [rmin, rmax]).
        sigma: standard deviation of the Gaussian [length]; default ``(rmax - rmin) / 4``.
        seed: random seed of the radii and positions.
    """

    center: tuple
    size: tuple
    mass_rate: float
    rmin: float
    rmax: float
    material: Material
    velocity: tuple = (0.0, 0.0, 0.0)
    orientation: object = None
    t_begin: float = 0.0
    t_end: float = math.inf
    distribution: str = "uniform"
    sigma: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        self.center = _vec("add_injection center", self.center)
        size = _vec("add_injection size", self.size, 2)
        if np.any(size <= 0.0):
            raise ValueError(f"add_injection size: both lengths must be > 0, got {tuple(size)}")
        self.size = size
        self.velocity = _vec("add_injection velocity", self.velocity)
        if not isinstance(self.material, Material):
            raise TypeError("add_injection: material must be a wdem.Material")
        for name in ("mass_rate", "rmin", "rmax"):
            v = _float(f"add_injection: {name}", getattr(self, name))
            if not math.isfinite(v) or v <= 0.0:
                raise ValueError(f"add_injection: {name} must be finite and > 0, got {getattr(self, name)!r}")
            setattr(self, name, v)
        if self.rmin > self.rmax:
            raise ValueError(f"add_injection: rmin = {self.rmin} > rmax = {self.rmax}")
        self.t_begin, self.t_end = _float("add_injection: t_begin", self.t_begin), _float("add_injection: t_end", self.t_end)
        if not math.isfinite(self.t_begin) or math.isnan(self.t_end) or self.t_end < self.t_begin:
            raise ValueError(f"add_injection: need a finite t_begin <= t_end, got {self.t_begin}, {self.t_end}")
        if not isinstance(self.distribution, str) or self.distribution not in ("uniform", "gaussian"):
            raise ValueError(f"add_injection: distribution must be 'uniform' or 'gaussian', got {self.distribution!r}")
        if self.sigma is None:
            self.sigma = (self.rmax - self.rmin) / 4.0
        self.sigma = _float("add_injection: sigma", self.sigma)
        if not math.isfinite(self.sigma) or self.sigma < 0.0:
            raise ValueError(f"add_injection: sigma must be finite and >= 0, got {self.sigma!r}")
        if isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise TypeError(f"add_injection: seed must be an integer >= 0, got {self.seed!r}")
        self.seed = int(self.seed)
        self.axes = _axes(self.orientation)
        nu = int(self.size[0] // (CELL_PITCH * self.rmax))
        nv = int(self.size[1] // (CELL_PITCH * self.rmax))
        if nu < 1 or nv < 1:
            raise ValueError(
                f"add_injection: a {self.size[0]:g} x {self.size[1]:g} rectangle holds no sphere of radius "
                f"rmax = {self.rmax:g} (each needs a cell of {CELL_PITCH * self.rmax:g}); enlarge it or lower rmax"
            )
        if nu * nv > MAX_CELLS:
            raise ValueError(
                f"add_injection: a {self.size[0]:g} x {self.size[1]:g} rectangle holds {nu} x {nv} cells of "
                f"{CELL_PITCH * self.rmax:g} (2.1 rmax), more than {MAX_CELLS}: is rmax in the scene's length unit?"
            )
        self.cells = (nu, nv)

    # ------------------------------------------------------------ estimates
    @property
    def mean_mass(self) -> float:
        """Expected mass of one new sphere [mass] (uniform radii: E[r^3] exactly; Gaussian: sampled)."""
        rho = self.material.density
        if self.distribution == "uniform" or self.rmax == self.rmin:
            a, b = self.rmin, self.rmax
            e_r3 = (b**4 - a**4) / (4.0 * (b - a)) if b > a else a**3
        else:
            rng = np.random.default_rng(0)
            r = rng.normal(0.5 * (self.rmin + self.rmax), self.sigma, 200_000)
            r = r[(r >= self.rmin) & (r <= self.rmax)]
            e_r3 = float(np.mean(r**3))
        return 4.0 / 3.0 * math.pi * rho * e_r3

    @property
    def max_mass(self) -> float:
        return 4.0 / 3.0 * math.pi * self.material.density * self.rmax**3

    def clearing_time(self, gravity) -> float:
        """Time for a new sphere to move one cell pitch away from the rectangle [time]
        (initial normal speed plus the normal part of gravity); inf if nothing moves it away."""
        n = self.axes[2]
        vn = abs(float(self.velocity @ n))
        gn = abs(float(np.asarray(gravity) @ n))
        d = CELL_PITCH * self.rmax
        if gn > 0.0:
            return (-vn + math.sqrt(vn * vn + 2.0 * gn * d)) / gn
        return d / vn if vn > 0.0 else math.inf

    def check_deliverable(self, gravity) -> None:
        """Raise when the rate exceeds what one layer of cells per clearing time can deliver."""
        cells = self.cells[0] * self.cells[1]
        t_clear = self.clearing_time(gravity)
        rate_max = cells * self.mean_mass / t_clear
        if self.mass_rate > 0.9 * rate_max:
            raise ValueError(
                f"add_injection: mass_rate {self.mass_rate:.4g} needs more than the rectangle can deliver without "
                f"overlap: {cells} cells of {CELL_PITCH * self.rmax:.3g} emptied every {t_clear:.3g} (time to move one "
                f"cell away at the initial velocity and gravity) give at most {rate_max:.4g}; enlarge the rectangle, "
                "raise the initial normal velocity or lower the rate"
            )

    def expected_count(self) -> float:
        """Spheres injected over [t_begin, t_end] (inf for an open end)."""
        return self.mass_rate * (self.t_end - self.t_begin) / self.mean_mass

    def cell_centres(self) -> np.ndarray:
        """World positions of the cell centres, (cells, 3) [length]."""
        nu, nv = self.cells
        u, v, _ = self.axes
        pu, pv = self.size[0] / nu, self.size[1] / nv
        a = (np.arange(nu) + 0.5) * pu - 0.5 * self.size[0]
        b = (np.arange(nv) + 0.5) * pv - 0.5 * self.size[1]
        return np.array([self.center + x * u + y * v for y in b for x in a])


def _float(name: str, value) -> float:
    """``value`` as a float, or a TypeError naming the argument."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {value!r}") from None


def _axes(orientation) -> np.ndarray:
    if orientation is None:
        return np.eye(3)
    try:
        m = np.asarray(orientation, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("add_injection orientation: give None, a normal 3-vector or a 3x3 rotation matrix, got "
                        f"{orientation!r}") from None
    if m.shape == (3,):
        big = float(np.abs(m).max()) if np.all(np.isfinite(m)) else 0.0
        if not big > 0.0:
            raise ValueError("add_injection orientation: the normal must be a finite non-zero 3-vector")
        n = (m / big) / np.linalg.norm(m / big)
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(helper, n)
        u /= np.linalg.norm(u)
        return np.array([u, np.cross(n, u), n])
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6):
        raise ValueError("add_injection orientation: give None, a normal 3-vector or a 3x3 rotation matrix "
                         "(rows u, v, n orthonormal)")
    return m


@dataclass
class ActiveRegion:
    """A box outside which spheres leave the simulation (``*DEFINE_DE_ACTIVE_REGION``).

    Args:
        lo, hi: opposite corners [length].
        margins: XM, YM, ZM, how far beyond the box a sphere's centre may go [length].
        outside: ``"delete"``: the sphere is removed and its slot is reused by sources;
            ``"freeze"``: the sphere stays where it is, fixed, and takes no part in contact
            search (others pass through it). Either happens at the next list rebuild after
            its centre has left the box plus margins (at most a fraction of the skin later).
    """

    lo: tuple
    hi: tuple
    margins: tuple = (0.0, 0.0, 0.0)
    outside: str = "delete"

    def __post_init__(self) -> None:
        self.lo = _vec("add_active_region lo", self.lo)
        self.hi = _vec("add_active_region hi", self.hi)
        self.margins = _vec("add_active_region margins", self.margins)
        if np.any(self.hi <= self.lo):
            raise ValueError(f"add_active_region: need lo < hi on every axis, got {tuple(self.lo)}, {tuple(self.hi)}")
        if np.any(self.margins < 0.0):
            raise ValueError("add_active_region: margins must be >= 0")
        if not isinstance(self.outside, str) or self.outside not in ("delete", "freeze"):
            raise ValueError(f"add_active_region: outside must be 'delete' or 'freeze', got {self.outside!r}")

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.all((x >= self.lo - self.margins) & (x <= self.hi + self.margins), axis=-1)
