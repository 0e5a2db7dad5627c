"""Two-way coupling of a wdem simulation with a Newton model: cloth and rigid bodies as walls.

Usage (the spheres, sources and static walls are a normal :class:`wdem.Scene`)::

    link = wdem.newton.NewtonCoupling(scene, model)        # a finalized newton.Model
    link.add_cloth(coupling=wdem.SurfaceCoupling(sfp=1.0, fric=0.5))
    link.add_body(body=0, coupling=wdem.SurfaceCoupling(sfp=1.0))
    sim = link.build(device=model.device, dt=...)         # Scene.build, then bind
    for _ in range(frames):
        state_0.clear_forces()
        link.step(state_0, dt_newton)                     # dt_newton / sim.dt DEM steps
        solver.step(state_0, state_1, control, contacts, dt_newton)
        state_0, state_1 = state_1, state_0

Every coupled step runs on the device: a :class:`wdem.feature.Feature` moves the coupled
walls to the Newton state's kinematics before each DEM sub-step (and refits their BVH)
and sums the walls' reactions after it; :meth:`NewtonCoupling.step` then adds the mean
reactions to Newton's ``particle_f`` / ``body_f``. Kinematics and force transfer:
:mod:`wdem.newton.kernels`.

**Stability of the sub-stepping.** Within a Newton step the contact forces on the
structure are held at their mean, and the structure's motion is extrapolated with its
start velocity: an explicit, staggered coupling, whatever Newton's own integrator (its
implicit cloth solvers do not see the contact stiffness). Its limit is that of the
oscillator of a structure mass ``M`` (a cloth vertex, a body) on the contact stiffness ``K``
of the spheres it carries: ``h`` of the order of ``sqrt(M / K)``. Measured with the
hammock of ``tests/test_newton.py`` (VBD cloth, 2 g vertices, 1 cm cells, a 48-sphere pile
of 2.3 g spheres, ``K = 250 N/m``, so ``sqrt(M / K) = 2.8 ms``; DEM step 0.6 ms): 2 DEM steps
per Newton step (``h = 1.2 ms``) carry the pile's weight to 1e-5; 4 (``h = 2.4 ms``) settle
it, then chatter at +-2.5% of the weight. Keep ``h <= 0.4 sqrt(M / K)``. A rigid body is
usually far heavier than a sphere: the box of the momentum test takes 4 sub-steps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..feature import Feature
from .kernels import (body_in, body_out, cloth_in, count_sub, gather_body, gather_cloth, make_coupling_kernels,
                      particle_drag, particle_out)
from .shapes import body_shape_mesh, cloth_triangles

__all__ = ["NewtonCoupling", "CoupledCloth", "CoupledBody", "apply_drag"]

log = logging.getLogger("wdem")


@dataclass
class CoupledCloth:
    """A Newton cloth (particles with triangles) as deformable wdem wall ``wall``: wall vertex
    ``k`` is Newton particle ``particles[k]``."""

    wall: int
    particles: np.ndarray
    faces: np.ndarray


@dataclass
class CoupledBody:
    """Newton rigid body ``body`` as deformable wdem wall ``wall``, its shapes tessellated in
    the body frame (``rest``: vertex offsets from the centre of mass [m])."""

    wall: int
    body: int
    rest: np.ndarray
    faces: np.ndarray


@dataclass
class _Cloth:
    mesh: wp.Mesh
    vf: wp.array  # the wall's per-vertex reactions (device view)
    idx: wp.array  # Newton particle of each wall vertex
    x0: wp.array  # positions and velocities at the Newton step's start
    v0: wp.array
    acc: wp.array  # summed reactions over the sub-steps


@dataclass
class _Body:
    mesh: wp.Mesh
    vf: wp.array
    couple: wp.array
    body: int
    rest: wp.array  # body-frame offsets of the vertices from the centre of mass
    pose: wp.array  # centre of mass and rotation at the Newton step's start
    twist: wp.array
    acc: wp.array  # summed force, torque about the centre of mass


class _CouplingFeature(Feature):
    """The per-DEM-step device work of a :class:`NewtonCoupling` (one per bound simulation)."""

    def __init__(self, link: "NewtonCoupling") -> None:
        self.link = link

    def before_step(self, src) -> None:
        self.link._walls_in()

    def after_step(self, dst) -> None:
        self.link._reactions_sum()


class NewtonCoupling:
    """Couples a wdem scene with a finalized Newton model, both ways, on the device.

    Args:
        scene: the wdem :class:`wdem.Scene` of the spheres (sources, static walls, ...).
            The Newton structures are added to it as deformable mesh walls.
        model: a finalized ``newton.Model`` (same units as the scene).

    Call :meth:`add_cloth` and :meth:`add_body` before :meth:`build` (or before
    ``scene.build`` and :meth:`bind`).
    """

    def __init__(self, scene, model) -> None:
        from ..scene import Scene

        if not isinstance(scene, Scene):
            raise TypeError(f"NewtonCoupling: scene must be a wdem.Scene, got {type(scene).__name__}")
        if not hasattr(model, "particle_count") or not hasattr(model, "body_count"):
            raise TypeError(f"NewtonCoupling: model must be a finalized newton.Model, got {type(model).__name__}")
        self.scene = scene
        self.model = model
        self.cloths: list[CoupledCloth] = []
        self.bodies: list[CoupledBody] = []
        self.sim = None
        self._sub_steps = 0

    # ------------------------------------------------------------------ set-up
    def add_cloth(self, coupling=None, triangles=None, name: str = "cloth") -> int:
        """Couple the model's cloth (its triangles, or the rows ``triangles`` of
        ``model.tri_indices``) as a deformable wall with ``coupling`` (a
        :class:`wdem.SurfaceCoupling`; the penalty of :mod:`wdem.coupling.mesh`). Returns the
        wall index (``sim.wall_load`` and friends)."""
        if self.sim is not None:
            raise RuntimeError("add_cloth: the coupling is already bound to a simulation; add structures before build")
        particles, verts, faces = cloth_triangles(self.model, triangles)
        wall = self.scene.add_mesh((verts, faces), coupling=coupling, deformable=True, name=name)
        self.cloths.append(CoupledCloth(wall, particles, faces))
        return wall

    def add_body(self, body: int, coupling=None, segments: int = 32, name: str = "") -> int:
        """Couple Newton rigid body ``body`` (its collision shapes, tessellated:
        :mod:`wdem.newton.shapes`) as a wall that follows the body's pose; the spheres' force and
        torque go into ``body_f``. Returns the wall index."""
        if self.sim is not None:
            raise RuntimeError("add_body: the coupling is already bound to a simulation; add structures before build")
        body = int(body)
        if not 0 <= body < self.model.body_count:
            raise ValueError(f"add_body: body {body} out of range: the Newton model has {self.model.body_count} bodies")
        if int(segments) < 8:
            raise ValueError(f"add_body: segments must be >= 8, got {segments}")
        verts, faces = body_shape_mesh(self.model, body, int(segments))
        com = self.model.body_com.numpy()[body].astype(np.float64)
        X = self.model.body_q.numpy()[body].astype(np.float64)
        from .shapes import _quat_rotate

        world = _quat_rotate(X[3:7], verts) + X[:3]
        wall = self.scene.add_mesh((world, faces), coupling=coupling, deformable=True,
                                   name=name or f"newton body {body}")
        self.bodies.append(CoupledBody(wall, body, verts - com, faces))
        return wall

    def build(self, **build_options):
        """``scene.build(**build_options)`` (``device`` defaults to the model's), then
        :meth:`bind`; returns the simulation."""
        build_options.setdefault("device", str(self.model.device))
        sim = self.scene.build(**build_options)
        self.bind(sim)
        return sim

    def bind(self, sim) -> None:
        """Attach to ``sim``, built from this coupling's scene on the model's device."""
        if self.sim is not None:
            raise RuntimeError("bind: this coupling is already bound")
        if not (self.cloths or self.bodies):
            raise ValueError("bind: nothing to couple: call add_cloth or add_body first")
        if _alias(sim.device) != _alias(self.model.device):
            raise ValueError(f"bind: the wdem simulation is on {sim.device} and the Newton model on "
                             f"{self.model.device}: build both on one device (Scene.build(device=...), "
                             "ModelBuilder.finalize(device=...))")
        self.sim = sim
        dev = sim.device
        self._k = make_coupling_kernels(sim.types.V)
        self._dt = float(sim.dt)
        with wp.ScopedDevice(dev):
            self._sub = wp.zeros(1, dtype=wp.int32)
            self._cloth = []
            for c in self.cloths:
                mesh = sim.wall_device_mesh(c.wall)
                vf, _ = sim.wall_device_reactions(c.wall)
                nv = len(c.particles)
                self._cloth.append(_Cloth(mesh, vf, wp.array(c.particles, dtype=wp.int32), wp.zeros(nv, dtype=wp.vec3),
                                          wp.zeros(nv, dtype=wp.vec3), wp.zeros(nv, dtype=wp.vec3)))
            self._body = []
            for b in self.bodies:
                mesh = sim.wall_device_mesh(b.wall)
                vf, couple = sim.wall_device_reactions(b.wall)
                self._body.append(_Body(mesh, vf, couple, b.body, wp.array(b.rest.astype(np.float32), dtype=wp.vec3),
                                        wp.zeros(1, dtype=wp.transform), wp.zeros(1, dtype=wp.spatial_vector),
                                        wp.zeros(2, dtype=wp.vec3)))
        # the walls start at the model's initial state (until the first step() brings a state)
        m = self.model
        for c in self._cloth:
            wp.launch(gather_cloth, len(c.idx), [m.particle_q, m.particle_qd, c.idx, c.x0, c.v0], device=dev)
        for b in self._body:
            wp.launch(gather_body, 1, [m.body_q, m.body_qd, m.body_com, b.body, b.pose, b.twist], device=dev)
        self._feature = _CouplingFeature(self)
        sim.add_feature(self._feature, forces=False)

    # ------------------------------------------------------------- stepping
    def _walls_in(self) -> None:
        sim = self.sim
        for c in self._cloth:
            wp.launch(cloth_in, c.x0.shape[0], [c.x0, c.v0, self._sub, self._dt, sim.status, c.mesh.points,
                                                c.mesh.velocities], device=sim.device)
            c.mesh.refit()
        for b in self._body:
            wp.launch(body_in, b.rest.shape[0], [b.pose, b.twist, b.rest, self._sub, self._dt, sim.status,
                                                 b.mesh.points, b.mesh.velocities], device=sim.device)
            b.mesh.refit()

    def _reactions_sum(self) -> None:
        sim = self.sim
        for c in self._cloth:
            wp.launch(self._k.cloth_sum, c.x0.shape[0], [c.vf, sim.status, c.acc], device=sim.device)
        for b in self._body:
            wp.launch(self._k.body_sum, b.rest.shape[0], [b.vf, b.couple, b.mesh.points, b.pose, b.twist, self._sub,
                                                          self._dt, sim.status, b.acc], device=sim.device)
        wp.launch(count_sub, 1, [self._sub, sim.status], device=sim.device)

    def sub_steps(self, dt: float) -> int:
        """DEM steps per Newton step ``dt`` [time]: ``dt / sim.dt``, which must be a whole number."""
        if self.sim is None:
            raise RuntimeError("the coupling is not bound: call build() or bind(sim) first")
        n = float(dt) / self.sim.dt
        k = int(round(n))
        if not np.isfinite(n) or k < 1 or abs(n - k) > 1e-6 * max(1.0, n):
            raise ValueError(f"the Newton step {dt:.6g} is not a whole multiple of the DEM step {self.sim.dt:.6g} "
                             f"({n:.6g} steps): pick dt_newton = k * sim.dt, or build wdem with dt = dt_newton / k")
        return k

    def step(self, state, dt: float) -> None:
        """Advance the wdem simulation over one Newton step ``dt`` [time] (``dt / sim.dt`` DEM
        steps) with the coupled walls following ``state``'s kinematics, and add the mean
        reactions over the step to ``state.particle_f`` and ``state.body_f`` (call
        ``state.clear_forces()`` before, Newton's solver step after).

        On CUDA the sub-steps replay as one captured graph when their number is even (the
        coupling's kernels read its own buffers, filled from ``state`` before the replay). The
        device status is read once per call, the one host synchronisation of a coupled step
        (an overflow is recovered inside: the halted sub-steps are redone with the same wall
        kinematics)."""
        n = self.sub_steps(dt)
        self._check_state(state)
        sim = self.sim
        if sim.device.is_cuda and n % 2 == 0 and sim.graph_steps != n:
            # the sub-steps of one Newton step as one captured CUDA graph (an even count keeps
            # the state buffers' parity); an odd count steps without graphs
            sim.graph_steps = n
            sim.invalidate_graph()
        dev = sim.device
        self._sub.zero_()
        for c in self._cloth:
            wp.launch(gather_cloth, len(c.idx), [state.particle_q, state.particle_qd, c.idx, c.x0, c.v0], device=dev)
            c.acc.zero_()
        for b in self._body:
            wp.launch(gather_body, 1, [state.body_q, state.body_qd, self.model.body_com, b.body, b.pose, b.twist],
                      device=dev)
            b.acc.zero_()
        self.sim.step(n)
        self._forces_out(state)
        self._sub_steps += n

    def _forces_out(self, state) -> None:
        dev = self.sim.device
        for c in self._cloth:
            wp.launch(particle_out, len(c.idx), [c.acc, c.idx, self._sub, state.particle_f], device=dev)
        for b in self._body:
            wp.launch(body_out, 1, [b.acc, b.body, self._sub, state.body_f], device=dev)

    def _check_state(self, state) -> None:
        if self._cloth and (state.particle_q is None or state.particle_q.shape[0] != self.model.particle_count):
            raise ValueError("step: the state has no particles matching the model: pass a state of the coupled model "
                             "(model.state())")
        if self._body and (state.body_q is None or state.body_q.shape[0] != self.model.body_count):
            raise ValueError("step: the state has no bodies matching the model: pass a state of the coupled model")
        arr = state.particle_q if self._cloth else state.body_q
        if _alias(arr.device) != _alias(self.sim.device):
            raise ValueError(f"step: the Newton state is on {arr.device}, the wdem simulation on {self.sim.device}")

    # ------------------------------------------------------------- output
    def cloth_forces(self, k: int = 0) -> np.ndarray:
        """Mean force of the spheres on each vertex of coupled cloth ``k`` over the last Newton
        step, (n_vertices, 3) [force] (what went into ``particle_f``)."""
        n = max(1, int(self._sub.numpy()[0]))
        return self._cloth[k].acc.numpy().astype(np.float64) / n

    def body_wrench(self, k: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Mean force [force] and torque about the centre of mass [force length] of the spheres on
        coupled body ``k`` over the last Newton step (what went into ``body_f``)."""
        acc = self._body[k].acc.numpy().astype(np.float64)
        n = max(1, int(self._sub.numpy()[0]))
        return acc[0] / n, acc[1] / n


def _alias(device) -> str:
    """A device's name ("cpu", "cuda:0") from a ``wp.Device`` or a string."""
    return str(getattr(device, "alias", device))


def apply_drag(model, state, rate: float) -> None:
    """Add a mass-proportional viscous drag ``-rate m v`` [force] to ``state.particle_f`` on the
    device (``rate`` [1/time]; air drag on a fabric, which Newton's VBD cloth barely damps).
    Call after ``state.clear_forces()``, before the coupling's and the solver's steps."""
    rate = float(rate)
    if not np.isfinite(rate) or rate < 0.0:
        raise ValueError(f"apply_drag: rate must be finite and >= 0 [1/time], got {rate!r}")
    wp.launch(particle_drag, model.particle_count, [state.particle_qd, model.particle_mass, rate, state.particle_f],
              device=model.device)
