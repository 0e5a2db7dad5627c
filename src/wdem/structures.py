"""Scene description of structures: mesh walls, beams and their coupling (paper 2.3).

Pure Python, validated at the call. The kernels are in :mod:`wdem.coupling.mesh` and
the device-side bookkeeping in :mod:`wdem.coupling.walls`.

- :class:`SurfaceCoupling` mirrors ``*DEFINE_DE_TO_SURFACE_COUPLING`` (FRICS, FRICD,
  DAMP, BSORT, LCVX/Y/Z, SFP) and, with ``mode="node_to_surface"``,
  ``*CONTACT_AUTOMATIC_NODES_TO_SURFACE`` (FS, FD, DC).
- :class:`RigidMotion`: prescribed rigid motion of a wall (translation and rotation about a
  fixed axis), from constants, :class:`wdem.Curve` time curves or a Python callable.
- :class:`MeshWall` and :class:`BeamSet` are what :meth:`wdem.Scene.add_mesh` and
  :meth:`wdem.Scene.add_beams` store.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .curves import Curve

__all__ = ["SurfaceCoupling", "RigidMotion", "MeshWall", "BeamSet"]

log = logging.getLogger("wdem")

_MODES = ("perimeter", "node_to_surface")


def _vector_or_curve(value, name: str):
    """A constant 3-vector (tuple) or a 3-vector :class:`Curve`; three scalar curves are merged."""
    if isinstance(value, Curve):
        if value.dim != 3:
            raise ValueError(f"{name}: a Curve of 3-vectors is needed, got a scalar curve (give three, one per axis)")
        return value
    if isinstance(value, (tuple, list)) and len(value) == 3 and any(isinstance(c, Curve) for c in value):
        # LCVX, LCVY, LCVZ: one scalar curve (or constant) per axis, merged on the union of times
        curves = [c if isinstance(c, Curve) else Curve([0.0], [float(c)]) for c in value]
        times = np.unique(np.concatenate([c.times for c in curves]))
        vals = np.stack([[c(t) for c in curves] for t in times])
        return Curve(times, vals)
    arr = _floats(name, value, "a finite 3-vector or a wdem.Curve")
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected a finite 3-vector or a wdem.Curve, got {value!r}")
    return tuple(float(c) for c in arr)


def _floats(name: str, value, want: str) -> np.ndarray:
    """``value`` as a float64 array, or a TypeError naming the argument and what it takes."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name}: expected {want}, got {value!r}")
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected {want}, got {value!r}") from None


def _unit(name: str, value) -> tuple:
    """A finite non-zero 3-vector, normalised (scaled first, so that huge entries do not overflow)."""
    a = _floats(name, value, "a finite non-zero 3-vector")
    big = float(np.abs(a).max()) if a.shape == (3,) and np.all(np.isfinite(a)) else 0.0
    if not big > 0.0:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {value!r}")
    a = a / big
    return tuple(a / np.linalg.norm(a))


