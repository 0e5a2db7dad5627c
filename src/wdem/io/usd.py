"""USD output: one ``UsdGeom.PointInstancer`` per scene, time-sampled, in bounded memory.

Layout of the stage (``upAxis`` Z by default, ``metersPerUnit`` as given)::

    /World                         Xform, the default prim; ``double wdem:time`` (simulated time per frame)
    /World/particles               PointInstancer
    /World/particles/prototypes    Scope holding one unit Sphere per material (displayColor per material)
    /World/walls/<name>            Mesh, one per wall given to :meth:`UsdWriter.write_mesh`
    /World/contacts                BasisCurves (``contacts=True``): the contact network, one linear
                                   two-point curve per contact (force chains)

Format choices:

* Spheres are instances of a unit-sphere prototype (one per material), placed by the
  instancer's ``positions``, sized by ``scales`` (the radius on all three axes) and, when
  given, turned by ``orientations``. A PointInstancer stores a few arrays per frame (about
  40 bytes a sphere) instead of a prim per sphere; USD viewers, Omniverse and Houdini
  instance it efficiently.
* Frames are the integer time codes 0, 1, 2, ...; the stage's ``timeCodesPerSecond`` is the
  playback rate ``fps``. The simulated time of each frame is the time-sampled
  ``/World.wdem:time``. (Time codes proportional to simulated time would play a 1 s run in
  1 s of wall time whatever the output interval, and viewers step their timelines in whole
  codes.)
* The schema's ``velocities`` attribute is not authored: renderers read it as units per second
  of time code, to extrapolate positions for motion blur, which the simulated velocity is
  not. The speed ``|v|`` [length/time] is the per-instance primvar ``primvars:speed``; any
  user array is ``primvars:<name>`` (``vertex`` interpolation: one value per instance).
* The integer arrays ``ids`` and ``protoIndices`` are written at the first frame of each chunk
  and whenever they change (a different count, or different spheres); USD holds integer
  values between samples. Floating-point arrays (``positions``, ``scales``, ``extent``,
  ``orientations``, primvars) are written every frame: USD interpolates them linearly between
  samples, which would blur a change and, even between equal samples, move values by a
  rounding error. While the radii stay the same, every frame's ``scales`` sample shares one
  array in memory. Every frame may have its own count.
* Long runs are split into chunks, stitched with USD value clips: each chunk of at most
  ``chunk_frames`` frames (or about ``chunk_bytes`` of array data) is its own ``.usdc`` layer in
  ``<stem>_clips/``, saved and released when full, so the writer's memory stays bounded by one
  chunk. The root layer holds the prims, their constant values and the clip metadata on
  ``/World`` (asset paths, the active clip per frame range, an identity time mapping, and a
  manifest layer declaring the clipped attributes); it is re-saved with every finished chunk,
  so the output can be opened while the run goes on, and survives a crash up to the last
  finished chunk. Sublayers cannot stitch time samples: USD takes all the samples of an
  attribute from the strongest layer that has any. ``chunk_frames=None, chunk_bytes=None``
  writes everything into the root layer instead (memory then grows with the run).
* Mesh walls keep a fixed topology (``subdivisionScheme = "none"``, flat faces); their points
  are either static (a default value) or time-sampled per frame.
* The contact network (``UsdWriter(contacts=True)`` or :meth:`UsdWriter.write_contacts`,
  from :meth:`wdem.Simulation.contacts`) is a ``BasisCurves`` prim of linear curves of two
  points each, from the centre of sphere i to the centre of sphere j (to the contact point for
  a wall), time-sampled like the particles. Its ``widths`` (``uniform``: one per curve) are
  ``contact_width`` times the contact's normal force over the frame's mean repulsive normal
  force (clipped to ``[0, 4]``), so thick curves are the strong chains; ``primvars:force_n``
  holds the signed normal force [force] per curve.
* ``pxr`` (the ``usd-core`` package) is imported only when a writer is created.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["UsdWriter"]

log = logging.getLogger("wdem.io")

WORLD = "/World"
TIME_ATTR = "wdem:time"
# prototype colours, cycled over materials (linear RGB)
_PALETTE = (
    (0.80, 0.52, 0.25),
    (0.25, 0.48, 0.80),
    (0.40, 0.72, 0.35),
    (0.78, 0.30, 0.33),
    (0.58, 0.44, 0.78),
    (0.86, 0.78, 0.30),
    (0.33, 0.72, 0.72),
    (0.60, 0.60, 0.60),
)


def _pxr() -> SimpleNamespace:
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("wdem.io.UsdWriter needs the USD Python bindings: pip install usd-core") from exc
    return SimpleNamespace(Gf=Gf, Sdf=Sdf, Tf=Tf, Usd=Usd, UsdGeom=UsdGeom, Vt=Vt)


@dataclass
class _Chunk:
    layer: Any  # Sdf.Layer receiving the time samples
    index: int  # chunk number; -1: the root layer (no chunking)
    first: int  # first frame
    frames: int = 0
    nbytes: int = 0
    specs: set = field(default_factory=set)  # attribute paths with a spec in this layer


def _as_points(name: str, value, n: int | None = None) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = f"({n if n is not None else 'N'}, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _per_particle(name: str, value, n: int, dtype) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = np.full(n, arr, dtype=dtype)
    arr = np.ascontiguousarray(arr, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return arr


def simulation_ids(sim) -> np.ndarray:
    """Persistent sphere ids of a simulation: ``sim.ids()`` where the simulation tracks them,
    otherwise the sphere index (the id :meth:`wdem.Scene.add_spheres` returned)."""
    ids = getattr(sim, "ids", None)
    if ids is not None:
        return np.asarray(ids() if callable(ids) else ids, dtype=np.int64)
    return np.arange(sim.positions().shape[0], dtype=np.int64)


def simulation_materials(sim) -> np.ndarray:
    """Material index of every sphere (the order of ``sim.materials``)."""
    return np.asarray(sim.material_indices(), dtype=np.int32)


def simulation_walls(sim) -> list[tuple[str, np.ndarray, bool, int]]:
    """Mesh walls of a simulation: (label, faces (F, 3), moving, index); the vertices are
    ``sim.wall_vertices(index)``. Moving: a prescribed motion or deformable."""
    walls = getattr(sim, "walls", None)
    if walls is None:
        return []
    return [(w.name or f"wall_{k}", np.asarray(w.faces), w.motion is not None or bool(w.deformable), k)
            for k, w in enumerate(walls.meshes)]


def material_names(materials: Sequence) -> list[str]:
    """Labels of materials for outputs: ``material.name`` or ``material_<k>``."""
    return [getattr(m, "name", "") or f"material_{k}" for k, m in enumerate(materials)]


class UsdWriter:
    """Write particle frames (and mesh walls) to a USD stage with a PointInstancer.

    Args:
        path: the root layer, ``.usdc`` or ``.usd`` (binary crate), or ``.usda`` (text; the
            chunks are binary either way). Overwritten.
        prototypes: the number of prototypes, or their names (one sphere per material;
            names are made valid USD identifiers).
        fps: playback rate, time codes (frames) per second of wall-clock playback.
        chunk_frames: frames per chunk layer (value clip); ``None``: no frame limit.
        chunk_bytes: start a new chunk once the current one holds about this many bytes of
            array data; ``None``: no size limit. Both ``None``: one layer, no clips.
        up_axis: ``"Z"`` or ``"Y"``, the stage's up axis.
        meters_per_unit: stage metadata: metres per length unit of the simulation (1.0 for SI,
            0.001 for mm).
        colors: RGB per prototype in [0, 1]; default a fixed palette.
        orientation_precision: ``"half"``: ``orientations`` (``quath[]``, read by every USD
            consumer), or ``"float"``: ``orientationsf`` (``quatf[]``, needs a recent USD).
        contacts: :meth:`write_frame` also writes the contact network (``/World/contacts``).
        contact_width: curve width at the mean normal force [length]; default (None) half the
            mean radius of the first frame with contacts.

    Use as a context manager, or call :meth:`close`. Frames must come in increasing
    simulated time; a call with the time of the last frame adds to that frame.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        prototypes: int | Sequence[str] = 1,
        *,
        fps: float = 24.0,
        chunk_frames: int | None = 250,
        chunk_bytes: int | None = 256 * 2**20,
        up_axis: str = "Z",
        meters_per_unit: float = 1.0,
        colors: Sequence[Sequence[float]] | None = None,
        orientation_precision: str = "half",
        contacts: bool = False,
        contact_width: float | None = None,
    ) -> None:
        px = self._px = _pxr()
        self.path = Path(path)
        if self.path.suffix not in (".usd", ".usdc", ".usda"):
            raise ValueError(f"UsdWriter: path must end in .usd, .usdc or .usda, got {str(path)!r}")
        fps = float(fps)
        if not math.isfinite(fps) or fps <= 0.0:
            raise ValueError(f"UsdWriter: fps must be finite and > 0, got {fps!r}")
        for label, v in (("chunk_frames", chunk_frames), ("chunk_bytes", chunk_bytes)):
            if v is not None and int(v) < 1:
                raise ValueError(f"UsdWriter: {label} must be >= 1 or None, got {v!r}")
        self.chunk_frames = None if chunk_frames is None else int(chunk_frames)
        self.chunk_bytes = None if chunk_bytes is None else int(chunk_bytes)
        self.chunked = self.chunk_frames is not None or self.chunk_bytes is not None
        if up_axis not in ("Y", "Z"):
            raise ValueError(f"UsdWriter: up_axis must be 'Y' or 'Z', got {up_axis!r}")
        if orientation_precision not in ("half", "float"):
            raise ValueError(
                f"UsdWriter: orientation_precision must be 'half' or 'float', got {orientation_precision!r}")
        self._orient_name = "orientations" if orientation_precision == "half" else "orientationsf"
        self.contacts = bool(contacts)
        if contact_width is not None and not (math.isfinite(float(contact_width)) and float(contact_width) > 0.0):
            raise ValueError(f"UsdWriter: contact_width must be finite and > 0 [length], got {contact_width!r}")
        self.contact_width = None if contact_width is None else float(contact_width)
        self._curves = None

        if isinstance(prototypes, (int, np.integer)):
            if int(prototypes) < 1:
                raise ValueError(f"UsdWriter: need at least one prototype, got {prototypes!r}")
            names = [f"material_{k}" for k in range(int(prototypes))]
        else:
            names = [str(s) for s in prototypes]
            if not names:
                raise ValueError("UsdWriter: prototypes is empty")
        self.prototype_names = self._unique_identifiers(names)
        n_proto = len(self.prototype_names)
        if colors is None:
            colors = [_PALETTE[k % len(_PALETTE)] for k in range(n_proto)]
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != (n_proto, 3):
            raise ValueError(f"UsdWriter: colors: expected shape ({n_proto}, 3), got {colors.shape}")

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._clip_dir = self.path.parent / f"{self.path.stem}_clips"
        if self.chunked:
            self._clip_dir.mkdir(exist_ok=True)
            for old in self._clip_dir.glob(f"{self.path.stem}.*.usdc"):  # chunks of an earlier run
                old.unlink()

        Usd, UsdGeom, Sdf = px.Usd, px.UsdGeom, px.Sdf
        stage = self._stage = Usd.Stage.CreateNew(str(self.path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(0.0)
        stage.GetRootLayer().documentation = "wdem particle output: frames are time codes 0, 1, ...; " \
            f"simulated time in {WORLD}.{TIME_ATTR}"
        world = UsdGeom.Xform.Define(stage, WORLD)
        stage.SetDefaultPrim(world.GetPrim())
        t_attr = world.GetPrim().CreateAttribute(TIME_ATTR, Sdf.ValueTypeNames.Double, custom=True)
        t_attr.SetDocumentation("simulated time of the frame [time]")

        self.instancer_path = f"{WORLD}/particles"
        pi = UsdGeom.PointInstancer.Define(stage, self.instancer_path)
        for create in (pi.CreatePositionsAttr, pi.CreateScalesAttr, pi.CreateIdsAttr, pi.CreateProtoIndicesAttr,
                       pi.CreateExtentAttr):
            create()  # declared without a value: a default would hide the clips' samples
        UsdGeom.PrimvarsAPI(pi.GetPrim()).CreatePrimvar("speed", Sdf.ValueTypeNames.FloatArray,
                                                        UsdGeom.Tokens.vertex)
        UsdGeom.Scope.Define(stage, f"{self.instancer_path}/prototypes")
        rel = pi.CreatePrototypesRel()
        for name, rgb in zip(self.prototype_names, colors):
            sphere = UsdGeom.Sphere.Define(stage, f"{self.instancer_path}/prototypes/{name}")
            sphere.CreateRadiusAttr(1.0)
            sphere.CreateExtentAttr(px.Vt.Vec3fArray([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)]))
            sphere.CreateDisplayColorAttr(px.Vt.Vec3fArray([tuple(float(c) for c in rgb)]))
            rel.AddTarget(sphere.GetPath())
        self._instancer = pi

        self._types = {  # attribute name on the instancer -> Sdf type
            "positions": Sdf.ValueTypeNames.Point3fArray,
            "scales": Sdf.ValueTypeNames.Float3Array,
            "ids": Sdf.ValueTypeNames.Int64Array,
            "protoIndices": Sdf.ValueTypeNames.IntArray,
            "extent": Sdf.ValueTypeNames.Float3Array,
            "orientations": Sdf.ValueTypeNames.QuathArray,
            "orientationsf": Sdf.ValueTypeNames.QuatfArray,
            "primvars:speed": Sdf.ValueTypeNames.FloatArray,
        }
        self._times: list[float] = []
        self._chunks: list[tuple[str, int, int]] = []  # (asset path, first frame, last frame)
        self._clipped: dict[str, Any] = {}  # attribute path -> Sdf type, for the manifest
        self._sparse: dict[str, tuple[np.ndarray, int]] = {}  # name -> (last value, its chunk index)
        self._scales = None  # (radii, their Vt scales array), shared by the frames while unchanged
        self._meshes: dict[str, dict] = {}
        self._sim_walls: dict[int, str] = {}  # simulation wall index -> mesh name
        self._manifest = None
        self._chunk: _Chunk | None = None
        self._closed = False
        if not self.chunked:
            self._chunk = _Chunk(stage.GetRootLayer(), -1, 0)
        log.info("wdem: USD output to %s (%d prototypes, %s)", self.path, n_proto,
                 f"chunks of {self.chunk_frames} frames / {self.chunk_bytes} bytes" if self.chunked else "one layer")

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_simulation(cls, path: str | os.PathLike, sim, **kwargs) -> "UsdWriter":
        """A writer with one prototype per material of ``sim`` (named after the materials)."""
        return cls(path, material_names(sim.materials), **kwargs)

    def __enter__(self) -> "UsdWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------- properties
    @property
    def frames(self) -> int:
        """Frames written so far."""
        return len(self._times)

    @property
    def times(self) -> list[float]:
        """Simulated time of every frame written [time]."""
        return list(self._times)

    # ----------------------------------------------------------------- writing
    def write_frame(self, sim, *, orientations=None, primvars: Mapping[str, Any] | None = None,
                    walls: bool = True, contacts: bool | None = None) -> int:
        """Write the current state of a :class:`wdem.Simulation` as the frame at ``sim.time``.

        Positions, radii (as scales), ids, materials (as prototype indices) and the speed
        primvar come from ``sim``; ``orientations`` and ``primvars`` are passed to :meth:`write`.
        With ``walls``, the simulation's mesh walls are written too (:meth:`write_mesh`, named
        after the walls): static ones once, moving or deformable ones every frame.
        ``contacts`` (default: the writer's option) writes the contact network too
        (:meth:`write_contacts`). Returns the frame's time code.
        """
        if orientations is None and callable(getattr(sim, "orientations", None)):
            orientations = sim.orientations()  # None unless built with orientations=True
        frame = self.write(sim.time, sim.positions(), sim.radii(), ids=simulation_ids(sim),
                           proto_indices=simulation_materials(sim), orientations=orientations,
                           velocities=sim.velocities(), primvars=primvars)
        if walls:
            for label, faces, moving, k in simulation_walls(sim):
                name = self._sim_walls.get(k)
                if name is None:
                    taken = set(self._meshes) | set(self._sim_walls.values())
                    name = base = self._px.Tf.MakeValidIdentifier(label)
                    j = 1
                    while name in taken:
                        name, j = f"{base}_{j}", j + 1
                    self._sim_walls[k] = name
                    self.write_mesh(name, sim.wall_vertices(k), faces, time=sim.time if moving else None)
                elif moving:
                    self.write_mesh(name, sim.wall_vertices(k), time=sim.time)
        if self.contacts if contacts is None else contacts:
            from ..analysis.contacts import contact_segments

            net = sim.contacts()
            if self.contact_width is None and len(net):
                self.contact_width = 0.5 * float(np.mean(sim.radii()))
            self.write_contacts(sim.time, contact_segments(net, sim), net.fn)
        return frame

    def write_contacts(self, time: float, segments, force_n) -> int:
        """Write M contacts as the frame's ``/World/contacts`` curves.

        Args:
            time: simulated time [time] (the current frame or a new one).
            segments: (M, 2, 3) end points [length] (:func:`wdem.analysis.contacts.contact_segments`).
            force_n: (M,) signed normal forces [force]: the widths and ``primvars:force_n``.

        Returns the frame's time code.
        """
        self._check_open()
        px = self._px
        Vt, Sdf, UsdGeom = px.Vt, px.Sdf, px.UsdGeom
        seg = np.ascontiguousarray(segments, dtype=np.float32)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3):
            raise ValueError(f"write_contacts segments: expected shape (M, 2, 3), got {seg.shape}")
        m = seg.shape[0]
        fn = np.ascontiguousarray(force_n, dtype=np.float32).reshape(-1)
        if fn.shape != (m,):
            raise ValueError(f"write_contacts force_n: expected {m} values, got shape {fn.shape}")
        path = f"{WORLD}/contacts"
        if self._curves is None:
            curves = UsdGeom.BasisCurves.Define(self._stage, path)
            curves.CreateTypeAttr(UsdGeom.Tokens.linear)
            curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
            for create in (curves.CreatePointsAttr, curves.CreateCurveVertexCountsAttr, curves.CreateWidthsAttr,
                           curves.CreateExtentAttr):
                create()  # declared without a value: a default would hide the clips' samples
            curves.SetWidthsInterpolation(UsdGeom.Tokens.uniform)
            curves.CreateDisplayColorAttr(Vt.Vec3fArray([(0.85, 0.2, 0.1)]))
            UsdGeom.PrimvarsAPI(curves.GetPrim()).CreatePrimvar("force_n", Sdf.ValueTypeNames.FloatArray,
                                                                UsdGeom.Tokens.uniform)
            self._curves = curves
        frame = self._frame(time)
        width = self.contact_width if self.contact_width is not None else 1.0
        pos = fn[fn > 0.0]
        mean = float(pos.mean()) if pos.size else 1.0
        widths = (width * np.clip(fn / mean, 0.0, 4.0)).astype(np.float32)
        pts = seg.reshape(2 * m, 3)
        ext = np.stack([pts.min(axis=0), pts.max(axis=0)]) if m else np.zeros((2, 3), np.float32)
        self._set(path, "points", frame, Vt.Vec3fArray.FromNumpy(pts), pts.nbytes, Sdf.ValueTypeNames.Point3fArray)
        self._set(path, "curveVertexCounts", frame, Vt.IntArray.FromNumpy(np.full(m, 2, dtype=np.int32)), 4 * m,
                  Sdf.ValueTypeNames.IntArray)
        self._set(path, "widths", frame, Vt.FloatArray.FromNumpy(widths), widths.nbytes, Sdf.ValueTypeNames.FloatArray)
        self._set(path, "primvars:force_n", frame, Vt.FloatArray.FromNumpy(fn), fn.nbytes,
                  Sdf.ValueTypeNames.FloatArray)
        self._set(path, "extent", frame, Vt.Vec3fArray.FromNumpy(ext.astype(np.float32)), 24,
                  Sdf.ValueTypeNames.Float3Array)
        return frame

    def write(
        self,
        time: float,
        positions,
        radii,
        *,
        ids=None,
        proto_indices=None,
        orientations=None,
        velocities=None,
        primvars: Mapping[str, Any] | None = None,
    ) -> int:
        """Write one frame of N spheres (N may differ from frame to frame).

        Args:
            time: simulated time [time]; not earlier than the last frame's (equal: same frame).
            positions: (N, 3) centres [length].
            radii: (N,) or a scalar, radii [length].
            ids: (N,) int persistent ids; default ``0 .. N-1``.
            proto_indices: (N,) int prototype (material) index per sphere; default 0.
            orientations: (N, 4) unit quaternions ``(x, y, z, w)`` (Warp's order); omitted when None.
            velocities: (N, 3) [length/time]; their magnitude becomes ``primvars:speed``.
            primvars: name -> per-sphere array ((N,) float, int or bool, or (N, 3) float),
                written as ``primvars:<name>``.

        Returns the frame's time code.
        """
        self._check_open()
        Vt = self._px.Vt
        pos = _as_points("write positions", positions)
        n = pos.shape[0]
        r = _per_particle("write radii", radii, n, np.float32)
        idv = np.arange(n, dtype=np.int64) if ids is None else _per_particle("write ids", ids, n, np.int64)
        proto = (np.zeros(n, dtype=np.int32) if proto_indices is None
                 else _per_particle("write proto_indices", proto_indices, n, np.int32))
        if n and (proto.min() < 0 or proto.max() >= len(self.prototype_names)):
            raise ValueError(f"write proto_indices: values must lie in [0, {len(self.prototype_names)}), "
                             f"got [{proto.min()}, {proto.max()}]")
        quat = None
        if orientations is not None:
            quat = np.ascontiguousarray(orientations, dtype=np.float16 if self._orient_name == "orientations"
                                        else np.float32)
            if quat.shape != (n, 4):
                raise ValueError(f"write orientations: expected shape ({n}, 4), got {quat.shape}")
        speed = None
        if velocities is not None:
            v = _as_points("write velocities", velocities, n)
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        extra = self._convert_primvars(primvars or {}, n, has_speed=speed is not None)

        frame = self._frame(time)
        path = self.instancer_path
        self._set(path, "positions", frame, Vt.Vec3fArray.FromNumpy(pos), pos.nbytes)
        if n:
            lo, hi = (pos - r[:, None]).min(axis=0), (pos + r[:, None]).max(axis=0)
        else:
            lo = hi = np.zeros(3, dtype=np.float32)
        self._set(path, "extent", frame, Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)), 24)
        if self._scales is None or not np.array_equal(self._scales[0], r):
            self._scales = (r.copy(), Vt.Vec3fArray.FromNumpy(np.repeat(r[:, None], 3, axis=1)))
        self._set(path, "scales", frame, self._scales[1], 3 * r.nbytes)
        self._set_sparse("ids", frame, idv, Vt.Int64Array.FromNumpy)
        self._set_sparse("protoIndices", frame, proto, Vt.IntArray.FromNumpy)
        if quat is not None:
            factory = Vt.QuathArray if self._orient_name == "orientations" else Vt.QuatfArray
            self._set(path, self._orient_name, frame, factory.FromNumpy(quat), quat.nbytes)
        if speed is not None:
            self._set(path, "primvars:speed", frame, Vt.FloatArray.FromNumpy(speed), speed.nbytes)
        for name, (value, nbytes) in extra.items():
            self._set(path, name, frame, value, nbytes)
        return frame

    def write_mesh(self, name: str, points, faces=None, time: float | None = None) -> None:
        """Write a wall mesh ``/World/walls/<name>`` (a ``UsdGeom.Mesh``).

        Args:
            name: a valid USD identifier, unique per wall.
            points: (M, 3) vertex positions [length].
            faces: (F, k) vertex indices per face (triangles: k = 3), or a list of polygons of
                varying size; required on the first call, afterwards None or the same topology.
            time: None: static points (the default value); otherwise the simulated time
                [time] of the frame whose sample this is (the current frame or a new one).
                A wall is either static or animated.
        """
        self._check_open()
        px = self._px
        if not px.Tf.IsValidIdentifier(name):
            raise ValueError(
                f"write_mesh: {name!r} is not a valid USD identifier (try {px.Tf.MakeValidIdentifier(name)!r})")
        pts = _as_points(f"write_mesh({name!r}) points", points)
        info = self._meshes.get(name)
        prim_path = f"{WORLD}/walls/{name}"
        if info is None:
            if faces is None:
                raise ValueError(f"write_mesh({name!r}): the first call needs faces")
            counts, indices = self._topology(name, faces, pts.shape[0])
            if not self._meshes:
                px.UsdGeom.Xform.Define(self._stage, f"{WORLD}/walls")
            mesh = px.UsdGeom.Mesh.Define(self._stage, prim_path)
            mesh.CreateFaceVertexCountsAttr(px.Vt.IntArray.FromNumpy(counts))
            mesh.CreateFaceVertexIndicesAttr(px.Vt.IntArray.FromNumpy(indices))
            mesh.CreateSubdivisionSchemeAttr(px.UsdGeom.Tokens.none)
            mesh.CreateDoubleSidedAttr(True)
            mesh.CreateDisplayColorAttr(px.Vt.Vec3fArray([(0.55, 0.57, 0.6)]))
            info = self._meshes[name] = {"counts": counts, "indices": indices, "n": pts.shape[0],
                                         "animated": time is not None, "mesh": mesh}
            if time is not None:
                mesh.CreatePointsAttr()  # declared without a value: a default would hide the clips' samples
                mesh.CreateExtentAttr()
        else:
            if faces is not None:
                counts, indices = self._topology(name, faces, pts.shape[0])
                if not (np.array_equal(counts, info["counts"]) and np.array_equal(indices, info["indices"])):
                    raise ValueError(f"write_mesh({name!r}): the topology must stay the same (use another name)")
            if pts.shape[0] != info["n"]:
                raise ValueError(f"write_mesh({name!r}): expected {info['n']} points, got {pts.shape[0]}")
            if (time is not None) != info["animated"]:
                kind = "animated" if info["animated"] else "static"
                raise ValueError(f"write_mesh({name!r}): the wall is {kind}; a wall is either static (time=None) "
                                 "or animated (a time on every call)")
        ext = np.stack([pts.min(axis=0), pts.max(axis=0)]) if pts.shape[0] else np.zeros((2, 3), np.float32)
        if time is None:
            info["mesh"].GetPointsAttr().Set(px.Vt.Vec3fArray.FromNumpy(pts))
            info["mesh"].GetExtentAttr().Set(px.Vt.Vec3fArray.FromNumpy(ext))
            return
        frame = self._frame(time)
        self._set(prim_path, "points", frame, px.Vt.Vec3fArray.FromNumpy(pts), pts.nbytes,
                  px.Sdf.ValueTypeNames.Point3fArray)
        self._set(prim_path, "extent", frame, px.Vt.Vec3fArray.FromNumpy(ext), 24, px.Sdf.ValueTypeNames.Float3Array)

    def close(self) -> None:
        """Save the last chunk and the root layer; further writes raise. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.chunked:
            self._finish_chunk()
        self._stage.SetEndTimeCode(float(max(0, len(self._times) - 1)))
        self._stage.GetRootLayer().Save()
        log.info("wdem: wrote %d frames to %s (%d chunks)", len(self._times), self.path, len(self._chunks))
        self._chunk = None
        self._manifest = None
        self._instancer = None
        self._curves = None
        self._meshes.clear()
        self._stage = None

    # --------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"UsdWriter({str(self.path)!r}) is closed")

    def _unique_identifiers(self, names: Sequence[str]) -> list[str]:
        out: list[str] = []
        for name in names:
            base = self._px.Tf.MakeValidIdentifier(name or "material")
            ident, k = base, 1
            while ident in out:
                ident, k = f"{base}_{k}", k + 1
            out.append(ident)
        return out

    def _topology(self, name: str, faces, n_points: int) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(faces, np.ndarray) and faces.ndim == 2:
            arr = np.asarray(faces, dtype=np.int64)
            counts = np.full(arr.shape[0], arr.shape[1], dtype=np.int32)
            indices = arr.reshape(-1)
        else:
            polys = [np.asarray(f, dtype=np.int64).reshape(-1) for f in faces]
            counts = np.array([len(p) for p in polys], dtype=np.int32)
            indices = np.concatenate(polys) if polys else np.zeros(0, np.int64)
        if counts.size and counts.min() < 3:
            raise ValueError(f"write_mesh({name!r}): every face needs at least 3 vertices")
        if indices.size and (indices.min() < 0 or indices.max() >= n_points):
            raise ValueError(f"write_mesh({name!r}): face indices must lie in [0, {n_points})")
        return counts, indices.astype(np.int32)

    def _convert_primvars(self, primvars: Mapping[str, Any], n: int, has_speed: bool) -> dict[str, tuple[Any, int]]:
        px = self._px
        Vt, T = px.Vt, px.Sdf.ValueTypeNames
        out = {}
        for name, value in primvars.items():
            if not px.Tf.IsValidIdentifier(name):
                raise ValueError(f"write primvars: {name!r} is not a valid USD identifier")
            if name == "speed" and has_speed:
                raise ValueError("write primvars: 'speed' is written from velocities; use another name")
            arr = np.asarray(value)
            if arr.shape[:1] != (n,) or arr.ndim not in (1, 2) or (arr.ndim == 2 and arr.shape[1] != 3):
                raise ValueError(f"write primvars[{name!r}]: expected shape ({n},) or ({n}, 3), got {arr.shape}")
            if arr.ndim == 2:
                if not np.issubdtype(arr.dtype, np.floating):
                    raise TypeError(f"write primvars[{name!r}]: (N, 3) arrays must be floating point")
                a = np.ascontiguousarray(arr, dtype=np.float32)
                typ, vt = T.Float3Array, Vt.Vec3fArray.FromNumpy(a)
            elif arr.dtype == np.bool_:
                a = np.ascontiguousarray(arr)
                typ, vt = T.BoolArray, Vt.BoolArray.FromNumpy(a)
            elif np.issubdtype(arr.dtype, np.integer):
                a = np.ascontiguousarray(arr, dtype=np.int32)
                typ, vt = T.IntArray, Vt.IntArray.FromNumpy(a)
            elif np.issubdtype(arr.dtype, np.floating):
                a = np.ascontiguousarray(arr, dtype=np.float32)
                typ, vt = T.FloatArray, Vt.FloatArray.FromNumpy(a)
            else:
                raise TypeError(f"write primvars[{name!r}]: unsupported dtype {arr.dtype}")
            attr = f"primvars:{name}"
            known = self._types.get(attr)
            if known is None:
                px.UsdGeom.PrimvarsAPI(self._instancer.GetPrim()).CreatePrimvar(name, typ, px.UsdGeom.Tokens.vertex)
                self._types[attr] = typ
            elif known != typ:
                raise TypeError(f"write primvars[{name!r}]: type {typ} differs from the earlier frames' {known}")
            out[attr] = (vt, a.nbytes)
        return out

    def _frame(self, time: float) -> int:
        """The frame (time code) for a simulated time: the last frame or a new one."""
        t = float(time)
        if not math.isfinite(t):
            raise ValueError(f"UsdWriter: time must be finite, got {time!r}")
        if self._times:
            last = self._times[-1]
            if t == last:
                return len(self._times) - 1
            if t < last:
                raise ValueError(f"UsdWriter: frames must come in increasing time: {t!r} after {last!r}")
        if self._chunk is None or self._chunk_full():
            self._next_chunk()
        frame = len(self._times)
        self._times.append(t)
        self._chunk.frames += 1
        self._set(WORLD, TIME_ATTR, frame, t, 8, self._px.Sdf.ValueTypeNames.Double)
        return frame

    def _chunk_full(self) -> bool:
        c = self._chunk
        return self.chunked and c.frames > 0 and (
            (self.chunk_frames is not None and c.frames >= self.chunk_frames)
            or (self.chunk_bytes is not None and c.nbytes >= self.chunk_bytes)
        )

    def _chunk_file(self, index: int) -> Path:
        return self._clip_dir / f"{self.path.stem}.{index:05d}.usdc"

    def _next_chunk(self) -> None:
        if self._chunk is not None:
            self._finish_chunk()
        index = len(self._chunks)
        layer = self._px.Sdf.Layer.CreateNew(str(self._chunk_file(index)))
        self._chunk = _Chunk(layer, index, len(self._times))

    def _finish_chunk(self) -> None:
        """Save the current chunk, release it, and re-save the manifest and the root layer."""
        c = self._chunk
        if c is None or c.frames == 0:
            return
        px = self._px
        c.layer.Save()
        rel = f"./{self._clip_dir.name}/{self._chunk_file(c.index).name}"
        self._chunks.append((rel, c.first, c.first + c.frames - 1))
        self._chunk = None
        log.debug("wdem: USD chunk %d (frames %d-%d, %.1f MB)", c.index, c.first, c.first + c.frames - 1,
                  c.nbytes / 1e6)
        del c
        # the manifest declares every clipped attribute
        if self._manifest is None:
            self._manifest = px.Sdf.Layer.CreateNew(str(self._clip_dir / f"{self.path.stem}.manifest.usdc"))
        for attr_path, typ in self._clipped.items():
            p = px.Sdf.Path(attr_path)
            if self._manifest.GetAttributeAtPath(p) is None:
                prim = self._manifest.GetPrimAtPath(p.GetPrimPath()) or px.Sdf.CreatePrimInLayer(
                    self._manifest, p.GetPrimPath())
                px.Sdf.AttributeSpec(prim, p.name, typ)
        self._manifest.Save()
        clips = px.Usd.ClipsAPI(self._stage.GetPrimAtPath(WORLD))
        clips.SetClipAssetPaths([px.Sdf.AssetPath(a) for a, _, _ in self._chunks])
        clips.SetClipPrimPath(WORLD)
        clips.SetClipActive([px.Gf.Vec2d(first, k) for k, (_, first, _) in enumerate(self._chunks)])
        last = self._chunks[-1][2]
        times = [px.Gf.Vec2d(0.0, 0.0)] + ([px.Gf.Vec2d(last, last)] if last > 0 else [])
        clips.SetClipTimes(times)  # identity: clip samples sit at their stage frames
        clips.SetClipManifestAssetPath(px.Sdf.AssetPath(f"./{self._clip_dir.name}/{self.path.stem}.manifest.usdc"))
        self._stage.SetEndTimeCode(float(last))
        self._stage.GetRootLayer().Save()

    def _set(self, prim_path: str, name: str, frame: int, value, nbytes: int, typ=None) -> None:
        """Author one time sample in the current chunk's layer."""
        Sdf = self._px.Sdf
        c = self._chunk
        key = f"{prim_path}.{name}"
        spec_path = Sdf.Path(key)
        if key not in c.specs:
            typ = typ if typ is not None else self._types[name]
            if c.layer.GetAttributeAtPath(spec_path) is None:
                prim = c.layer.GetPrimAtPath(prim_path) or Sdf.CreatePrimInLayer(c.layer, prim_path)
                Sdf.AttributeSpec(prim, name, typ)
            c.specs.add(key)
            self._clipped.setdefault(key, typ)
        c.layer.SetTimeSample(spec_path, float(frame), value)
        c.nbytes += int(nbytes)

    def _set_sparse(self, name: str, frame: int, value: np.ndarray, to_vt) -> None:
        """Write an integer array only if it differs from its last sample in this chunk."""
        chunk = self._chunk.index
        last = self._sparse.get(name)
        if last is not None and last[1] == chunk and np.array_equal(last[0], value):
            return
        self._set(self.instancer_path, name, frame, to_vt(value), value.nbytes)
        self._sparse[name] = (value.copy(), chunk)  # a copy: the caller may reuse its array
