"""Host frames of :class:`wdem.Simulation`: one device-to-host copy per call for positions,
velocities, spins, orientations, ids and sphere properties, energies, and the wall loads.
"""

from __future__ import annotations

import logging

import numpy as np
import warp as wp

from ..particles import ParticleFlags


log = logging.getLogger("wdem")


class FramesMixin:
    """What a simulation shows the host: per-sphere arrays, energies, wall loads."""

    @property
    def time(self) -> float:
        """Simulated time [time]."""
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        """Steps taken."""
        return self._steps

    @property
    def state(self) -> wp.array:
        """The current ``State`` device array (zero-copy). Buffers alternate every step:
        fetch this again after stepping."""
        return self._bufs[self._steps % 2]

    def _state_numpy(self) -> np.ndarray:
        return self.state.numpy()

    def _slots(self):
        """Pool scenes: the slots that hold a sphere (active or frozen), in slot order; else None."""
        if not self.pooled:
            return None
        return np.flatnonzero((self.props.numpy()["flags"] & int(ParticleFlags.FREE)) == 0)

    def _rows(self, a: np.ndarray) -> np.ndarray:
        """A per-slot host array as the outputs show it: pool scenes, the slots that hold a sphere;
        re-sorted scenes (wdem.simulation.reorder), the scene's order."""
        idx = self._slots()
        return self.to_scene_order(a) if idx is None else a[idx]

    def _pool_props(self):
        """(radius, mass, inertia, fixed) of every slot, from the device (pool scenes). Frozen
        spheres keep their values (ParticleFlags.FROZEN) and count as fixed."""
        pr = self.props.numpy()
        r = np.asarray(pr["radius"], dtype=np.float64)
        inv_m = np.asarray(pr["inv_mass"], dtype=np.float64)
        mass = np.where(inv_m != 0.0, 1.0 / np.where(inv_m != 0.0, inv_m, 1.0), self._mass)
        if self.rotational:
            inv_i = np.asarray(pr["inv_inertia"], dtype=np.float64)
            inertia = np.where(inv_i != 0.0, 1.0 / np.where(inv_i != 0.0, inv_i, 1.0), self._inertia)
        else:
            inertia = 0.4 * mass * r * r
        return r, mass, inertia, (inv_m <= 0.0) | ((pr["flags"] & int(ParticleFlags.FROZEN)) != 0)

    def positions(self) -> np.ndarray:
        """Sphere centres, (N, 3) numpy [length]. With sources or an active region: the spheres that
        exist now (active and frozen) in slot order; :meth:`ids` names them."""
        return self._rows(np.array(self._state_numpy()["x"], dtype=self._np_float))

    def velocities(self) -> np.ndarray:
        """Velocities, (N, 3) numpy [length/time] (at the half step, as in central differences)."""
        return self._rows(np.array(self._state_numpy()["v"], dtype=self._np_float))

    def angular_velocities(self) -> np.ndarray:
        """Angular velocities, (N, 3) numpy [1/time]; zeros in a central-force scene (FRIC = 0)."""
        if not self.rotational:
            return self._rows(np.zeros((self.n, 3), dtype=self._np_float))
        return self._rows(np.array(self._state_numpy()["w"], dtype=self._np_float))

    def orientations(self) -> np.ndarray | None:
        """Unit quaternions ``(x, y, z, w)`` of the spheres, (N, 4) numpy, when the simulation was
        built with ``orientations=True`` (:mod:`wdem.orientation`); None otherwise."""
        if self._orient is None:
            return None
        return self._rows(np.array(self._orient.quat.numpy(), dtype=self._np_float))

    def ids(self) -> np.ndarray:
        """Sphere ids, (N,) int: the index in the scene for initial spheres, then in order of
        injection (pool scenes); the rows of :meth:`positions` and friends."""
        if not self.pooled:
            return np.arange(self.n)
        return self._rows(self.pool.ids.numpy().astype(np.int64))

    def material_indices(self) -> np.ndarray:
        """Index into ``sim.materials`` of every sphere (the rows of :meth:`positions`)."""
        if not self.pooled:
            return self._material.copy()
        return self._rows(self.pool.mats.numpy())

    @property
    def count(self) -> int:
        """Number of spheres free to move, in every scene: not fixed (``add_spheres(fixed=)``,
        spheres tied to a wall) and, with sources or an active region, not frozen and not a free
        slot. ``len(sim.ids())`` counts every sphere that exists (the rows of :meth:`positions`,
        fixed and frozen ones too)."""
        if not self.pooled:
            return int(self.n - np.count_nonzero(self._fixed))
        return int(np.count_nonzero(~self.fixed()))

    def radii(self) -> np.ndarray:
        """Radii, (N,) numpy [length]."""
        if self.pooled:
            return self._rows(self._pool_props()[0])
        return self._radius.copy()

    def masses(self) -> np.ndarray:
        """Masses, (N,) numpy [mass] (of fixed spheres too, although they act as infinite)."""
        if self.pooled:
            return self._rows(self._pool_props()[1])
        return self._mass.copy()

    def inertias(self) -> np.ndarray:
        """Moments of inertia, (N,) numpy [mass length^2]."""
        if self.pooled:
            return self._rows(self._pool_props()[2])
        return self._inertia.copy()

    def fixed(self) -> np.ndarray:
        """Bool mask of fixed spheres (pool scenes: frozen ones too)."""
        if self.pooled:
            return self._rows(self._pool_props()[3])
        return self._fixed.copy()

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of the free spheres [energy] (float64)."""
        v = np.asarray(self.velocities(), dtype=np.float64)
        free = ~self.fixed()
        m, inertia = self.masses(), self.inertias()
        e = 0.5 * float(np.sum(m[free] * np.sum(v[free] ** 2, axis=1)))
        if self.rotational:
            w = np.asarray(self.angular_velocities(), dtype=np.float64)
            e += 0.5 * float(np.sum(inertia[free] * np.sum(w[free] ** 2, axis=1)))
        return e

    def device_bytes(self) -> int:
        """Bytes of device memory held by the simulation's arrays (cell grid, features and health monitor
        included)."""
        arrays = [*self._bufs, self.props, self.xref, self.off, self.cnt, self.deg, self.nbr, self.share, self.status,
                  self._f_acc, self._t_acc, self._grid.bins, self._grid.counts, self._grid.start, self._kept]
        if self._order_own:  # (else it lies in the sharing bytes' memory)
            arrays.append(self.slice_order)
        if self._history:
            arrays += [self.hist, self.old_nbr, self.old_hist, self.old_off, self.old_cnt]
        elif self._partial:
            arrays += [self.old_nbr, self.old_off, self.old_cnt]
        if self._f_ext is not None:
            arrays.append(self._f_ext)
        if self._fast_lists:
            arrays += [self._margin, self._fgrid.bins, self._fgrid.counts, self._fgrid.start, self._fnear, self._fcells]
        if self._partial:
            arrays += [self._moved, self._near, self._moved_ids, self._near_ids]
        extra = sum(f.device_bytes() for f in self.features)
        if self.health is not None:
            extra += self.health.device_bytes()
        return int(sum(a.capacity for a in arrays)) + int(extra)

    def _walls(self):
        if self.walls is None:
            raise ValueError("the scene has no mesh walls or beams (Scene.add_mesh, Scene.add_beams)")
        return self.walls

    def wall_load(self, k: int, point=None):
        """Total force [force] and torque [force length] about ``point`` (default the origin) of
        the spheres on mesh wall ``k`` during the last step, as a :class:`wdem.coupling.walls.WallLoad`
        (silo wall loads, drum torque)."""
        return self._walls().load(k, point)

    def beam_load(self, k: int, point=None):
        """Like :meth:`wall_load` for beam set ``k`` (:meth:`wdem.Scene.add_beams`)."""
        w = self._walls()
        return w.load(w.n_meshes + int(k), point)

    def wall_vertex_forces(self, k: int) -> np.ndarray:
        """Per-vertex reaction forces of the spheres on mesh wall ``k`` during the last step,
        (n_vertices, 3) numpy [force], world axes (they sum to ``wall_load(k).force``)."""
        return self._walls().vertex_forces(k)

    def wall_vertices(self, k: int) -> np.ndarray:
        """World vertex positions of mesh wall ``k`` at the time of the last step's forces [length]."""
        return self._walls().vertex_positions(k)

    def set_wall_vertices(self, k: int, points, velocities=None) -> None:
        """Deform mesh wall ``k`` (added with ``deformable=True``): new world vertex positions
        [length] and velocities [length/time] (default zero), kept until changed. Call between
        steps, e.g. from a structural solver coupling loop."""
        self._walls().set_vertices(k, points, velocities)

    def wall_device_mesh(self, k: int):
        """The ``wp.Mesh`` of deformable mesh wall ``k``, for couplings that move its vertices on
        the device: write ``points`` [length] and ``velocities`` [length/time] (float32 vec3,
        world axes) from a kernel between steps or in a feature's ``before_step``, then call its
        ``refit()``. No host copy, graph-safe (:mod:`wdem.newton` uses it)."""
        return self._walls().device_mesh(k)

    def wall_device_reactions(self, k: int):
        """Device views of mesh wall ``k``'s reactions during the last step, valid after every
        step until the next one: per-vertex forces ``(n_vertices,)`` vec3 [force] and a
        one-entry couple [force length] (world axes; the wall's moment about a point ``o`` is
        ``sum (x_v - o) x f_v + couple``)."""
        return self._walls().device_reactions(k)