def _scalar_or_curve(value, name: str):
    if isinstance(value, Curve):
        if value.dim != 1:
            raise ValueError(f"{name}: a scalar Curve is needed")
        return value
    v = _floats(name, value, "a number or a scalar wdem.Curve")
    if v.shape != ():
        raise TypeError(f"{name}: expected a number or a scalar wdem.Curve, got {value!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return v


@dataclass(frozen=True)
class SurfaceCoupling:
    """Sphere-to-surface coupling (``*DEFINE_DE_TO_SURFACE_COUPLING``).

    The wall is a body of infinite radius and mass, touched with the scene's contact law
    (:mod:`wdem.interactions.law`): for the linear law normal stiffness ``SFP NORMK k_i r_i``
    (``SFP |NORMK|`` for NORMK < 0) [force/length], with ``k_i`` the sphere's bulk modulus,
    tangential stiffness ``SHEARK`` times that; for Hertz-Mindlin the sphere's moduli
    against a rigid body, times SFP. DAMP, FRICS and FRICD replace the law's damping, friction
    and rolling resistance; ``contact=`` gives the wall a whole law of its own instead.

    Args:
        fric_s: FRICS, Coulomb friction coefficient [-]. In ``"perimeter"`` mode the friction
            force acts at the contact point (torque on the sphere); in ``"node_to_surface"``
            mode it is the static coefficient FS, applied at the centre.
        fric_d: FRICD. ``"perimeter"``: rolling-resistance coefficient (torque
            ``FRICD |F_n| r`` against the sphere's spin relative to the wall) [-];
            ``"node_to_surface"``: the dynamic friction coefficient FD [-].
        damp: DAMP, normal and tangential damping as a ratio of critical, in [0, 1] [-].
        bsort: BSORT, accepted for LS-DYNA input compatibility: wdem searches walls together
            with the particle lists, and safe mode (the default) re-searches before any
            sphere can have moved into an unseen triangle, so no interval is needed.
        belt_velocity: LCVX/Y/Z, the surface's transport velocity [length/time]: a constant
            3-vector, a :class:`wdem.Curve` of 3-vectors, or three scalar curves/constants.
            Only its part tangent to the surface acts (a conveyor belt).
        mode: ``"perimeter"`` (default) or ``"node_to_surface"``.
        sfp: SFP, penalty stiffness scale [-] (> 0).
        decay: DC, exponential decay of node-to-surface friction with sliding speed:
            ``mu = FD + (FS - FD) exp(-DC |v_t|)`` [time/length].
        contact: a contact law of the scene's class (:class:`wdem.ContactModel`,
            :class:`wdem.HertzMindlin`) whose parameters the wall uses in place of FRICS, FRICD
            and DAMP (which must then be left at 0); its stiffness is still scaled by SFP. A
            plane and a mesh wall with ``contact=`` the scene's law give the same contact.
        spheres: the SLAVE set: only these spheres touch the wall, as sphere ids (returned by
            :meth:`wdem.Scene.add_spheres`), a :class:`wdem.Material` or a sequence of
            materials (every sphere of those materials, injected ones too); None: all.
    """

    fric_s: float = 0.0
    fric_d: float = 0.0
    damp: float = 0.0
    bsort: int | None = None
    belt_velocity: Any = None
    mode: str = "perimeter"
    sfp: float = 1.0
    decay: float = 0.0
    contact: Any = None
    spheres: Any = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("fric_s", "fric_d", "damp", "sfp", "decay"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise ValueError(f"SurfaceCoupling.{name} must be a finite number, got {v!r}")
        if self.fric_s < 0.0 or self.fric_d < 0.0:
            raise ValueError("SurfaceCoupling: fric_s and fric_d must be >= 0")
        if not 0.0 <= self.damp <= 1.0:
            raise ValueError(f"SurfaceCoupling.damp is a ratio of critical damping in [0, 1], got {self.damp}")
        if self.sfp <= 0.0:
            raise ValueError(f"SurfaceCoupling.sfp must be > 0, got {self.sfp}")
        if self.decay < 0.0:
            raise ValueError(f"SurfaceCoupling.decay must be >= 0, got {self.decay}")
        if not isinstance(self.mode, str) or self.mode not in _MODES:
            raise ValueError(f"SurfaceCoupling.mode must be one of {_MODES}, got {self.mode!r}")
        if self.bsort is not None and (isinstance(self.bsort, (bool, np.bool_))
                                       or not isinstance(self.bsort, (int, np.integer)) or self.bsort < 1):
            raise ValueError(f"SurfaceCoupling.bsort must be an integer >= 1 or None, got {self.bsort!r}")
        if self.contact is not None:
            from .interactions.law import ContactLaw

            if not isinstance(self.contact, ContactLaw):
                raise TypeError(f"SurfaceCoupling.contact must be a contact law (wdem.ContactModel, wdem.HertzMindlin),"
                                f" got {type(self.contact).__name__}")
            if self.fric_s or self.fric_d or self.damp:
                raise ValueError("SurfaceCoupling: give fric_s/fric_d/damp or contact=, not both (contact= brings "
                                 "its own friction, rolling resistance and damping)")
            if self.node_to_surface:
                raise ValueError("SurfaceCoupling: contact= is for perimeter mode; node_to_surface takes fric_s, "
                                 "fric_d and decay")
        if self.spheres is not None:
            object.__setattr__(self, "spheres", _selection(self.spheres))
        if self.belt_velocity is not None:
            object.__setattr__(self, "belt_velocity", _vector_or_curve(self.belt_velocity, "belt_velocity"))

    @property
    def node_to_surface(self) -> bool:
        return self.mode == "node_to_surface"

    @property
    def frictional(self) -> bool:
        """Does the wall exert friction or rolling resistance?"""
        if self.contact is not None:
            return self.contact.fric > 0.0
        return self.fric_s > 0.0 or self.fric_d > 0.0


def _selection(sel):
    """A SLAVE set: a tuple of materials, or a sorted unique int64 array of sphere ids."""
    from .materials import Material

    if isinstance(sel, Material):
        return (sel,)
    if isinstance(sel, (list, tuple)) and sel and all(isinstance(m, Material) for m in sel):
        return tuple(sel)
    try:
        arr = np.asarray(sel)
    except (TypeError, ValueError):
        arr = np.asarray(None)  # ragged: refused below
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer) or arr.ndim != 1:
        raise TypeError("SurfaceCoupling.spheres must be sphere ids (a 1-D integer array), a wdem.Material or a "
                        f"list of materials, got {sel!r}")
    if arr.size and arr.min() < 0:
        raise ValueError(f"SurfaceCoupling.spheres: sphere ids must be >= 0, got {int(arr.min())}")
    out = np.unique(arr.astype(np.int64))
    out.setflags(write=False)
    return out


@dataclass
class RigidMotion:
    """Prescribed rigid motion of a wall.

    The wall's points move as ``p(t) = c + R(theta(t)) (p_0 - c) + D(t)``: a rotation by
    ``theta(t) = int_0^t omega`` about ``axis`` through ``center``, and a translation
    ``D(t) = int_0^t velocity``.

    Args:
        velocity: translation velocity [length/time]: a 3-vector or a :class:`wdem.Curve`
            of 3-vectors.
        angular_velocity: spin about ``axis`` [radian/time]: a scalar or a scalar Curve.
        axis: rotation axis direction (normalised here).
        center: a point on the rotation axis at t = 0 [length].
        function: alternatively a Python callable ``f(t) -> (velocity, angular_velocity)``
            evaluated on the host every step (no CUDA graph then; slower).
    """

    velocity: Any = (0.0, 0.0, 0.0)
    angular_velocity: Any = 0.0
    axis: tuple = (0.0, 0.0, 1.0)
    center: tuple = (0.0, 0.0, 0.0)
    function: Callable | None = None

    def __post_init__(self) -> None:
        self.velocity = _vector_or_curve(self.velocity, "RigidMotion.velocity")
        self.angular_velocity = _scalar_or_curve(self.angular_velocity, "RigidMotion.angular_velocity")
        self.axis = _unit("RigidMotion.axis", self.axis)
        c = _floats("RigidMotion.center", self.center, "a finite 3-vector")
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"RigidMotion.center must be a finite 3-vector, got {self.center!r}")
        self.center = tuple(c)
        if self.function is not None and not callable(self.function):
            raise TypeError("RigidMotion.function must be callable f(t) -> (velocity, angular_velocity)")

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        """Translation D(t) [length] and rotation angle theta(t) [radian] (host evaluation)."""
        v, w = self.velocity, self.angular_velocity
        d = v.integral(t) if isinstance(v, Curve) else np.asarray(v) * t
        th = w.integral(t) if isinstance(w, Curve) else w * t
        return np.asarray(d, dtype=np.float64), float(th)


