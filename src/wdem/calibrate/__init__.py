r"""Calibration: the standard bulk-material experiments as library functions, and a fit of
contact parameters to their measured values.

Engineers calibrate a DEM material before they use it: they adjust FRIC, FRICR and NDAMP (and,
for wet materials, GAMMA and CAPVOL) until the simulated angle of repose, drop bounces and
discharge rates match their lab tests. This module runs those tests.

**Experiments** (each returns the measured quantity; each is also an :class:`Experiment`
object whose :meth:`~Experiment.scene` builds the test for one parameter set and whose
:meth:`~Experiment.evaluate` runs a whole list of parameter sets as one :class:`wdem.Batch`):

- :func:`repose_angle` (:class:`LiftedCylinder`): the lifted-cylinder (slump) test of the
  angle of repose. Spheres settle in an open cylinder standing on a floor; the cylinder is
  lifted slowly and the material slumps into a heap, whose surface slope is fitted (below).
  This is the cheaper of the two standard set-ups (a poured heap needs a source running for
  the whole pour and several times the spheres for the same heap height), used for DEM
  calibration by e.g. Roessler & Katterfeld (2018), *Scaling of the angle of repose test and
  its influence on the calibration of DEM parameters using upscaled particles*, Powder Technol.
  330, and as the "hollow cylinder" method of Zhou, Xu, Yu & Zulli (2002), *An experimental and
  numerical study of the angle of repose of coarse spheres*, Powder Technol. 125.
- :func:`bounce_heights` / :func:`drop_restitution` (:class:`DropTest`): a sphere dropped onto
  a plane; the apex heights of its bounces (each from a parabola through the three samples
  around it, exact for free flight) and the restitution ``e = sqrt(h_1 / h_0)`` (the rebound
  speed over the impact speed, from the heights of free flight).
- :func:`discharge_rate` (:class:`SiloDischarge`): a flat-bottomed cylindrical silo discharges
  through a central orifice; the mass flow rate [mass/time] is the least-squares slope of the
  discharged mass over the window in which 10% to 50% of the fill has left (past the start-up,
  before the silo runs low), to compare with Beverloo's correlation (:func:`beverloo`).

**Measuring the angle of repose.** The heap's axis is the centroid of the settled spheres;
around it, the surface is sampled in 16 sectors of azimuth and radial bins one diameter wide
(the highest sphere top ``z + r`` in each cell, then the outer envelope of each sector: the
highest top at that radius or beyond). A straight line is fitted by least squares to
the surface points whose height lies between 15% and 85% of the heap's height and at least 1.5
diameters above the floor (off the rounded crest, the toe and the single layer of spheres that
rolled out); the angle is ``atan(-slope)`` [degree].

**Fitting** (:func:`fit`): parameters of the contact law (fields of
:class:`wdem.ContactModel` or :class:`wdem.HertzMindlin`: ``fric``, ``fricr``, ``ndamp``, ...)
with bounds, checked against the law's own valid ranges before anything runs; targets
(:class:`Target`: an experiment, a value, a tolerance, a weight); the loss is
``sum_i w_i ((measured_i - value_i) / tolerance_i)^2``. The optimiser asks for a *generation*
of candidates at once, and each experiment evaluates the whole generation as one
:class:`wdem.Batch` (one build, lockstep stepping): ``method="optuna"`` (a TPE sampler,
``study.ask()`` / ``study.tell()`` with the constant liar for the candidates asked together;
the ``wdem[calibrate]`` extra) or ``method="scipy"``
(:func:`scipy.optimize.differential_evolution`, vectorised: one population per call). The fit
stops when every target lies within its tolerance, or after ``generations``.
:func:`plot_convergence` draws the loss and each measured quantity against the evaluations.

Units: each experiment's geometry is given in the scene's length unit (SI defaults: metres,
kilograms, seconds); angles in degrees.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..batch import Batch
from ..curves import Curve
from ..interactions.law import ContactLaw
from ..materials import Material
from ..scene import Scene
from ..structures import RigidMotion, SurfaceCoupling

__all__ = ["silo_mesh", "Experiment", "LiftedCylinder", "DropTest", "SiloDischarge", "repose_angle", "heap_angle",
           "bounce_heights", "drop_restitution", "discharge_rate", "beverloo", "Target", "FitResult", "fit",
           "plot_convergence", "VALID_RANGES"]

log = logging.getLogger("wdem.calibrate")

#: Valid ranges of the fittable contact-law fields, ``name -> (low, high, what)`` (closed
#: intervals; the law's own validation is the authority, this table words the error).
VALID_RANGES = {
    "fric": (0.0, math.inf, "a Coulomb friction coefficient, >= 0"),
    "fricr": (0.0, math.inf, "a rolling-resistance coefficient, >= 0"),
    "ndamp": (0.0, 1.0, "a ratio of critical damping, in [0, 1]"),
    "tdamp": (0.0, 1.0, "a ratio of critical damping, in [0, 1]"),
    "rolling_damping": (0.0, 1.0, "a ratio of critical damping, in [0, 1]"),
    "gamma": (0.0, math.inf, "a surface tension [force/length], >= 0"),
    "capvol": (0.0, math.inf, "a liquid-bridge volume factor, > 0 with cap=1"),
    "capang": (0.0, 0.5 * math.pi, "a contact angle [radian], in [0, pi/2]"),
    "sheark": (0.0, math.inf, "a stiffness ratio, > 0"),
    "restitution": (0.0, 1.0, "a restitution coefficient, in (0, 1]"),
    "friction": (0.0, math.inf, "a Coulomb friction coefficient, >= 0"),
    "rolling_friction": (0.0, math.inf, "a rolling-resistance coefficient, >= 0"),
}


# ======================================================================== experiments
class Experiment:
    """A calibration experiment: builds its scene for a contact law and material, runs it and
    measures one quantity (:attr:`unit`).

    Subclasses give :meth:`scene` (the scene and its :meth:`wdem.Scene.build` options),
    :attr:`duration` [time], :attr:`samples` (host looks during the run; :meth:`observe` is
    called after each) and :meth:`measure`. :meth:`evaluate` runs many parameter sets as one
    :class:`wdem.Batch`.
    """

    name: str = "experiment"
    unit: str = ""
    duration: float = 0.0
    samples: int = 1

    def scene(self, contact: ContactLaw, material: Material) -> tuple[Scene, dict]:
        """The experiment's scene for ``contact`` and ``material`` and its build options."""
        raise NotImplementedError

    def observe(self, sim, record: dict) -> None:
        """Called after each of the :attr:`samples` chunks of the run (default: nothing)."""

    def measure(self, sim, record: dict) -> float:
        """The measured quantity at the end of the run."""
        raise NotImplementedError

    def evaluate(self, contacts: Sequence[ContactLaw], material: Material, device: str = "cpu",
                 **build_options) -> list[float]:
        """Measure the experiment for every law of ``contacts`` (with ``material``), all as one
        :class:`wdem.Batch` on ``device``: one build, every variant stepped in lockstep with the
        smallest of their automatic time steps [time]. Returns one measured value per law."""
        contacts = list(contacts)
        if not contacts:
            return []
        made = [self.scene(c, material) for c in contacts]
        batch = Batch(made, names=[f"{self.name} {k}" for k in range(len(made))]).build(device=device,
                                                                                         **build_options)
        records = [{} for _ in contacts]
        chunk = self.duration / self.samples
        for _ in range(self.samples):
            batch.run(chunk)
            for k in range(len(batch)):
                self.observe(batch.sim(k), records[k])
        return [float(self.measure(batch.sim(k), records[k])) for k in range(len(batch))]


