r"""Newton collision shapes as triangle meshes in their body's frame.

wdem's walls are triangle meshes (:mod:`wdem.coupling.mesh`), so a Newton rigid body's
shapes are tessellated once, in the body frame (``shape_transform`` applied, ``shape_scale``
too), and the mesh then follows the body's pose every DEM step.

- box (half extents ``hx, hy, hz``): 12 triangles, exact;
- mesh and convex mesh: the shape's own triangles (``shape_source``), scaled;
- sphere (radius ``r``): a subdivided icosahedron, vertices on the sphere; capsule and
  cylinder (radius ``r``, half height ``h`` along the shape's local z): ``segments``
  around the axis, hemispherical caps in ``segments // 4`` rings for capsules.
  The flat facets lie inside the true surface by at most ``r (1 - cos(pi / segments))``:
  0.5% of ``r`` at the default 32 segments, a sphere of radius ``a`` touching the body that
  much later (its contact force is then ``K_n`` times that much smaller).

Planes, height fields, ellipsoids and cones are refused with a message naming the shape.
"""

from __future__ import annotations

import numpy as np

__all__ = ["body_shape_mesh", "shapes_mesh", "cloth_triangles"]


def _box(hx: float, hy: float, hz: float) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], dtype=np.float64)
    # vertex k = 4 * ix + 2 * iy + iz; two triangles per face
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # x- , x+
                  [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # y-, y+
                  [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)  # z-, z+
    return v, f


def _icosphere(r: float, segments: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + 5 ** 0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    v = [np.asarray(p, dtype=np.float64) / np.linalg.norm(p) for p in v]
    # subdivide until an edge spans at most 2 pi / segments of arc
    while True:
        e = max(np.arccos(np.clip(np.dot(v[a], v[b]), -1, 1)) for a, b, _ in f[:1])
        if e <= 2.0 * np.pi / segments:
            break
        mid: dict = {}

        def m(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = v[a] + v[b]
                v.append(p / np.linalg.norm(p))
                mid[key] = len(v) - 1
            return mid[key]

        nf = []
        for a, b, c in f:
            ab, bc, ca = m(a, b), m(b, c), m(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.asarray(v) * r, np.asarray(f, dtype=np.int64)


def _revolved(profile: list[tuple[float, float]], segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z of a profile ``[(rho, z), ...]`` from bottom to top;
    rho = 0 at an end closes it with a pole."""
    verts, rings = [], []
    for rho, z in profile:
        if rho == 0.0:
            rings.append([len(verts)])
            verts.append([0.0, 0.0, z])
        else:
            a = 2.0 * np.pi * np.arange(segments) / segments
            rings.append(list(range(len(verts), len(verts) + segments)))
            verts += np.column_stack([rho * np.cos(a), rho * np.sin(a), np.full(segments, z)]).tolist()
    faces = []
    for lo, hi in zip(rings[:-1], rings[1:]):
        for k in range(segments):
            k1 = (k + 1) % segments
            if len(lo) == 1:
                faces.append([lo[0], hi[k1], hi[k]])
            elif len(hi) == 1:
                faces.append([lo[k], lo[k1], hi[0]])
            else:
                faces += [[lo[k], lo[k1], hi[k1]], [lo[k], hi[k1], hi[k]]]
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def _capsule(r: float, h: float, segments: int) -> tuple[np.ndarray, np.ndarray]:
    rings = max(2, segments // 4)
    prof = [(0.0, -h - r)]
    prof += [(r * np.sin(th), -h - r * np.cos(th)) for th in np.linspace(0.0, np.pi / 2, rings + 1)[1:]]
    prof += [(r * np.sin(th), h + r * np.cos(th)) for th in np.linspace(np.pi / 2, 0.0, rings + 1)[:-1]]
    prof += [(0.0, h + r)]
    return _revolved(prof, segments)


def _cylinder(r: float, h: float, segments: int) -> tuple[np.ndarray, np.ndarray]:
    return _revolved([(0.0, -h), (r, -h), (r, h), (0.0, h)], segments)


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate rows of ``v`` by the unit quaternion ``q = (x, y, z, w)`` (Warp's order)."""
    u, w = np.asarray(q[:3], dtype=np.float64), float(q[3])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def body_shape_mesh(model, body: int, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The collision shapes of Newton body ``body`` as one triangle mesh in the body frame:
    ``(vertices (n, 3) [m], faces (m, 3))``. ValueError for a body without shapes or with a
    shape that has no triangle form."""
    shapes = np.flatnonzero(model.shape_body.numpy() == int(body))
    if shapes.size == 0:
        raise ValueError(f"Newton body {body} has no collision shapes to couple with wdem spheres")
    return shapes_mesh(model, shapes, segments, f"Newton body {body}")


def shapes_mesh(model, shapes, segments: int = 32, what: str = "Newton shapes") -> tuple[np.ndarray, np.ndarray]:
    """Newton shapes ``shapes`` (indices) as one triangle mesh in their body's frame (the world
    for static shapes, body -1)."""
    import newton

    gt = newton.GeoType
    kinds = model.shape_type.numpy()
    scales = model.shape_scale.numpy()
    xforms = model.shape_transform.numpy()
    verts, faces, nv = [], [], 0
    for s in shapes:
        kind, sc = int(kinds[s]), scales[s].astype(np.float64)
        if kind == gt.BOX:
            v, f = _box(*sc)
        elif kind == gt.SPHERE:
            v, f = _icosphere(float(sc[0]), segments)
        elif kind == gt.CAPSULE:
            v, f = _capsule(float(sc[0]), float(sc[1]), segments)
        elif kind == gt.CYLINDER:
            v, f = _cylinder(float(sc[0]), float(sc[1]), segments)
        elif kind in (gt.MESH, gt.CONVEX_MESH):
            src = model.shape_source[s]
            v = np.asarray(src.vertices, dtype=np.float64) * sc
            f = np.asarray(src.indices, dtype=np.int64).reshape(-1, 3)
        else:
            raise ValueError(f"{what}: shape {s} is a {gt(kind).name}, which wdem cannot use as a wall "
                             "(use a box, sphere, capsule, cylinder or triangle mesh)")
        x = xforms[s].astype(np.float64)
        verts.append(_quat_rotate(x[3:7], v) + x[:3])
        faces.append(f + nv)
        nv += v.shape[0]
    return np.concatenate(verts), np.concatenate(faces)


def cloth_triangles(model, triangles=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton cloth triangles as a compact wdem mesh: ``(particles, vertices, faces)``, where
    wall vertex ``k`` is Newton particle ``particles[k]`` (at its position in ``model``) and
    ``faces`` index the wall vertices. ``triangles``: rows of ``model.tri_indices`` to use
    (default all). ValueError for a model without triangles."""
    if model.tri_count == 0 or model.tri_indices is None:
        raise ValueError("the Newton model has no triangles (cloth or shells): build the cloth with "
                         "ModelBuilder.add_cloth_grid / add_cloth_mesh, or couple rigid bodies with add_body")
    tri = model.tri_indices.numpy().reshape(-1, 3).astype(np.int64)
    if triangles is not None:
        sel = np.asarray(triangles, dtype=np.int64).reshape(-1)
        if sel.size == 0 or sel.min() < 0 or sel.max() >= tri.shape[0]:
            raise ValueError(f"triangles must index the model's {tri.shape[0]} triangles")
        tri = tri[sel]
    particles, faces = np.unique(tri.reshape(-1), return_inverse=True)
    q = model.particle_q.numpy().astype(np.float64)
    return particles.astype(np.int32), q[particles], faces.reshape(-1, 3)