def _load_mesh(mesh):
    import trimesh  # lazy: only scenes with meshes need it

    if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
        try:
            mesh = trimesh.load(mesh, force="mesh")
        except Exception as exc:  # trimesh raises ValueError, OSError, KeyError... by format
            raise ValueError(f"add_mesh: trimesh cannot load {mesh!r} as a triangle mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"add_mesh: expected a trimesh.Trimesh or a path trimesh can load, got {type(mesh).__name__}")
    return mesh


def clean_triangles(vertices, faces, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Validate vertex/face arrays; drop degenerate triangles with a warning."""
    v = _floats(f"{name}: vertices", vertices, "numbers of shape (n, 3)")
    try:
        f = np.asarray(faces)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: faces must be integer vertex indices of shape (m, 3), got {faces!r}") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name}: vertices must have shape (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{name}: faces must have shape (m, 3), got {f.shape}")
    if v.shape[0] == 0 or f.shape[0] == 0:
        raise ValueError(f"{name}: the mesh is empty ({v.shape[0]} vertices, {f.shape[0]} faces)")
    if not np.all(np.isfinite(v)):
        bad = int(np.argwhere(~np.isfinite(v).all(axis=1))[0][0])
        raise ValueError(f"{name}: vertex {bad} is not finite: {v[bad]}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name}: faces must be integer vertex indices")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"{name}: face indices must lie in [0, {v.shape[0] - 1}]")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    bad = area2 <= 1e-12 * scale * scale
    if bad.any():
        warnings.warn(f"{name}: removed {int(bad.sum())} degenerate triangle(s) (zero area)", stacklevel=3)
        f = f[~bad]
        if f.shape[0] == 0:
            raise ValueError(f"{name}: every triangle is degenerate")
    return v, f.astype(np.int32)


@dataclass
class MeshWall:
    """A triangle-mesh wall as stored by :meth:`wdem.Scene.add_mesh` (two-sided shell)."""

    vertices: np.ndarray
    faces: np.ndarray
    coupling: SurfaceCoupling
    motion: RigidMotion | None = None
    deformable: bool = False
    name: str = ""

    @classmethod
    def from_mesh(cls, mesh, coupling, motion, deformable, name) -> "MeshWall":
        if isinstance(mesh, tuple) and len(mesh) == 2:
            verts, faces = mesh
        else:
            m = _load_mesh(mesh)
            verts, faces = m.vertices, m.faces
        verts, faces = clean_triangles(verts, faces, name or "add_mesh")
        if coupling is None:
            coupling = SurfaceCoupling()
        if not isinstance(coupling, SurfaceCoupling):
            raise TypeError(f"add_mesh: coupling must be a wdem.SurfaceCoupling, got {type(coupling).__name__}")
        if motion is not None and not isinstance(motion, RigidMotion):
            raise TypeError(f"add_mesh: motion must be a wdem.RigidMotion or None, got {type(motion).__name__}")
        if not isinstance(deformable, (bool, np.bool_)):
            raise TypeError(f"add_mesh: deformable must be True or False, got {deformable!r}")
        if motion is not None and deformable:
            raise ValueError("add_mesh: a wall is either moved rigidly (motion=) or deformed by the user, not both")
        return cls(verts, faces, coupling, motion, bool(deformable), name)


@dataclass
class BeamSet:
    """Beam segments (capsules) as stored by :meth:`wdem.Scene.add_beams`
    (``*DEFINE_DE_TO_BEAM_COUPLING``)."""

    points: np.ndarray
    segments: np.ndarray
    radius: np.ndarray
    coupling: SurfaceCoupling
    name: str = ""

    @classmethod
    def create(cls, points, segments, radius, coupling, name) -> "BeamSet":
        p = _floats("add_beams: points", points, "numbers of shape (n, 3)")
        try:
            s = np.asarray(segments)
        except (TypeError, ValueError):
            raise TypeError(f"add_beams: segments must be integer pairs of shape (m, 2), got {segments!r}") from None
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
            raise ValueError(f"add_beams: points must have shape (n >= 2, 3), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("add_beams: points must be finite")
        if s.ndim != 2 or s.shape[1] != 2 or s.shape[0] == 0 or not np.issubdtype(s.dtype, np.integer):
            raise ValueError(f"add_beams: segments must be integer pairs of shape (m, 2), got {s.shape}")
        if s.min() < 0 or s.max() >= p.shape[0]:
            raise ValueError(f"add_beams: segment indices must lie in [0, {p.shape[0] - 1}]")
        r = _floats("add_beams: radius", radius, "one radius or one per segment")
        if r.shape not in ((), (s.shape[0],)):
            raise ValueError(f"add_beams: radius must be one value or one per segment ({s.shape[0]}), got shape "
                             f"{r.shape}")
        r = np.broadcast_to(r, (s.shape[0],)).copy()
        if not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            raise ValueError("add_beams: radius must be finite and > 0 (one value or one per segment)")
        length = np.linalg.norm(p[s[:, 1]] - p[s[:, 0]], axis=1)
        bad = length <= 0.0
        if bad.any():
            warnings.warn(f"add_beams: removed {int(bad.sum())} zero-length segment(s)", stacklevel=3)
            s, r = s[~bad], r[~bad]
            if s.shape[0] == 0:
                raise ValueError("add_beams: every segment has zero length")
        if coupling is None:
            coupling = SurfaceCoupling()
        if not isinstance(coupling, SurfaceCoupling):
            raise TypeError("add_beams: coupling must be a wdem.SurfaceCoupling")
        return cls(p, s.astype(np.int32), r, coupling, name)