def _floats3(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(-1, 3)


def _tube_mesh(radius: float, z0: float, z1: float, sections: int = 32):
    """An open cylinder (side wall only) of ``radius`` from ``z0`` to ``z1`` [length], its axis on z."""
    th = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    rings = max(2, int(math.ceil((z1 - z0) / (2 * math.pi * radius / sections))) + 1)
    zs = np.linspace(z0, z1, rings)
    verts = np.array([[radius * math.cos(t), radius * math.sin(t), z] for z in zs for t in th])
    faces = []
    for i in range(rings - 1):
        lo, hi = i * sections, (i + 1) * sections
        for s in range(sections):
            s1 = (s + 1) % sections
            faces += [[lo + s, lo + s1, hi + s1], [lo + s, hi + s1, hi + s]]
    return verts, np.asarray(faces)


def _lattice_in_cylinder(radius: float, height: float, d: float, pitch: float, z0: float, seed: int,
                         spread: float = 0.1):
    """Sphere centres on a jittered cubic lattice of ``pitch`` inside a cylinder of ``radius``
    up to ``height`` above ``z0``, radii uniform in (1 -+ spread) d / 2 [length]."""
    rng = np.random.default_rng(seed)
    inner = radius - 0.5 * pitch
    g = np.arange(-inner, inner + 1e-12, pitch)
    xy = np.array([[x, y] for x in g for y in g if x * x + y * y <= inner * inner])
    layers = max(1, int(height / pitch))
    pos = np.concatenate([np.column_stack([xy, np.full(len(xy), z0 + 0.5 * pitch + k * pitch)])
                          for k in range(layers)])
    pos = pos + rng.uniform(-0.02, 0.02, pos.shape) * d
    rad = 0.5 * d * rng.uniform(1.0 - spread, 1.0 + spread, len(pos))
    return pos, rad


def heap_angle(positions, radii, sectors: int = 16, lo: float = 0.15, hi: float = 0.85,
               bin_width: float | None = None) -> float:
    """The angle of repose [degree] of a heap of spheres on the plane z = 0: the surface (the
    highest sphere top in each cell of ``sectors`` azimuthal sectors and radial bins of
    ``bin_width`` [length], default the mean diameter, then each sector's outer envelope) around
    the heap's axis (the centroid), and the
    least-squares slope of the surface points between ``lo`` and ``hi`` of the heap's height
    (and at least 1.5 mean diameters up: the base layer of spheres that rolled out is left out;
    spheres below the plane are ignored)."""
    x = _floats3(positions)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    on = x[:, 2] > 0.0  # spheres that fell off the base's edge are not part of the heap
    x, r = x[on], r[on]
    if len(x) < 10:
        raise ValueError(f"heap_angle: a heap needs at least 10 spheres, got {len(x)}")
    d = float(2.0 * r.mean())
    w = d if bin_width is None else float(bin_width)
    top = x[:, 2] + r
    centre = x[:, :2].mean(axis=0)
    rel = x[:, :2] - centre
    rad = np.hypot(rel[:, 0], rel[:, 1])
    sec = ((np.arctan2(rel[:, 1], rel[:, 0]) + math.pi) / (2 * math.pi) * sectors).astype(int) % sectors
    rb = (rad / w).astype(int)
    key = sec * (int(rb.max()) + 1) + rb
    order = np.lexsort((top, key))
    last = np.r_[key[order][1:] != key[order][:-1], True]  # the highest of each cell
    cells = order[last]
    rs, zs, ss = (rb[cells] + 0.5) * w, top[cells], sec[cells]
    # the outer envelope of each sector (the highest top at this radius or beyond): a small cell
    # near the axis may hold only an interior sphere
    for k in range(sectors):
        m = np.flatnonzero(ss == k)
        m = m[np.argsort(-rs[m])]
        zs[m] = np.maximum.accumulate(zs[m])
    h = float(top.max())
    # off the base layer too (the tops of spheres that rolled out lie one diameter up)
    sel = (zs >= max(lo * h, 1.5 * d)) & (zs <= hi * h)
    if sel.sum() < 4:
        raise ValueError("heap_angle: fewer than 4 surface points on the slope (is this a heap? it is flat or a "
                         "column)")
    slope = float(np.polyfit(rs[sel], zs[sel], 1)[0])
    return math.degrees(math.atan(max(-slope, 0.0)))


@dataclass
class LiftedCylinder(Experiment):
    """The lifted-cylinder test of the angle of repose (:func:`repose_angle`; see the module notes).

    Args:
        d: mean sphere diameter [length]; radii uniform in (0.9, 1.1) d / 2.
        cylinder_d: inner diameter of the cylinder, in sphere diameters.
        fill_d: height of the initial lattice fill, in sphere diameters.
        settle: time the spheres settle inside the cylinder before the lift [time].
        lift_speed: upward speed of the cylinder [length/time].
        rest: time after the cylinder has cleared the fill, for the heap to come to rest [time].
        wall: the cylinder's :class:`wdem.SurfaceCoupling` (default: FRICS 0.3, DAMP 0.3).
        base: the floor's coupling (default a rough base, as the sandpaper of lab tests:
            FRICS 1.0, rolling FRICD 0.3, DAMP 0.3).
        gravity: [length/time^2].
        seed: of the lattice jitter and radii.
    """

    d: float = 4e-3
    cylinder_d: float = 8.0
    fill_d: float = 10.0
    settle: float = 0.15
    lift_speed: float = 0.1
    rest: float = 0.35
    wall: SurfaceCoupling | None = None
    base: SurfaceCoupling | None = None
    gravity: float = 9.81
    seed: int = 0
    name: str = "repose angle"
    unit: str = "deg"
    samples: int = 1

    @property
    def duration(self) -> float:
        """Settling, the lift over the fill's height plus two diameters, and the rest [time]."""
        return self.settle + (self.fill_d + 2.0) * self.d / self.lift_speed + self.rest

    def scene(self, contact: ContactLaw, material: Material) -> tuple[Scene, dict]:
        """Spheres on a lattice in an open cylinder on the floor z = 0, the cylinder lifted at
        ``lift_speed`` after ``settle`` [time]."""
        d = float(self.d)
        radius = 0.5 * self.cylinder_d * d
        pos, rad = _lattice_in_cylinder(radius, self.fill_d * d, d, 1.1 * d, 0.0, self.seed)
        scene = Scene(gravity=(0.0, 0.0, -self.gravity), contact=contact)
        scene.add_spheres(pos, rad, material=material)
        # a rough square base (a mesh wall: its own friction and rolling resistance), wide enough
        # for the heap's toe
        half = radius + 3.0 * self.fill_d * d
        floor = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
        base = self.base if self.base is not None else SurfaceCoupling(fric_s=1.0, fric_d=0.3, damp=0.3)
        scene.add_mesh((floor, np.array([[0, 1, 2], [0, 2, 3]])), coupling=base, name="base")
        t0 = float(self.settle)
        lift = Curve([0.0, t0, t0 + 0.01], [[0, 0, 0], [0, 0, 0], [0, 0, float(self.lift_speed)]])
        # the cylinder stands a tenth of a diameter above the floor (no contact with it)
        verts, faces = _tube_mesh(radius, 0.1 * d, (self.fill_d + 3.0) * d)
        wall = self.wall if self.wall is not None else SurfaceCoupling(fric_s=0.3, damp=0.3)
        scene.add_mesh((verts, faces), coupling=wall, motion=RigidMotion(velocity=lift), name="cylinder")
        # a granular flow (not single damped impacts), fast spheres: a wider skin rebuilds the
        # lists less often
        return scene, {"dt_safety": 0.3, "skin": 0.3 * d}

    def measure(self, sim, record: dict) -> float:
        x = sim.positions()
        return heap_angle(x, sim.radii())


def repose_angle(contact: ContactLaw, material: Material, device: str = "cpu", test: LiftedCylinder | None = None,
                 **build_options) -> float:
    """The angle of repose [degree] of ``material`` with ``contact`` from the lifted-cylinder test
    (:class:`LiftedCylinder`, default geometry: 4 mm spheres in a cylinder 8 diameters wide,
    filled 10 diameters high, lifted at 0.1 m/s [length/time]) on ``device``."""
    return (test or LiftedCylinder()).evaluate([contact], material, device, **build_options)[0]


def _apexes(t: np.ndarray, z: np.ndarray) -> list[float]:
    """Heights of the local maxima of a sampled free flight, each the vertex of the parabola
    through the three samples around it (exact for constant acceleration)."""
    out = []
    for k in range(1, len(z) - 1):
        if z[k - 1] < z[k] >= z[k + 1]:
            a, b, c = np.polyfit(t[k - 1:k + 2] - t[k], z[k - 1:k + 2], 2)
            out.append(float(c - b * b / (4.0 * a)) if a < 0.0 else float(z[k]))
    return out


@dataclass
class DropTest(Experiment):
    """A sphere dropped onto a plane (:func:`bounce_heights`, :func:`drop_restitution`).

    Args:
        radius: sphere radius [length].
        drop_height: initial gap between the sphere and the plane [length].
        bounces: the number of bounce apex heights to measure.
        samples_per_flight: host samples during the first fall (the apexes are parabola
            vertices, so a few tens suffice).
        gravity: [length/time^2].
        quantity: what :meth:`measure` returns: ``"bounce"`` (the first apex height
            [length]) or ``"restitution"`` (``sqrt(h_1 / h_0)`` [-]).
    """

    radius: float = 5e-3
    drop_height: float = 0.05
    bounces: int = 1
    samples_per_flight: int = 40
    gravity: float = 9.81
    quantity: str = "bounce"
    name: str = "drop"

    def __post_init__(self) -> None:
        if self.quantity not in ("bounce", "restitution"):
            raise ValueError(f"DropTest.quantity must be 'bounce' or 'restitution', got {self.quantity!r}")
        if not (self.radius > 0.0 and self.drop_height > 0.0 and self.gravity > 0.0):
            raise ValueError("DropTest: radius, drop_height and gravity must be > 0")
        if int(self.bounces) < 1:
            raise ValueError(f"DropTest.bounces must be >= 1, got {self.bounces!r}")
        self.name = f"drop {self.quantity}"

    @property
    def unit(self) -> str:
        return "[length]" if self.quantity == "bounce" else "[-]"

    @property
    def _fall(self) -> float:
        return math.sqrt(2.0 * self.drop_height / self.gravity)

    @property
    def duration(self) -> float:
        """Time for ``bounces`` bounces of an elastic sphere, plus half a fall [time]: the first
        bounce of a damped sphere is lower and quicker, so this always covers it."""
        return self._fall * (1.0 + 2.0 * self.bounces + 0.5)

    @property
    def samples(self) -> int:
        return int(math.ceil(self.duration / self._fall * self.samples_per_flight))

    def scene(self, contact: ContactLaw, material: Material) -> tuple[Scene, dict]:
        """One sphere at rest ``drop_height`` above the plane z = 0 (its centre at
        ``radius + drop_height``)."""
        scene = Scene(gravity=(0.0, 0.0, -self.gravity), contact=contact)
        scene.add_spheres([[0.0, 0.0, self.radius + self.drop_height]], self.radius, material=material)
        scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
        return scene, {}

    def observe(self, sim, record: dict) -> None:
        record.setdefault("t", [0.0]).append(sim.time)
        record.setdefault("gap", [self.drop_height]).append(float(sim.positions()[0, 2]) - self.radius)

    def heights(self, record: dict) -> list[float]:
        """The bounce apex heights of a run's record [length] (gaps above the plane)."""
        t, gap = np.asarray(record["t"]), np.asarray(record["gap"])
        return [h for h in _apexes(t, gap) if h > 1e-6 * self.drop_height][: int(self.bounces)]

    def measure(self, sim, record: dict) -> float:
        h = self.heights(record)
        if not h:
            return 0.0  # no rebound (a fully damped impact)
        return h[0] if self.quantity == "bounce" else math.sqrt(h[0] / self.drop_height)

    def evaluate_heights(self, contacts: Sequence[ContactLaw], material: Material, device: str = "cpu",
                         **build_options) -> list[list[float]]:
        """The first :attr:`bounces` apex heights [length] for each law, as one batch."""
        contacts = list(contacts)
        made = [self.scene(c, material) for c in contacts]
        batch = Batch(made).build(device=device, **build_options)
        records = [{} for _ in contacts]
        for _ in range(self.samples):
            batch.run(self.duration / self.samples)
            for k in range(len(batch)):
                self.observe(batch.sim(k), records[k])
        return [self.heights(r) for r in records]


def bounce_heights(contact: ContactLaw, material: Material, drop_height: float = 0.05, radius: float = 5e-3,
                   bounces: int = 3, device: str = "cpu", **build_options) -> list[float]:
    """The apex heights [length] of the first ``bounces`` bounces of a sphere of ``radius``
    [length] dropped from a gap of ``drop_height`` [length] onto a plane (gaps above the
    plane; fewer if it comes to rest)."""
    test = DropTest(radius=radius, drop_height=drop_height, bounces=bounces)
    return test.evaluate_heights([contact], material, device, **build_options)[0]


def drop_restitution(contact: ContactLaw, material: Material, drop_height: float = 0.05, radius: float = 5e-3,
                     device: str = "cpu", **build_options) -> float:
    """The normal restitution coefficient [-] of a sphere dropped onto a plane:
    ``sqrt(h_1 / h_0)``, the rebound speed over the impact speed from the heights of free flight
    (``drop_height`` and ``radius`` [length])."""
    test = DropTest(radius=radius, drop_height=drop_height, quantity="restitution")
    return test.evaluate([contact], material, device, **build_options)[0]


def beverloo(bulk_density: float, orifice: float, d: float, c: float = 0.58, k: float = 1.5,
             g: float = 9.81) -> float:
    """Beverloo's mass discharge rate ``C rho_b sqrt(g) (D - k d)^(5/2)`` [mass/time] of a
    flat-bottomed silo with a circular orifice of diameter ``orifice`` [length], particles of
    diameter ``d`` [length], bulk density ``bulk_density`` [mass/length^3] (Beverloo, Leniger &
    van de Velde 1961, *The flow of granular solids through orifices*, Chem. Eng. Sci. 15; C in
    0.55-0.65, k in 1.3-1.6). 0 if ``D <= k d``."""
    return c * bulk_density * math.sqrt(g) * max(orifice - k * d, 0.0) ** 2.5


def silo_mesh(radius: float, height: float, orifice: float, sections: int = 32, rings: int = 3):
    """A flat-bottomed cylinder open at the top, as ``(vertices, faces)``: a side wall from z = 0 to
    ``height`` [length] and a floor (an annulus of ``rings`` rings of ``sections`` quads) with a
    central orifice of diameter ``orifice`` [length] (the silo of :class:`SiloDischarge` and of
    ``examples/hopper.py``)."""
    th = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    ring_r = np.linspace(orifice / 2, radius, rings + 1)
    verts = [[r * math.cos(t), r * math.sin(t), 0.0] for r in ring_r for t in th]
    faces = []

    def band(lo: int, hi: int) -> None:
        for s in range(sections):
            s1 = (s + 1) % sections
            faces.extend([[lo + s, lo + s1, hi + s1], [lo + s, hi + s1, hi + s]])

    for k in range(rings):
        band(k * sections, (k + 1) * sections)
    n_side = max(2, int(round(height / (2 * math.pi * radius / sections))))
    for k in range(1, n_side + 1):
        verts += [[radius * math.cos(t), radius * math.sin(t), height * k / n_side] for t in th]
        band((rings + k - 1) * sections, (rings + k) * sections)
    return np.asarray(verts), np.asarray(faces)


@dataclass
class SiloDischarge(Experiment):
    """Discharge of a flat-bottomed silo through a central orifice (:func:`discharge_rate`).

    Spheres settle on a plug closing the orifice; at ``settle`` the plug drops away and the silo
    discharges; spheres two diameters below the floor are deleted (counted as discharged).

    Args:
        d: mean sphere diameter [length]; radii uniform in (0.9, 1.1) d / 2.
        silo_d: silo diameter, in sphere diameters.
        orifice_d: orifice diameter, in sphere diameters.
        fill_d: height of the lattice fill, in sphere diameters.
        settle: time before the orifice opens [time].
        discharge: time of discharge [time].
        samples: host samples of the discharged mass during the discharge.
        wall: the silo's :class:`wdem.SurfaceCoupling` (default FRICS 0.3, DAMP 0.3).
        gravity: [length/time^2].
        seed: of the lattice jitter and radii.
    """

    d: float = 5e-3
    silo_d: float = 10.0
    orifice_d: float = 5.0
    fill_d: float = 16.0
    settle: float = 0.25
    discharge: float = 0.6
    samples: int = 60
    wall: SurfaceCoupling | None = None
    gravity: float = 9.81
    seed: int = 0
    name: str = "discharge rate"
    unit: str = "[mass/time]"

    @property
    def duration(self) -> float:
        return self.settle + self.discharge

    def scene(self, contact: ContactLaw, material: Material) -> tuple[Scene, dict]:
        """The filled silo with its plug (opens at ``settle``) and the deleting active region."""
        d = float(self.d)
        radius, orifice = 0.5 * self.silo_d * d, self.orifice_d * d
        wall_h = 1.3 * self.fill_d * d
        pos, rad = _lattice_in_cylinder(radius * math.cos(math.pi / 32) - 0.05 * d, self.fill_d * d, d, 1.12 * d,
                                        0.0, self.seed)
        scene = Scene(gravity=(0.0, 0.0, -self.gravity), contact=contact)
        scene.add_spheres(pos, rad, material=material)
        wall = self.wall if self.wall is not None else SurfaceCoupling(fric_s=0.3, damp=0.3)
        scene.add_mesh(silo_mesh(radius, wall_h, orifice), coupling=wall, name="silo")
        t0 = float(self.settle)
        drop = Curve([0.0, t0, t0 + 0.005], [[0, 0, 0], [0, 0, 0], [0, 0, -2.0]])
        th = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
        plug_r = 0.5 * orifice + d
        verts = np.array([[0.0, 0.0, 0.0]] + [[plug_r * math.cos(t), plug_r * math.sin(t), 0.0] for t in th])
        faces = np.array([[0, 1 + s, 1 + (s + 1) % 24] for s in range(24)])
        scene.add_mesh((verts, faces), coupling=SurfaceCoupling(damp=0.3), motion=RigidMotion(velocity=drop),
                       name="plug")
        m = radius + 2 * d
        scene.add_active_region(lo=(-m, -m, -2 * d), hi=(m, m, wall_h + 10 * d))
        return scene, {"dt_safety": 0.3}

    def evaluate(self, contacts, material, device="cpu", **build_options) -> list[float]:
        """The discharge rate [mass/time] for each law, as one batch (see :meth:`Experiment.evaluate`)."""
        return [r["rate"] for r in self.evaluate_records(contacts, material, device, **build_options)]

    def evaluate_records(self, contacts, material, device="cpu", **build_options) -> list[dict]:
        """For each law: the rate [mass/time], the discharged mass [mass] against the time from
        the opening [time], the fill's total mass, its bulk density [mass/length^3] and the mean
        diameter [length]."""
        contacts = list(contacts)
        made = [self.scene(c, material) for c in contacts]
        batch = Batch(made).build(device=device, **build_options)
        total = [float(batch.masses(k).sum()) for k in range(len(batch))]
        batch.run(self.settle)
        rho_b = [self._bulk_density(batch.sim(k)) for k in range(len(batch))]
        t0 = batch.time
        t = [[0.0] for _ in contacts]
        out = [[0.0] for _ in contacts]
        for _ in range(self.samples):
            batch.run(self.discharge / self.samples)
            for k in range(len(batch)):
                sim = batch.sim(k)
                x, m = sim.positions(), sim.masses()
                t[k].append(sim.time - t0)
                out[k].append(total[k] - float(m[x[:, 2] > -0.5 * self.d].sum()))
        recs = []
        for k in range(len(batch)):
            tk, mk = np.asarray(t[k]), np.asarray(out[k])
            sel = (mk >= 0.1 * total[k]) & (mk <= 0.5 * total[k])
            rate = float(np.polyfit(tk[sel], mk[sel], 1)[0]) if sel.sum() >= 4 else float("nan")
            recs.append({"rate": rate, "time": tk, "discharged": mk, "total": total[k], "bulk_density": rho_b[k],
                         "d": float(2.0 * batch.radii(k)[: batch.sim(k).count].mean())})
        return recs

    def _bulk_density(self, sim) -> float:
        """Solid mass over volume of an inner cylinder of the settled fill (one diameter from the
        wall and the floor, 1.5 below the free surface) [mass/length^3]; of the whole fill up to
        its surface when that leaves less than two diameters."""
        x, m = sim.positions(), sim.masses()
        d = self.d
        radius = 0.5 * self.silo_d * d
        top = float(np.percentile(x[:, 2], 99.0))
        r_in, z_lo, z_hi = radius - d, d, top - 1.5 * d
        if z_hi - z_lo < 2.0 * d:
            return float(m[x[:, 2] > 0.0].sum()) / (math.pi * radius**2 * (top + 0.5 * d))
        inside = (np.hypot(x[:, 0], x[:, 1]) < r_in) & (x[:, 2] > z_lo) & (x[:, 2] < z_hi)
        return float(m[inside].sum()) / (math.pi * r_in**2 * (z_hi - z_lo))


def discharge_rate(contact: ContactLaw, material: Material, device: str = "cpu", test: SiloDischarge | None = None,
                   **build_options) -> float:
    """The steady mass discharge rate [mass/time] of ``material`` with ``contact`` from a
    flat-bottomed silo (:class:`SiloDischarge`; default: 5 mm spheres, a silo 10 diameters wide
    filled 16 high, an orifice of 5 diameters) on ``device``."""
    return (test or SiloDischarge()).evaluate([contact], material, device, **build_options)[0]


# ======================================================================== fitting
@dataclass(frozen=True)
class Target:
    """A measured quantity to match: ``experiment`` (an :class:`Experiment`) should give
    ``value`` within ``tolerance`` (both in the experiment's unit, e.g. [degree], [length]);
    ``weight`` scales its term ``((measured - value) / tolerance)^2`` of the loss."""

    experiment: Experiment
    value: float
    tolerance: float
    weight: float = 1.0
    name: str | None = None

    def __post_init__(self) -> None:
        if not callable(getattr(self.experiment, "evaluate", None)):
            raise TypeError(f"Target: experiment must have an evaluate(contacts, material, device) method, "
                            f"got {type(self.experiment).__name__}")
        for what in ("value", "tolerance", "weight"):
            v = float(getattr(self, what))
            if not math.isfinite(v):
                raise ValueError(f"Target.{what} must be finite, got {v!r}")
        if not float(self.tolerance) > 0.0:
            raise ValueError(f"Target.tolerance must be > 0, got {self.tolerance!r}")
        if not float(self.weight) > 0.0:
            raise ValueError(f"Target.weight must be > 0, got {self.weight!r}")
        if self.name is None:
            object.__setattr__(self, "name", getattr(self.experiment, "name", type(self.experiment).__name__))

    def term(self, measured: float) -> float:
        """This target's part of the loss [-] (infinite for a failed measurement)."""
        if not math.isfinite(measured):
            return math.inf
        return float(self.weight) * ((measured - float(self.value)) / float(self.tolerance)) ** 2


@dataclass
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        best: the best parameters found (name -> value, in the law's units).
        measured: the best candidate's measured quantities (target name -> value, in each
            experiment's unit, e.g. [degree]).
        loss: its loss [-].
        converged: whether every target lies within its tolerance at the best candidate.
        evaluations: candidates evaluated (each ran every target's experiment once).
        generations: generations run (each one :class:`wdem.Batch` per experiment).
        history: one dict per evaluation, in order: ``generation``, ``params``, ``measured``, ``loss``.
        contact: the best contact law (the base law with the best parameters).
        method: ``"optuna"`` or ``"scipy"``.
        wall_s: wall time of the fit [s].
    """

    best: dict
    measured: dict
    loss: float
    converged: bool
    evaluations: int
    generations: int
    history: list
    contact: Any
    method: str
    wall_s: float

    def best_so_far(self) -> np.ndarray:
        """The lowest loss after each evaluation [-]."""
        return np.minimum.accumulate(np.array([h["loss"] for h in self.history], dtype=np.float64))


def _check_bounds(contact: ContactLaw, parameters: Mapping[str, Sequence[float]]) -> dict[str, tuple[float, float]]:
    """Validate the fit's bounds against the law's fields and valid ranges (ValueError/TypeError)."""
    if not isinstance(contact, ContactLaw):
        raise TypeError(f"fit: contact must be a wdem contact law (ContactModel, HertzMindlin), got "
                        f"{type(contact).__name__}")
    if not isinstance(parameters, Mapping) or not parameters:
        raise ValueError("fit: give at least one parameter as {name: (low, high)}")
    fields = {f.name for f in dataclasses.fields(contact) if f.init and f.type not in ("str", "bool")}
    out = {}
    for name, bounds in parameters.items():
        if name not in fields or isinstance(getattr(contact, name), (bool, str)):
            numeric = sorted(n for n in fields if isinstance(getattr(contact, n), float))
            raise ValueError(f"fit: {name!r} is not a numeric parameter of {type(contact).__name__}; fit one of "
                             f"{numeric}")
        try:
            low, high = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"fit: the bounds of {name!r} must be a pair (low, high), got {bounds!r}") from None
        if not (math.isfinite(low) and math.isfinite(high)) or not low < high:
            raise ValueError(f"fit: the bounds of {name!r} must be finite with low < high, got ({low!r}, {high!r})")
        lo_ok, hi_ok, what = VALID_RANGES.get(name, (-math.inf, math.inf, "the law's valid range"))
        if low < lo_ok or high > hi_ok:
            raise ValueError(f"fit: the bounds ({low:g}, {high:g}) of {name!r} leave its valid range: {name} is "
                             f"{what}; narrow the bounds")
        for v in (low, high):  # the law's own validation is the authority
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    dataclasses.replace(contact, **{name: v})
            except (ValueError, TypeError) as exc:
                raise ValueError(f"fit: the bound {v:g} of {name!r} is outside the valid range of "
                                 f"{type(contact).__name__}: {exc}") from None
        out[name] = (low, high)
    return out


def fit(parameters: Mapping[str, Sequence[float]], targets: Sequence[Target], contact: ContactLaw,
        material: Material, device: str = "cpu", method: str = "optuna", generations: int = 8,
        population: int = 8, seed: int = 0, stop_within_tolerance: bool = True,
        callback: Callable[[int, list], None] | None = None, sampler: Any = None, **build_options) -> FitResult:
    """Fit contact-law parameters to measured targets, a generation of candidates at a time.

    Args:
        parameters: ``{field: (low, high)}`` of ``contact``'s fields (e.g. ``{"fric": (0.1, 1.0),
            "fricr": (0.0, 0.3)}``), in the law's units; bounds outside a field's valid range (e.g.
            FRIC < 0, NDAMP outside [0, 1]) raise ``ValueError`` before anything runs.
        targets: the :class:`Target` quantities (one or several, weighted).
        contact: the base law; each candidate is ``dataclasses.replace(contact, **params)``.
        material: the material of every experiment.
        device: Warp device of the batches.
        method: ``"optuna"`` (TPE sampler; needs optuna, the ``wdem[calibrate]`` extra) or
            ``"scipy"`` (differential evolution, vectorised).
        generations: at most this many generations (optuna; scipy: its ``maxiter`` + 1).
        population: candidates per generation (optuna); scipy's population is
            ``popsize x len(parameters)`` with ``popsize = max(1, population // len(parameters))``.
        seed: of the sampler.
        stop_within_tolerance: stop after the first generation that has a candidate with every
            target within its tolerance.
        callback: ``fn(generation, rows)`` after each generation (rows: its history entries).
        sampler: an optuna sampler to use instead of the default TPE sampler (``seed`` and its
            start-up trials then come from it).
        build_options: :meth:`wdem.Batch.build` options of every experiment's batch.

    Returns a :class:`FitResult` (best parameters, their measured values, evaluations, history).
    """
    bounds = _check_bounds(contact, parameters)
    targets = list(targets)
    if not targets:
        raise ValueError("fit: give at least one Target")
    for t in targets:
        if not isinstance(t, Target):
            raise TypeError(f"fit: targets must be wdem.calibrate.Target objects, got {type(t).__name__}")
    if int(generations) < 1 or int(population) < 1:
        raise ValueError(f"fit: generations and population must be >= 1, got {generations!r}, {population!r}")
    if method not in ("optuna", "scipy"):
        raise ValueError(f"fit: method must be 'optuna' or 'scipy', got {method!r}")
    names = list(bounds)
    history: list[dict] = []
    t_start = time.perf_counter()

    def evaluate(candidates: list[dict]) -> list[float]:
        """One generation: every target's experiment runs all candidates as one batch."""
        gen = 1 + (history[-1]["generation"] if history else 0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # e.g. fric = 0 with fricr at a bound
            laws = [dataclasses.replace(contact, **p) for p in candidates]
        measured = {t.name: t.experiment.evaluate(laws, material, device, **build_options) for t in targets}
        rows, losses = [], []
        for k, p in enumerate(candidates):
            m = {t.name: float(measured[t.name][k]) for t in targets}
            loss = float(sum(t.term(m[t.name]) for t in targets))
            rows.append({"generation": gen, "params": dict(p), "measured": m, "loss": loss})
            losses.append(loss)
        history.extend(rows)
        best = min(history, key=lambda h: h["loss"])
        log.info("wdem.calibrate: generation %d, %d evaluations, best loss %.4g at %s", gen, len(history),
                 best["loss"], best["params"])
        if callback is not None:
            callback(gen, rows)
        return losses

    def within(row) -> bool:
        return all(abs(row["measured"][t.name] - t.value) <= t.tolerance for t in targets)

    if method == "optuna":
        try:
            import optuna
        except ImportError:
            raise ImportError("fit(method='optuna') needs optuna: pip install 'wdem[calibrate]' (or use "
                              "method='scipy')") from None
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        if sampler is None:
            # a generation is asked before any of it is told: the constant liar keeps the
            # candidates of one generation apart (optuna's setting for batched evaluation)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # optuna flags constant_liar as experimental
                sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(int(population), 4),
                                                     constant_liar=True)
        study = optuna.create_study(direction="minimize", sampler=sampler)
        dists = {n: optuna.distributions.FloatDistribution(lo, hi) for n, (lo, hi) in bounds.items()}
        for _ in range(int(generations)):
            trials = [study.ask(dists) for _ in range(int(population))]
            cands = [{n: float(tr.params[n]) for n in names} for tr in trials]
            for tr, loss in zip(trials, evaluate(cands)):
                study.tell(tr, loss if math.isfinite(loss) else 1e300)
            if stop_within_tolerance and any(within(h) for h in history):
                break
    else:
        from scipy.optimize import differential_evolution

        class _Done(Exception):
            pass

        def vectorised(x: np.ndarray) -> np.ndarray:
            x = np.atleast_2d(x.T).T  # (n_params, S)
            cands = [{n: float(x[i, s]) for i, n in enumerate(names)} for s in range(x.shape[1])]
            losses = np.array([v if math.isfinite(v) else 1e300 for v in evaluate(cands)])
            if stop_within_tolerance and any(within(h) for h in history):
                raise _Done
            return losses

        try:
            differential_evolution(vectorised, [bounds[n] for n in names], vectorized=True, updating="deferred",
                                   popsize=max(1, int(population) // len(names)), maxiter=max(0, int(generations) - 1),
                                   seed=seed, polish=False, tol=0.0)
        except _Done:
            pass
    best = min(history, key=lambda h: h["loss"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        best_law = dataclasses.replace(contact, **best["params"])
    return FitResult(best=dict(best["params"]), measured=dict(best["measured"]), loss=best["loss"],
                     converged=within(best), evaluations=len(history), generations=history[-1]["generation"],
                     history=history, contact=best_law, method=method, wall_s=time.perf_counter() - t_start)


def plot_convergence(result: FitResult, path: str | None = None, targets: Sequence[Target] | None = None):
    """Plot a fit's convergence: the loss of every evaluation and the best so far against the
    evaluation count (log scale), and each measured quantity with its target band (``targets``:
    the fit's :class:`Target` list, for the bands, in each experiment's unit, e.g. [degree]).
    Saves to ``path`` (a PNG) when given; returns the matplotlib figure (imported here)."""
    import matplotlib.pyplot as plt

    hist = result.history
    n = np.arange(1, len(hist) + 1)
    names = list(hist[0]["measured"]) if hist else []
    fig, axes = plt.subplots(1 + len(names), 1, figsize=(7, 2.6 * (1 + len(names))), sharex=True)
    axes = np.atleast_1d(axes)
    loss = np.array([h["loss"] for h in hist], dtype=np.float64)
    ax = axes[0]
    ax.semilogy(n, np.maximum(loss, 1e-6), "o", ms=3, alpha=0.5, label="each candidate")
    ax.semilogy(n, np.maximum(result.best_so_far(), 1e-6), "-", lw=2, label="best so far")
    gens = np.array([h["generation"] for h in hist])
    for g in np.unique(gens)[1:]:
        ax.axvline(n[gens == g][0] - 0.5, color="0.85", lw=0.8, zorder=0)
    ax.set_ylabel("loss [-]")
    ax.set_title(f"calibration ({result.method}): {result.evaluations} evaluations in {result.generations} "
                 f"generations")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    tmap = {t.name: t for t in (targets or [])}
    for ax, name in zip(axes[1:], names):
        vals = np.array([h["measured"][name] for h in hist], dtype=np.float64)
        ax.plot(n, vals, "o", ms=3, alpha=0.6)
        best_idx = np.argmin(np.where(np.isfinite(loss), loss, np.inf))
        ax.plot(n[best_idx], vals[best_idx], "r*", ms=12, label="best")
        if name in tmap:
            t = tmap[name]
            ax.axhspan(t.value - t.tolerance, t.value + t.tolerance, color="tab:green", alpha=0.2,
                       label=f"target {t.value:g} +- {t.tolerance:g}")
        ax.set_ylabel(name)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("evaluation")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
