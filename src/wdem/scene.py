"""The scene description: pure Python and numpy, validated, device-independent.

A :class:`Scene` collects spheres, walls and the contact model. ``Scene.build``
compiles it into a :class:`wdem.simulation.Simulation` holding device arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .interactions.law import ContactLaw, check_compatible
from .materials import Material
from .models import ContactModel

__all__ = ["Scene", "Plane"]


def _as_array(name: str, value, shape_tail: tuple[int, ...], n: int | None, dtype=np.float64) -> np.ndarray:
    """Convert to a float array of shape (n, *shape_tail), naming the first bad entry."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected numbers of shape (N, {', '.join(map(str, shape_tail))})") from None
    if shape_tail and arr.ndim == len(shape_tail) and n is None:
        arr = arr.reshape((1, *shape_tail)) if arr.shape == shape_tail else arr
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail or (n is not None and arr.shape[0] != n):
        want = f"({n if n is not None else 'N'}{''.join(', ' + str(s) for s in shape_tail)})"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{name}[{idx}] is not finite: {arr[idx]!r}")
    return arr


def _per_sphere(name: str, value, n: int) -> np.ndarray:
    """One value for all ``n`` spheres or one each, as a float array of shape (n,)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected one number or one per sphere ({n}), got {value!r}") from None
    if arr.shape not in ((), (n,)):
        raise ValueError(f"{name}: expected one value or shape ({n},), got shape {arr.shape}")
    return np.broadcast_to(arr, (n,))


def _check_build_options(**options) -> None:
    """The types of :meth:`Scene.build`'s options (their values are checked where they are used),
    so that a wrong one gets a wdem error before anything is compiled."""
    def is_real(v) -> bool:
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))

    def is_whole(v) -> bool:
        return is_real(v) and math.isfinite(v) and float(v) == int(v)

    for name in ("dt", "skin", "dt_safety"):
        v = options[name]
        if not (is_real(v) or (v is None and name != "dt_safety")):
            raise TypeError(f"build: {name} must be a number{' or None' if name != 'dt_safety' else ''}, got {v!r}")
    for name in ("bsort", "capacity"):
        v = options[name]
        if v is not None and not is_whole(v):
            raise TypeError(f"build: {name} must be a whole number or None, got {v!r}")
    for name in ("safe", "record_wall_forces", "orientations"):
        if not isinstance(options[name], (bool, np.bool_)):
            raise TypeError(f"build: {name} must be True or False, got {options[name]!r}")
    for name in ("use_graph", "half_list", "fast_math"):
        v = options[name]
        if v is not None and not isinstance(v, (bool, np.bool_)):
            raise TypeError(f"build: {name} must be True, False or None (automatic), got {v!r}")
    if not isinstance(options["precision"], str):
        raise TypeError(f"build: precision must be 'float32' or 'float64', got {options['precision']!r}")
    device = options["device"]
    if device is not None and not isinstance(device, str) and type(device).__name__ != "Device":
        raise TypeError(f"build: device must be a Warp device name such as 'cpu' or 'cuda:0', got {device!r}")


@dataclass(frozen=True)
class Plane:
    """An analytic, infinite, static wall: the half-space ``(x - point) . normal < 0`` is solid.

    Spheres touch it as a sphere of infinite radius (paper 2.3): normal stiffness
    ``NORMK kappa r`` (or ``|NORMK|``) [force/length], damping and friction from the scene's
    contact model.

    Attributes:
        point: a point of the plane [length].
        normal: unit normal pointing into the space the spheres occupy [-].
    """

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


class Scene:
    """A DEM scene: spheres, walls and the interaction models.

    Args:
        gravity: body acceleration [length/time^2].
        contact: the contact law (:class:`wdem.ContactModel`, LS-DYNA's
            ``*CONTROL_DISCRETE_ELEMENT``, the default; or :class:`wdem.HertzMindlin`) of every
            pair of spheres and of spheres against planes, unless a part has its own
            (``add_spheres(..., contact=)``) or a pair is overridden (:meth:`set_pair_contact`).
    """

    def __init__(self, gravity=(0.0, 0.0, -9.81), contact: ContactLaw | None = None) -> None:
        g = _as_array("Scene.gravity", gravity, (3,), None)[0]
        self.gravity = tuple(float(x) for x in g)
        if contact is None:
            contact = ContactModel()
        if not isinstance(contact, ContactLaw):
            raise TypeError(f"Scene.contact must be a contact law (wdem.ContactModel, wdem.HertzMindlin), got "
                            f"{type(contact).__name__}")
        self.contact = contact
        self.part_contacts: dict[int, ContactLaw] = {}  # material index -> its part's law
        self.pair_contacts: dict[tuple[int, int], ContactLaw] = {}  # (a, b), a <= b -> the pair's law
        self._pos: list[np.ndarray] = []
        self._vel: list[np.ndarray] = []
        self._ang: list[np.ndarray] = []
        self._rad: list[np.ndarray] = []
        self._mass: list[np.ndarray] = []
        self._inertia: list[np.ndarray] = []
        self._fixed: list[np.ndarray] = []
        self._mat_index: list[np.ndarray] = []
        self.materials: list[Material] = []
        self.planes: list[Plane] = []
        self.meshes: list = []  # wdem.structures.MeshWall
        self.beams: list = []  # wdem.structures.BeamSet
        self.constraints: list = []  # (sphere ids, mesh wall index)
        self.injections: list = []  # wdem.emitters.Injection
        self.active_region = None  # wdem.emitters.ActiveRegion
        self.bonds: list = []  # (ids, ParallelBond | ElasticBond, dim, volume), see add_bonds
        self._count = 0

    # ------------------------------------------------------------------ spheres
    @property
    def num_spheres(self) -> int:
        return self._count

    def add_spheres(
        self,
        positions,
        radii,
        material: Material,
        velocities=None,
        angular_velocities=None,
        fixed=None,
        mass=None,
        inertia=None,
        volume_form: bool = False,
        contact: ContactLaw | None = None,
    ) -> np.ndarray:
        """Add spheres (``*ELEMENT_DISCRETE_SPHERE``) and return their ids.

        Args:
            positions: (N, 3) centres [length].
            radii: (N,) or a scalar, radii [length], > 0.
            material: the spheres' :class:`~wdem.Material`.
            velocities: (N, 3) initial velocities [length/time]; default zero.
            angular_velocities: (N, 3) initial spins [1/time]; default zero. Ignored
                (must be zero) in a central-force scene (``fric = 0``).
            fixed: (N,) bool mask of spheres held in place (supports, anvils): they
                never move and act on others with infinite mass.
            mass: (N,) explicit masses [mass]; default ``4/3 pi r^3 rho`` (eq. 1).
            inertia: (N,) explicit moments of inertia [mass length^2]; default ``2/5 M r^2``.
            volume_form: ``*ELEMENT_DISCRETE_SPHERE_VOLUME``: the given ``mass`` and
                ``inertia`` are for density 1 and are multiplied by ``material.density``.
            contact: the contact law of this material's spheres (a part,
                ``*DEFINE_DE_BY_PART``): between two of them, and against planes. A pair of
                different parts takes the mean of their parameters
                (:func:`wdem.interactions.law.mixed`) unless :meth:`set_pair_contact` says
                otherwise. It must be of the scene's law class, with the same compiled
                options (``clamp_normal``, ``rolling``, ``cap``). None: the scene's law (or the
                one given for this material before).

        Returns:
            int64 array of the new spheres' ids (indices into the simulation's arrays).
        """
        if not isinstance(material, Material):
            raise TypeError(f"add_spheres: material must be a wdem.Material, got {type(material).__name__}")
        if contact is not None:
            if not isinstance(contact, ContactLaw):
                raise TypeError(f"add_spheres: contact must be a contact law (wdem.ContactModel, wdem.HertzMindlin), "
                                f"got {type(contact).__name__}")
            check_compatible([self.contact, contact], "add_spheres(contact=...)")
            if material in self.materials:
                # Materials compare by value: an equal-valued Material (another object, same fields
                # and name) is the same part, and a part has one law. Its law so far is the one given
                # before or, once spheres (or a source) use it without one, the scene's law.
                mi = self.materials.index(material)
                known = self.part_contacts.get(mi)
                if known is None and self._part_in_use(mi):
                    known = self.contact
                if known is not None and known != contact:
                    first = self.materials[mi]
                    same = "this Material" if first is material else "an equal-valued Material (another object)"
                    raise ValueError(
                        f"add_spheres: {same} {material.name or material!r} already has the contact law {known!r}; "
                        "Materials with equal fields are one part, and a part has one contact law: give the "
                        "materials different name= (e.g. wdem.Material(..., name='coarse')) to make them two parts"
                    )
        pos = _as_array("add_spheres positions", positions, (3,), None)
        n = pos.shape[0]
        if n == 0:
            raise ValueError("add_spheres: positions is empty")
        rad = _as_array("add_spheres radii", _per_sphere("add_spheres radii", radii, n), (), n)
        bad = np.flatnonzero(rad <= 0.0)
        if bad.size:
            raise ValueError(f"add_spheres radii[{bad[0]}] = {rad[bad[0]]!r}: radii must be > 0")
        vel = np.zeros((n, 3)) if velocities is None else _as_array("add_spheres velocities", velocities, (3,), n)
        ang = (
            np.zeros((n, 3))
            if angular_velocities is None
            else _as_array("add_spheres angular_velocities", angular_velocities, (3,), n)
        )
        if not (contact or self.contact).rotational and not self.rotational and np.any(ang != 0.0):
            raise ValueError(
                "add_spheres: angular_velocities given, but the contact model has fric=0 (a central force "
                "system without rotational degrees of freedom); set fric > 0 to model spin"
            )
        try:
            fix = np.zeros(n, dtype=bool) if fixed is None else np.asarray(fixed)
        except (TypeError, ValueError):
            raise ValueError(f"add_spheres fixed: expected a bool mask of shape ({n},), got {fixed!r}") from None
        if fix.shape != (n,) or fix.dtype != bool:
            raise ValueError(f"add_spheres fixed: expected a bool mask of shape ({n},), got {fix.dtype} {fix.shape}")
        moving_fixed = np.flatnonzero(fix & (np.any(vel != 0, axis=1) | np.any(ang != 0, axis=1)))
        if moving_fixed.size:
            raise ValueError(
                f"add_spheres: sphere {moving_fixed[0]} is fixed but has a nonzero velocity; fixed spheres do not move"
            )
        rho = material.density
        if volume_form and mass is None:
            raise ValueError("add_spheres(volume_form=True) needs mass= (and inertia=) given for density 1")
        if mass is None:
            m = 4.0 / 3.0 * math.pi * rad**3 * rho
        else:
            m = _as_array("add_spheres mass", _per_sphere("add_spheres mass", mass, n), (), n)
            bad = np.flatnonzero(m <= 0.0)
            if bad.size:
                raise ValueError(f"add_spheres mass[{bad[0]}] = {m[bad[0]]!r}: masses must be > 0")
            if volume_form:
                m = m * rho
        if inertia is None:
            inert = 0.4 * m * rad**2
        else:
            inert = _as_array(
                "add_spheres inertia", _per_sphere("add_spheres inertia", inertia, n), (), n
            )
            bad = np.flatnonzero(inert <= 0.0)
            if bad.size:
                raise ValueError(f"add_spheres inertia[{bad[0]}] = {inert[bad[0]]!r}: inertias must be > 0")
            if volume_form:
                inert = inert * rho
        for name, values in (("mass", m), ("inertia", inert)):
            bad = np.flatnonzero(~np.isfinite(values) | (values <= 0.0))
            if bad.size:
                k = int(bad[0])
                raise ValueError(
                    f"add_spheres: sphere {k} gets the {name} {values[k]!r} (radius {rad[k]!r}, density {rho!r}): "
                    "it over- or underflows double precision; check the units of the radii and the material"
                )
        if material not in self.materials:
            self.materials.append(material)
        mi = self.materials.index(material)
        if contact is not None:
            self.part_contacts[mi] = contact
        self._pos.append(pos.copy())
        self._vel.append(vel.copy())
        self._ang.append(ang.copy())
        self._rad.append(rad.copy())
        self._mass.append(np.array(m, dtype=np.float64))
        self._inertia.append(np.array(inert, dtype=np.float64))
        self._fixed.append(fix.copy())
        self._mat_index.append(np.full(n, mi, dtype=np.int32))
        ids = np.arange(self._count, self._count + n, dtype=np.int64)
        self._count += n
        return ids

    def _part_in_use(self, mi: int) -> bool:
        """Whether spheres or a source of part ``mi`` were added (they then have a law)."""
        if any(int(a[0]) == mi for a in self._mat_index if a.size):
            return True
        return any(inj.material == self.materials[mi] for inj in self.injections)

    @property
    def rotational(self) -> bool:
        """True when any law of the scene has friction (spheres then carry rotational DOF)."""
        return any(law.rotational for law in [self.contact, *self.part_contacts.values(),
                                               *self.pair_contacts.values()])

    def material_index(self, material: Material) -> int:
        """Index of ``material`` in :attr:`materials` (registering it if new): the part's number."""
        if not isinstance(material, Material):
            raise TypeError(f"expected a wdem.Material, got {type(material).__name__}")
        if material not in self.materials:
            self.materials.append(material)
        return self.materials.index(material)

    def set_pair_contact(self, material_a: Material, material_b: Material, model: ContactLaw) -> None:
        """Override the contact law between spheres of ``material_a`` and of ``material_b`` (in
        both orders; ``a`` may equal ``b``), e.g. a measured friction between two grain types.

        ``model`` must be of the scene's law class with the same compiled options. Without an
        override a pair of different parts takes the mean of their parameters
        (:func:`wdem.interactions.law.mixed`).
        """
        if not isinstance(model, ContactLaw):
            raise TypeError(f"set_pair_contact: model must be a contact law (wdem.ContactModel, wdem.HertzMindlin), "
                            f"got {type(model).__name__}")
        check_compatible([self.contact, model], "set_pair_contact")
        a, b = self.material_index(material_a), self.material_index(material_b)
        self.pair_contacts[(min(a, b), max(a, b))] = model

    def sphere_arrays(self) -> dict[str, np.ndarray]:
        """All spheres as numpy arrays (float64): position, velocity, angular_velocity,
        radius, mass, inertia, fixed, material, kappa (bulk modulus per sphere)."""
        if self._count == 0:
            if not self.injections:
                raise ValueError("the scene has no spheres: call Scene.add_spheres (or add_injection) first")
            return {"position": np.zeros((0, 3)), "velocity": np.zeros((0, 3)), "angular_velocity": np.zeros((0, 3)),
                    "radius": np.zeros(0), "mass": np.zeros(0), "inertia": np.zeros(0),
                    "fixed": np.zeros(0, dtype=bool), "material": np.zeros(0, dtype=np.int32), "kappa": np.zeros(0)}
        mat = np.concatenate(self._mat_index)
        kappa = np.array([m.bulk_modulus for m in self.materials])[mat]
        return {
            "position": np.concatenate(self._pos),
            "velocity": np.concatenate(self._vel),
            "angular_velocity": np.concatenate(self._ang),
            "radius": np.concatenate(self._rad),
            "mass": np.concatenate(self._mass),
            "inertia": np.concatenate(self._inertia),
            "fixed": np.concatenate(self._fixed),
            "material": mat,
            "kappa": kappa,
        }

    # ------------------------------------------------------------------- walls
    def add_plane(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)) -> int:
        """Add an infinite static plane wall; ``normal`` points into the space the spheres occupy.

        Contact uses the scene's contact model with the wall as a sphere of infinite
        radius (paper 2.3). Returns the plane's index.
        """
        p = _as_array("add_plane point", point, (3,), None)[0]
        nrm = _as_array("add_plane normal", normal, (3,), None)[0]
        big = float(np.abs(nrm).max())  # scaled first: the length of (0, 0, 1e300) overflows
        ln = float(np.linalg.norm(nrm / big)) * big if big > 0.0 else 0.0
        if ln < 1e-12:
            raise ValueError(f"add_plane: normal {tuple(nrm)} has zero length")
        self.planes.append(Plane(tuple(float(x) for x in p), tuple(float(x) for x in (nrm / big) / (ln / big))))
        return len(self.planes) - 1

    def add_mesh(self, mesh, coupling=None, motion=None, deformable: bool = False, name: str = "") -> int:
        """Add a triangle-mesh wall (``*DEFINE_DE_TO_SURFACE_COUPLING``); shells are two-sided.

        Args:
            mesh: a ``trimesh.Trimesh``, a path trimesh can load, or a ``(vertices (n, 3),
                faces (m, 3))`` tuple [length]. Degenerate triangles are removed with a warning.
            coupling: a :class:`wdem.SurfaceCoupling` (default: frictionless, undamped).
            motion: a :class:`wdem.RigidMotion` (translation, rotation about an axis), or None
                for a static wall.
            deformable: the user moves the vertices between steps with
                :meth:`Simulation.set_wall_vertices` (an outside structural solver).
            name: a label for messages and output.

        Returns the wall's index (as used by ``Simulation.wall_load`` and friends). Physics:
        :mod:`wdem.coupling.mesh`.
        """
        from .structures import MeshWall

        self.meshes.append(MeshWall.from_mesh(mesh, coupling, motion, deformable, name))
        return len(self.meshes) - 1

    def add_beams(self, points, segments, radius, coupling=None, name: str = "") -> int:
        """Add static beam segments (capsules), ``*DEFINE_DE_TO_BEAM_COUPLING``.

        Args:
            points: (n, 3) beam nodes [length].
            segments: (m, 2) node index pairs.
            radius: beam radius [length], one value or one per segment.
            coupling: a :class:`wdem.SurfaceCoupling` (penalty from the sphere, as for meshes).

        Returns the index of this beam set (as used by ``Simulation.beam_load``).
        """
        from .structures import BeamSet

        self.beams.append(BeamSet.create(points, segments, radius, coupling, name))
        return len(self.beams) - 1

    # ------------------------------------------------------------------- bonds
    def add_bonds(self, selection, model, dim: int = 3, *, volume: float | None = None) -> int:
        """Bond the selected spheres to each other (``*DEFINE_DE_BOND``, paper 2.4).

        Bonds are created once, when the scene is built, from the positions given to
        :meth:`add_spheres`, and are never searched for again; a pair with an intact bond takes
        no ordinary contact, a broken bond returns it to contact. Read the bond state through
        ``Simulation.bonds`` (:class:`wdem.bonds.system.BondSystem`).

        Args:
            selection: the spheres to bond: an index array (ids returned by :meth:`add_spheres`)
                or a bool mask over all spheres added so far.
            model: :class:`wdem.ParallelBond` (BDFORM 1: prescribed stiffnesses and strengths,
                bonds between spheres within MAXGAP; :mod:`wdem.bonds.parallel`) or
                :class:`wdem.ElasticBond` (BDFORM 2: the elastic solid of the spheres' material,
                bonds to all neighbours within BONDR; :mod:`wdem.bonds.elastic`).
            dim: 3 (solid) or 2 (plane stress: the selection is a monolayer in one plane).
            volume: ``ElasticBond`` only: the volume of the body the selection represents
                [length^3] (e.g. the mesh volume of a :func:`wdem.packing.fill` packing); None
                estimates it from the packing fraction between the centres. For ``dim=2`` the
                plate's volume (area x thickness 2 r_mean).

        Returns the index of this bond definition.
        """
        from .bonds.models import ElasticBond, ParallelBond

        if not isinstance(model, (ParallelBond, ElasticBond)):
            raise TypeError(f"add_bonds: model must be a wdem.ParallelBond or wdem.ElasticBond, got "
                            f"{type(model).__name__}")
        if isinstance(dim, (bool, np.bool_)) or not isinstance(dim, (int, np.integer)) or dim not in (2, 3):
            raise ValueError(f"add_bonds: dim must be 3 (solid) or 2 (plane stress), got {dim!r}")
        try:
            sel = np.asarray(selection)
        except (TypeError, ValueError):
            raise TypeError("add_bonds: selection must be integer sphere ids or a bool mask, got "
                            f"{selection!r}") from None
        if sel.dtype == bool:
            if sel.shape != (self._count,):
                raise ValueError(
                    f"add_bonds: a bool selection must be a mask over all {self._count} spheres added so far, "
                    f"got shape {sel.shape}; or pass the ids returned by add_spheres"
                )
            ids = np.flatnonzero(sel)
        else:
            if sel.size and not np.issubdtype(sel.dtype, np.integer):
                raise TypeError(f"add_bonds: selection must be integer sphere ids or a bool mask, got {sel.dtype}")
            ids = np.unique(sel.astype(np.int64).ravel())
        if ids.size == 0:
            raise ValueError(
                "add_bonds: the selection is empty; pass the ids returned by add_spheres (or a bool mask with at "
                "least two True entries)"
            )
        if ids[0] < 0 or ids[-1] >= self._count:
            bad = int(ids[0] if ids[0] < 0 else ids[-1])
            raise ValueError(f"add_bonds: sphere id {bad} is out of range: {self._count} spheres have been added")
        if volume is not None:
            if isinstance(model, ParallelBond):
                raise ValueError("add_bonds: volume= applies to ElasticBond only (parallel bonds need no volume)")
            if isinstance(volume, (bool, np.bool_)) or not isinstance(volume, (int, float, np.integer, np.floating)):
                raise TypeError(f"add_bonds: volume must be a number [length^3] or None, got {volume!r}")
            volume = float(volume)
            if not math.isfinite(volume) or volume <= 0.0:
                raise ValueError(f"add_bonds: volume must be a finite volume > 0 [length^3], got {volume!r}")
        self.bonds.append((ids, model, int(dim), volume))
        return len(self.bonds) - 1

    def add_constraint(self, ids, wall: int) -> None:
        """Tie spheres to mesh wall ``wall`` (``*CONTACT_CONSTRAINT_NODES_TO_SURFACE``): each keeps
        its closest point on the wall and its offset from it, moving with the wall (rigid motion
        or deformation) as part of it; they push other spheres with infinite mass.

        Args:
            ids: sphere ids (as returned by :meth:`add_spheres`).
            wall: the mesh wall's index (as returned by :meth:`add_mesh`).
        """
        idx = np.asarray(ids, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            raise ValueError("add_constraint: no sphere ids given")
        if idx.min() < 0 or idx.max() >= self._count:
            raise ValueError(f"add_constraint: sphere ids must lie in [0, {self._count - 1}]")
        if not 0 <= int(wall) < len(self.meshes):
            raise ValueError(f"add_constraint: wall {wall} is not a mesh wall of this scene ({len(self.meshes)} meshes)")
        taken = set(np.concatenate([i for i, _ in self.constraints]).tolist()) if self.constraints else set()
        if taken & set(idx.tolist()):
            raise ValueError("add_constraint: a sphere can be tied to one wall only")
        self.constraints.append((idx, int(wall)))

    # ---------------------------------------------------------- sources, regions
    def add_injection(self, center, size, mass_rate: float, rmin: float, rmax: float, material: Material,
                      velocity=(0.0, 0.0, 0.0), orientation=None, t_begin: float = 0.0, t_end: float = math.inf,
                      distribution: str = "uniform", sigma: float | None = None, seed: int = 0) -> int:
        """Add a rectangular particle source (``*DEFINE_DE_INJECTION``); returns its index.

        See :class:`wdem.emitters.Injection` for the arguments (centre and size [length],
        mass_rate [mass/time], radii [length], velocity [length/time], times [time]) and
        :mod:`wdem.emitters.kernels` for how spheres are placed (never overlapping).
        """
        from .emitters import Injection

        if material not in self.materials:
            self.materials.append(material)
        self.injections.append(Injection(center=center, size=size, mass_rate=mass_rate, rmin=rmin, rmax=rmax,
                                         material=material, velocity=velocity, orientation=orientation,
                                         t_begin=t_begin, t_end=t_end, distribution=distribution, sigma=sigma,
                                         seed=seed))
        return len(self.injections) - 1

    def add_active_region(self, lo, hi, margins=(0.0, 0.0, 0.0), outside: str = "delete") -> None:
        """Spheres whose centre leaves the box ``[lo - margins, hi + margins]`` [length] are deleted
        (their slot is reused by sources) or frozen (``outside="freeze"``: fixed where they are,
        in no contact list), at the next list rebuild (``*DEFINE_DE_ACTIVE_REGION``). One per scene."""
        from .emitters import ActiveRegion

        if self.active_region is not None:
            raise ValueError("add_active_region: a scene has one active region; it is already set")
        self.active_region = ActiveRegion(lo=lo, hi=hi, margins=margins, outside=outside)

    # ------------------------------------------------------------------- build
    def build(
        self,
        device: str = "cpu",
        dt: float | None = None,
        bsort: int | None = None,
        precision: str = "float32",
        skin: float | None = None,
        safe: bool = True,
        dt_safety: float = 0.2,
        use_graph: bool | None = None,
        half_list: bool | None = None,
        record_wall_forces: bool = False,
        capacity: int | None = None,
        orientations: bool = False,
        fast_math: bool | None = None,
        checks: str = "warn",
        threads: int | None = None,
        sort_every: int = 0,
        fast_skin: float | bool | None = None,
        partial_builds: bool | None = None,
    ):
        """Compile the scene into a :class:`~wdem.simulation.Simulation` on ``device``.

        Args:
            device: Warp device, ``"cpu"`` or ``"cuda:0"``.
            dt: time step [time]; None picks ``dt_safety`` times the critical step
                estimate (:func:`wdem.timestep.critical_time_step`), and at most the step in
                which the fastest initial sphere moves 10% of the smallest radius. A user dt
                above the estimate, or moving a sphere more than half a radius, warns.
            bsort: neighbour-list rebuild interval in steps (LS-DYNA's BSORT). None: rebuild
                only when needed (a sphere moved more than half the skin).
            precision: ``"float32"`` (default) or ``"float64"``.
            skin: extra search distance of the candidate-pair lists [length]; None: 0.2 x
                the median radius.
            safe: rebuild early when any sphere has moved more than half the skin since the
                last build, so that no contact is ever missed (default on). With
                ``safe=False`` lists are rebuilt exactly every ``bsort`` steps.
            dt_safety: fraction of the critical step used when ``dt`` is None.
            use_graph: capture the step loop in a graph and replay it (default: on; a CUDA
                graph on CUDA devices, Warp's recorded launches on the CPU).
            half_list: compute each contact once from a half neighbour list and scatter the
                forces (default on the CPU from 1000 spheres), or gather per sphere from full
                lists (default on CUDA: deterministic without atomics). Same physics either way.
            capacity: particle-pool size with sources or an active region (default: the initial
                spheres plus 1.2 times what the sources inject over finite active intervals).
            orientations: track each sphere's orientation quaternion for output
                (``sim.orientations()``, USD; :mod:`wdem.orientation`; 16 B per sphere).
            record_wall_forces: keep each sphere's total mesh-wall force and torque of the last
                step (``sim.walls.rec_f``, ``rec_t``; 24 B per sphere; for checks and output).
            fast_math: compile the CUDA contact kernels (spheres and planes, mesh walls) with
                fast math (approximate division and square roots, within 2 units in the last
                place of float32; denormals flushed to zero). Default on for CUDA devices: the
                step kernel is about 4% faster on an H100
                (``benchmarks/RESULTS.md``); ``False`` keeps IEEE-rounded division and roots.
                Ignored on the CPU (the CPU kernels are always IEEE-rounded).
            checks: health checks (:mod:`wdem.health`): ``"warn"`` (default) warns once per kind
                of fault found (initial overlaps, spheres inside walls, a soft-sphere static
                overlap at build; deep overlaps, energy rising without a source, spheres through
                walls or out of the scene while running), ``"raise"`` raises
                :class:`wdem.health.HealthError` at run time, ``"off"`` skips them. Coincident
                spheres are an error whatever the policy.
            threads: CPU threads of the step (:mod:`wdem.simulation.threads`). None (default):
                all cores the process may use (at most the environment variable
                ``WDEM_CPU_THREADS`` when set), as far as the scene has 1250 spheres per thread
                (smaller steps gain too little); while other work on the host makes the threads
                wait for each other, the step runs on one of them (it times itself and tries the
                threads again now and then). A count you name is kept. The results are bitwise
                the same for any count. Only for ``device="cpu"`` with the half list; a CUDA
                device runs one GPU thread per sphere.
            sort_every: re-sort the spheres into Z-order every ``sort_every`` steps (0, the
                default: never), for memory locality in flowing scenes (hoppers, drums) where
                neighbours drift apart in memory (:mod:`wdem.simulation.reorder`). Histories
                follow their spheres and host outputs keep the scene's order; the device arrays
                are in slot order (``sim.slot_ids``). Not for scenes with sources, an active
                region, bonds or a Newton coupling.
            fast_skin: fast lists (:mod:`wdem.neighbors`): the largest extra list margin [length]
                of a fast sphere. A sphere faster than ``skin / (2 FAST_STEPS dt)`` at a list build
                (``Simulation.FAST_STEPS``: 150 on CUDA, 50 on the CPU; it would use its half skin
                in fewer steps) gets
                the margin it needs for FAST_STEPS steps at its speed, up to this much more than
                the half skin, so that a few fast spheres (a stream falling from an orifice,
                spheres thrown off a mixer) no longer make every list be rebuilt every few steps.
                ``True``: the largest radius; at most the largest radius plus half the skin.
                False: one skin for all. None (default): one skin, and on CUDA the simulation
                switches fast lists on (the largest radius) once its lists are rebuilt often
                while few spheres are fast, and off again once most are
                (``Simulation.FAST_AUTO_BUILDS``, ``FAST_AUTO_SHARE``, ``FAST_AUTO_OFF_SHARE``;
                ``sim.fast_lists`` tells). The lists stay complete either way (safe mode); it
                changes only how often they are rebuilt and how long the fast spheres' rows are
                (in dense fast flows, such as a turning drum, longer rows cost more than the
                builds saved). Not with ``safe=False``, sources or an active region.
            partial_builds: partial list builds (:mod:`wdem.neighbors`): a build rebuilds only the
                rows of the spheres that moved since they were last listed (a quarter of their
                margin or more, ``Simulation.PARTIAL_SHARE``) and of the spheres near them, and
                copies the other rows with their contact history. In a discharging hopper or a
                collapsing column, much of the bed is at rest while the flow rebuilds the lists.
                The lists follow the pair rule of full builds, each sphere from its own
                reference position, so no contact is missed. None or False (default): every build
                rebuilds every row. Needs full lists (``half_list=False``, the default on CUDA) and
                ``safe=True``; not with sources, an active region or bonds. Combines with
                ``fast_skin``.
        """
        from .simulation import Simulation
        from .simulation.lists import fast_skin_kind_ok

        _check_build_options(device=device, dt=dt, bsort=bsort, precision=precision, skin=skin, safe=safe,
                             dt_safety=dt_safety, use_graph=use_graph, half_list=half_list,
                             record_wall_forces=record_wall_forces, capacity=capacity, orientations=orientations,
                             fast_math=fast_math)
        if not fast_skin_kind_ok(fast_skin):
            raise TypeError(f"build: fast_skin must be a length, True, False or None, got {fast_skin!r}")
        if partial_builds is not None and not isinstance(partial_builds, (bool, np.bool_)):
            raise TypeError(f"build: partial_builds must be True, False or None, got {partial_builds!r}")
        return Simulation(
            self,
            device=device,
            dt=dt,
            bsort=bsort,
            precision=precision,
            skin=skin,
            safe=safe,
            dt_safety=dt_safety,
            use_graph=use_graph,
            half_list=half_list,
            record_wall_forces=record_wall_forces,
            capacity=capacity,
            orientations=orientations,
            fast_math=fast_math,
            checks=checks,
            threads=threads,
            sort_every=sort_every,
            fast_skin=fast_skin,
            partial_builds=None if partial_builds is None else bool(partial_builds),
        )
