"""VTK particle output for ParaView: one ``.vtu`` file per frame and a ``.pvd`` time-series index.

The files are written by meshio (the optional dependency ``wdem[vtk]``, imported when a
writer is created) as VTK XML unstructured grids, binary and zlib-compressed. The sphere
centres are the points, with one ``vertex`` cell per point so that ParaView draws them, and
point data ``radius`` [length], ``velocity`` [length/time], ``speed`` (``|velocity|``),
``id`` and ``material``, plus any user arrays. In ParaView, a Glyph filter with a sphere
source, scale array ``radius`` and scale factor 2 (the glyph sphere has radius 0.5) shows the
spheres at their size; "Point Gaussian" with "scale by array" is the fast alternative.

meshio has no writer for ParaView's time-series index (``.pvd``), and its XDMF time series
keeps one mesh for all steps, which cannot hold a particle count that changes, so the index
is a few lines of XML written with :mod:`xml.etree.ElementTree`: one ``DataSet`` (time, file)
per frame, written by :meth:`VtkWriter.close`. Mesh walls (:meth:`VtkWriter.write_mesh`) are
``.vtu`` files of triangles or quads, with their own index when animated.

With ``contacts=True`` every frame also writes the contact network
(:meth:`wdem.Simulation.contacts`) as ``<prefix>_contacts_NNNNNN.vtu`` with its own index
``<prefix>_contacts.pvd``: one ``line`` cell per contact from the centre of sphere i to the
centre of sphere j (a wall contact: to the contact point), with cell data ``force_n`` (signed
normal force [force]), ``force_t`` [force], ``force`` (vector [force]), ``overlap`` [length],
``sliding``, ``wet``, ``bonded``, ``i`` and ``j``. In ParaView, a Tube filter with "vary radius
by scalar" ``force_n`` draws the force chains.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["VtkWriter", "write_pvd"]

log = logging.getLogger("wdem.io")


def _meshio():
    try:
        import meshio
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("wdem.io.VtkWriter needs meshio: pip install meshio (or wdem[vtk])") from exc
    return meshio


def write_pvd(path: str | os.PathLike, entries: list[tuple[float, str]]) -> Path:
    """Write a ParaView time-series index: ``entries`` of (time [time], file relative to the index)."""
    path = Path(path)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, name in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=name)
    ET.indent(root)
    ET.ElementTree(root).write(path, xml_declaration=True, encoding="utf-8")
    return path


class _Series:
    """Frames of one output stream, keyed by simulated time (same time: same file)."""

    def __init__(self, directory: Path, prefix: str) -> None:
        self.directory, self.prefix = directory, prefix
        self.entries: list[tuple[float, str]] = []

    def file_for(self, time: float) -> Path:
        t = float(time)
        if not math.isfinite(t):
            raise ValueError(f"VtkWriter: time must be finite, got {time!r}")
        if self.entries and t == self.entries[-1][0]:
            return self.directory / self.entries[-1][1]
        if self.entries and t < self.entries[-1][0]:
            raise ValueError(f"VtkWriter: frames must come in increasing time: {t!r} after {self.entries[-1][0]!r}")
        name = f"{self.prefix}_{len(self.entries):06d}.vtu"
        self.entries.append((t, name))
        return self.directory / name


class VtkWriter:
    """Write particle frames as ``<directory>/<prefix>_NNNNNN.vtu`` and ``<prefix>.pvd``.

    Args:
        directory: output folder (created).
        prefix: file-name prefix of the frames and the index.
        series: write the ``.pvd`` index on :meth:`close`.
        compression: meshio's VTU compression (``"zlib"``, ``"lzma"`` or None).
        contacts: :meth:`write_frame` also writes the contact network (module notes).

    Use as a context manager, or call :meth:`close`. Frames must come in increasing
    simulated time; a frame with the time of the last one replaces it.
    """

    def __init__(self, directory: str | os.PathLike, prefix: str = "particles", *, series: bool = True,
                 compression: str | None = "zlib", contacts: bool = False) -> None:
        self._meshio = _meshio()
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if not prefix or os.sep in prefix:
            raise ValueError(f"VtkWriter: prefix must be a plain file name, got {prefix!r}")
        self.prefix = prefix
        self.series = bool(series)
        self.compression = compression
        self._frames = _Series(self.directory, prefix)
        self.contacts = bool(contacts)
        self._contact_frames = _Series(self.directory, f"{prefix}_contacts")
        self._walls: dict[str, dict] = {}
        self._closed = False

    @classmethod
    def from_simulation(cls, directory: str | os.PathLike, sim, **kwargs) -> "VtkWriter":
        """A writer for ``sim`` (the same as ``VtkWriter(directory, **kwargs)``: VTK needs no prototypes)."""
        return cls(directory, **kwargs)

    def __enter__(self) -> "VtkWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def frames(self) -> int:
        """Frames written so far."""
        return len(self._frames.entries)

    @property
    def files(self) -> list[Path]:
        """The frame files, in order."""
        return [self.directory / name for _, name in self._frames.entries]

    @property
    def pvd_path(self) -> Path:
        """The time-series index (written by :meth:`close`)."""
        return self.directory / f"{self.prefix}.pvd"

    @property
    def contact_files(self) -> list[Path]:
        """The contact-network frame files, in order."""
        return [self.directory / name for _, name in self._contact_frames.entries]

    def write_frame(self, sim, *, point_data: Mapping[str, Any] | None = None, walls: bool = True,
                    contacts: bool | None = None) -> Path:
        """Write the current state of a :class:`wdem.Simulation` as the frame at ``sim.time``.

        With ``walls``, the simulation's mesh walls are written too (:meth:`write_mesh`, named
        after the walls, ``wall_<k>`` when unnamed): static ones once, moving or deformable
        ones every frame. ``contacts`` (default: the writer's option) writes the contact network
        too (:meth:`write_contacts`).
        """
        from .usd import simulation_ids, simulation_materials, simulation_walls

        path = self.write(sim.time, sim.positions(), sim.radii(), ids=simulation_ids(sim),
                          velocities=sim.velocities(), materials=simulation_materials(sim), point_data=point_data)
        if walls:
            for label, faces, moving, k in simulation_walls(sim):
                name = label.replace(os.sep, "_")
                name = f"{name}_wall" if name == self.prefix else name
                if moving or name not in self._walls:
                    self.write_mesh(name, sim.wall_vertices(k), faces, time=sim.time if moving else None)
        if self.contacts if contacts is None else contacts:
            from ..analysis.contacts import contact_cell_data, contact_segments

            net = sim.contacts()
            self.write_contacts(sim.time, contact_segments(net, sim), contact_cell_data(net))
        return path

    def write_contacts(self, time: float, segments, cell_data: Mapping[str, Any] | None = None) -> Path:
        """Write M contacts as line cells, frame ``<prefix>_contacts_NNNNNN.vtu`` at ``time``.

        Args:
            time: simulated time [time].
            segments: (M, 2, 3) end points [length] (:func:`wdem.analysis.contacts.contact_segments`).
            cell_data: (M,) or (M, k) arrays by name (:func:`wdem.analysis.contacts.contact_cell_data`).
        """
        if self._closed:
            raise RuntimeError(f"VtkWriter({str(self.directory)!r}) is closed")
        seg = np.ascontiguousarray(segments, dtype=np.float64)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3):
            raise ValueError(f"VtkWriter.write_contacts segments: expected shape (M, 2, 3), got {seg.shape}")
        m = seg.shape[0]
        data = {}
        for name, value in (cell_data or {}).items():
            arr = np.asarray(value)
            if arr.shape[:1] != (m,):
                raise ValueError(f"VtkWriter.write_contacts {name}: expected {m} rows, got shape {arr.shape}")
            data[name] = [np.ascontiguousarray(arr, dtype=np.float32 if arr.dtype == np.float64 else arr.dtype)]
        cells = [("line", np.arange(2 * m, dtype=np.int64).reshape(m, 2))]
        mesh = self._meshio.Mesh(seg.reshape(2 * m, 3), cells, cell_data=data)
        path = self._contact_frames.file_for(time)
        self._meshio.write(path, mesh, file_format="vtu", compression=self.compression)
        return path

    def write(self, time: float, positions, radii, *, ids=None, velocities=None, materials=None,
              point_data: Mapping[str, Any] | None = None) -> Path:
        """Write one frame of N spheres (N may differ from frame to frame); returns its file.

        Args:
            time: simulated time [time].
            positions: (N, 3) centres [length].
            radii: (N,) or a scalar [length].
            ids: (N,) int ids; default ``0 .. N-1``.
            velocities: (N, 3) [length/time]: point data ``velocity`` and ``speed``.
            materials: (N,) int material index.
            point_data: further (N,) or (N, k) arrays by name.
        """
        if self._closed:
            raise RuntimeError(f"VtkWriter({str(self.directory)!r}) is closed")
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"VtkWriter.write positions: expected shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        data: dict[str, np.ndarray] = {}

        def column(name, value, dtype, tail=()):
            arr = np.asarray(value)
            if arr.ndim == 0 and not tail:
                arr = np.full(n, arr)
            arr = np.ascontiguousarray(arr, dtype=dtype)
            if arr.shape[:1] != (n,) or (tail and arr.shape[1:] != tail):
                raise ValueError(f"VtkWriter.write {name}: expected {n} rows, got shape {arr.shape}")
            data[name] = arr

        column("radius", radii, np.float32)
        column("id", np.arange(n) if ids is None else ids, np.int64)
        if velocities is not None:
            column("velocity", velocities, np.float32, (3,))
            data["speed"] = np.sqrt(np.einsum("ij,ij->i", data["velocity"], data["velocity"]))
        if materials is not None:
            column("material", materials, np.int32)
        for name, value in (point_data or {}).items():
            if name in data:
                raise ValueError(f"VtkWriter.write point_data: {name!r} is already written")
            arr = np.asarray(value)
            column(name, arr, arr.dtype if arr.dtype != np.float64 else np.float32, arr.shape[1:])
        cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
        mesh = self._meshio.Mesh(pos, cells, point_data=data)
        path = self._frames.file_for(time)
        self._meshio.write(path, mesh, file_format="vtu", compression=self.compression)
        return path

    def write_mesh(self, name: str, points, faces, time: float | None = None) -> Path:
        """Write a wall mesh of triangles or quads ((F, 3) or (F, 4) vertex indices); returns its file.

        ``time=None``: one static file ``<name>.vtu``; otherwise frames ``<name>_NNNNNN.vtu``
        and, on :meth:`close`, the index ``<name>.pvd``.
        """
        if self._closed:
            raise RuntimeError(f"VtkWriter({str(self.directory)!r}) is closed")
        if not name or os.sep in name or name == self.prefix:
            raise ValueError(
                f"VtkWriter.write_mesh: name must be a plain file name other than the prefix, got {name!r}")
        pts = np.ascontiguousarray(points, dtype=np.float64)
        tri = np.ascontiguousarray(faces, dtype=np.int64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"VtkWriter.write_mesh points: expected shape (M, 3), got {pts.shape}")
        if tri.ndim != 2 or tri.shape[1] not in (3, 4):
            raise ValueError(f"VtkWriter.write_mesh faces: expected shape (F, 3) or (F, 4), got {tri.shape}")
        if tri.size and (tri.min() < 0 or tri.max() >= pts.shape[0]):
            raise ValueError(f"VtkWriter.write_mesh faces: indices must lie in [0, {pts.shape[0]})")
        mesh = self._meshio.Mesh(pts, [("triangle" if tri.shape[1] == 3 else "quad", tri)])
        info = self._walls.setdefault(name, {"animated": time is not None, "series": _Series(self.directory, name)})
        if (time is not None) != info["animated"]:
            raise ValueError(f"VtkWriter.write_mesh({name!r}): a wall is either static (time=None) or animated")
        path = self.directory / f"{name}.vtu" if time is None else info["series"].file_for(time)
        self._meshio.write(path, mesh, file_format="vtu", compression=self.compression)
        return path

    def close(self) -> None:
        """Write the ``.pvd`` indices (with ``series``). Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.series:
            write_pvd(self.pvd_path, self._frames.entries)
            if self._contact_frames.entries:
                write_pvd(self.directory / f"{self.prefix}_contacts.pvd", self._contact_frames.entries)
            for name, info in self._walls.items():
                if info["animated"]:
                    write_pvd(self.directory / f"{name}.pvd", info["series"].entries)
        log.info("wdem: wrote %d VTK frames to %s", self.frames, self.directory)
