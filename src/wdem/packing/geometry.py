"""The closed surface to be filled: loading, checks, and its Warp form.

A packing needs an inside and an outside, so the triangle mesh must be watertight
(every edge shared by exactly two faces), consistently wound, and wound outwards
(positive enclosed volume). Those are checked here, with the repair to apply in each
error message. The mesh is then moved so that its bounding-box centre is at the
origin (float32 coordinates keep a relative precision of about 1e-7 of the body
size) and handed to :class:`warp.Mesh`, whose BVH answers the signed-distance
queries of :mod:`wdem.packing.kernels`.

``trimesh`` is imported inside the functions, so that ``import wdem`` does not need it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from . import kernels

__all__ = ["Surface", "as_trimesh", "check_mesh"]

log = logging.getLogger(__name__)


def as_trimesh(mesh: Any):
    """A :class:`trimesh.Trimesh` from a mesh or from a path that ``trimesh.load`` reads."""
    import trimesh

    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        if not os.path.exists(mesh):
            raise FileNotFoundError(f"mesh file {os.fspath(mesh)!r} does not exist")
        loaded = trimesh.load(mesh, force="mesh")
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise ValueError(f"{os.fspath(mesh)!r} holds no triangle mesh that trimesh can read")
        return loaded
    raise TypeError(f"mesh must be a trimesh.Trimesh or a path to a mesh file, not {type(mesh).__name__}")


def check_mesh(tm) -> None:
    """Raise :class:`ValueError`, saying how to repair it, unless ``tm`` encloses a volume."""
    if len(tm.faces) == 0:
        raise ValueError("the mesh has no faces")
    if not np.all(np.isfinite(tm.vertices)):
        raise ValueError("the mesh has non-finite vertex coordinates")
    if not tm.is_watertight:
        import trimesh

        edges = trimesh.grouping.group_rows(tm.edges_sorted, require_count=1)
        raise ValueError(
            f"the mesh is not watertight ({len(edges)} edges belong to a single face), so it has no inside "
            "to fill. Close it with trimesh.repair.fill_holes(mesh) (or mesh.fill_holes()); if it was read "
            "from an STL with duplicated vertices, mesh.merge_vertices() first; check mesh.is_watertight."
        )
    if not tm.is_winding_consistent:
        raise ValueError(
            "the mesh's faces are not consistently wound (normals point both in and out). "
            "Fix them with trimesh.repair.fix_normals(mesh); check mesh.is_winding_consistent."
        )
    vol = float(tm.volume)
    if not np.isfinite(vol) or abs(vol) == 0.0:
        raise ValueError("the mesh encloses no volume (degenerate or flat surface)")
    if vol < 0.0:
        raise ValueError(
            f"the mesh's normals point inwards (enclosed volume {vol:.6g} < 0). "
            "Fix them with trimesh.repair.fix_normals(mesh) or mesh.invert()."
        )


@dataclass
class Surface:
    """A checked, closed surface on a Warp device.

    Attributes:
        mesh: the :class:`warp.Mesh`, vertices shifted by ``-shift``.
        shift: the bounding-box centre of the input mesh [length] (float64, (3,)).
        lo, hi: the bounding box in shifted coordinates [length].
        volume: enclosed volume [length^3].
        area: surface area [length^2].
        far: a query distance that reaches the surface from anywhere in the box [length].
    """

    mesh: wp.Mesh
    shift: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    volume: float
    area: float
    far: float
    device: wp.context.Device

    @classmethod
    def from_trimesh(cls, tm, device) -> "Surface":
        device = wp.get_device(device)
        v = np.asarray(tm.vertices, dtype=np.float64)
        lo, hi = v.min(axis=0), v.max(axis=0)
        shift = 0.5 * (lo + hi)
        pts = wp.array((v - shift).astype(np.float32), dtype=wp.vec3, device=device)
        idx = wp.array(np.asarray(tm.faces, dtype=np.int32).ravel(), dtype=wp.int32, device=device)
        mesh = wp.Mesh(points=pts, indices=idx)
        far = float(2.0 * np.linalg.norm(hi - lo)) + 1.0
        return cls(mesh, shift, lo - shift, hi - shift, float(tm.volume), float(tm.area), far, device)

    def signed_distance(self, x: np.ndarray) -> np.ndarray:
        """Signed distance [length], positive inside, of points ``x`` (N, 3) in shifted coordinates."""
        xs = wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=wp.vec3, device=self.device)
        out = wp.empty(len(x), dtype=float, device=self.device)
        if len(x):
            wp.launch(kernels.signed_distance, dim=len(x), inputs=[self.mesh.id, xs, self.far], outputs=[out],
                      device=self.device)
        return out.numpy()
