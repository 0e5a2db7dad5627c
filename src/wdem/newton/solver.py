"""``SolverDEM``: Newton's solver interface over a Newton model's particles, with wdem's DEM.

A Newton user swaps one line::

    solver = wdem.newton.SolverDEM(model)                  # instead of SolverSemiImplicit(model)
    solver.step(state_0, state_1, control, contacts, dt)

The model's particles become wdem spheres (``particle_q``, ``particle_radius``,
``particle_mass``; inertia ``2/5 m r^2``), its gravity the scene's, and its static shapes
(``shape_body == -1``) walls: infinite ground planes as wdem planes, boxes, spheres, capsules,
cylinders and meshes as mesh walls (:mod:`wdem.newton.shapes`). Contacts follow wdem's
law (``contact``: a :class:`wdem.ContactModel` or :class:`wdem.HertzMindlin`, with history,
rolling resistance and capillarity as configured). The spheres' angular velocities and
contact history live in wdem between steps; positions and velocities are read from
``state_in`` and written to ``state_out`` every step, and ``state_in.particle_f`` acts as
an external force. Newton's own particle contact parameters (``particle_ke``, ...) are not
used. Rigid bodies of the model are not moved by this solver: couple them with
:class:`wdem.newton.NewtonCoupling` and a rigid-body solver.

A Newton step ``dt`` runs ``dt / sim.dt`` DEM steps. With ``dt=None`` the DEM step is wdem's
automatic one, shortened at the first ``step`` so that it divides Newton's step.
"""


import logging
import math
from functools import lru_cache

import numpy as np
import warp as wp

__all__ = ["SolverDEM"]

log = logging.getLogger("wdem")


@lru_cache(maxsize=None)
def _copy_kernels(State, V):
    @wp.kernel(module="unique", enable_backward=False)
    def state_in(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3),
                 dst: wp.array(dtype=State), f_ext: wp.array(dtype=V)):
        i = wp.tid()
        s = dst[i]
        s.x = V(q[i])
        s.v = V(qd[i])
        dst[i] = s
        f_ext[i] = V(f[i])

    @wp.kernel(module="unique", enable_backward=False)
    def state_out(src: wp.array(dtype=State), q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        s = src[i]
        q[i] = wp.vec3(s.x)
        qd[i] = wp.vec3(s.v)

    return state_in, state_out


def _solver_base():
    from newton.solvers import SolverBase

    return SolverBase


class SolverDEM(_solver_base()):
    """Newton solver that moves the model's particles with wdem's discrete element method.

    Args:
        model: a finalized ``newton.Model`` with particles.
        contact: the contact law (default ``wdem.ContactModel()``).
        material: the spheres' :class:`wdem.Material` (its density is overridden by
            ``particle_mass``; default E = 1e7 Pa, nu = 0.3).
        dt: the DEM step [s] (None: automatic, made to divide Newton's step).
        walls: build walls from the model's static shapes (default True).
        wall_coupling: the :class:`wdem.SurfaceCoupling` of those walls (default wdem's).
        **build_options: further :meth:`wdem.Scene.build` options (precision, skin, ...).
    """

    def __init__(self, model, contact=None, material=None, dt=None, walls: bool = True,
                 wall_coupling=None, **build_options) -> None:
        super().__init__(model)
        if model.particle_count == 0:
            raise ValueError("SolverDEM: the Newton model has no particles")
        if build_options.get("precision", "float32") != "float32":
            raise ValueError("SolverDEM: Newton's state is float32; build wdem in float32 (precision='float32') so "
                             "that positions pass between the two unchanged")
        if "device" in build_options:
            raise TypeError("SolverDEM: the device is the model's; do not pass device=")
        self._contact = contact
        self._material = material
        self._walls = bool(walls)
        self._wall_coupling = wall_coupling
        self._options = dict(build_options)
        self._dt_user = dt
        self.scene = self._scene()
        self.sim = self._build(dt)
        self._newton_dt = None

    # ------------------------------------------------------------------ scene
    def _scene(self):
        import newton

        from ..interactions.linear import ContactModel
        from ..materials import Material
        from ..scene import Scene
        from .shapes import _quat_rotate, shapes_mesh

        m = self.model
        g = m.gravity.numpy().reshape(-1, 3)[0].astype(np.float64) if m.gravity is not None else np.zeros(3)
        scene = Scene(gravity=tuple(g), contact=self._contact if self._contact is not None else ContactModel())
        x = m.particle_q.numpy().astype(np.float64)
        r = m.particle_radius.numpy().astype(np.float64)
        mass = m.particle_mass.numpy().astype(np.float64)
        if np.any(mass <= 0.0):
            raise ValueError("SolverDEM: particles with zero mass (kinematic) are not supported; give every "
                             "particle a mass > 0")
        mat = self._material or Material(density=float(np.mean(mass / (4.0 / 3.0 * math.pi * r ** 3))),
                                         youngs_modulus=1e7, poisson_ratio=0.3)
        v = m.particle_qd.numpy().astype(np.float64)
        scene.add_spheres(x, r, material=mat, velocities=v, mass=mass, inertia=0.4 * mass * r * r)
        if self._walls and m.shape_count:
            body = m.shape_body.numpy()
            kinds = m.shape_type.numpy()
            xf = m.shape_transform.numpy().astype(np.float64)
            sc = m.shape_scale.numpy()
            moving = 0
            for s in range(m.shape_count):
                if body[s] != -1:
                    moving += 1
                    continue
                if int(kinds[s]) == newton.GeoType.PLANE:
                    n = _quat_rotate(xf[s, 3:7], np.array([[0.0, 0.0, 1.0]]))[0]
                    if sc[s][0] > 0.0 or sc[s][1] > 0.0:
                        hx, hy = float(sc[s][0]), float(sc[s][1])
                        v4 = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float64)
                        v4 = _quat_rotate(xf[s, 3:7], v4) + xf[s, :3]
                        scene.add_mesh((v4, np.array([[0, 1, 2], [0, 2, 3]])), coupling=self._wall_coupling,
                                       name=f"newton shape {s}")
                    else:
                        scene.add_plane(point=tuple(xf[s, :3]), normal=tuple(n))
                    continue
                verts, faces = shapes_mesh(m, [s], what="Newton static shape")
                scene.add_mesh((verts, faces), coupling=self._wall_coupling, name=f"newton shape {s}")
            if moving:
                log.info("wdem: SolverDEM ignores %d shape(s) on moving bodies (couple them with "
                         "wdem.newton.NewtonCoupling)", moving)
        return scene

    def _build(self, dt):
        if self._options.get("sort_every"):
            raise ValueError("SolverDEM: Newton's particles map one to one onto wdem's slots; sort_every must be 0")
        sim = self.scene.build(device=str(self.model.device), dt=dt, **self._options)
        sim.external_forces  # switch the external-force input on (Newton's particle_f)
        self._k = _copy_kernels(sim.types.State, sim.types.V)
        return sim

    # ---------------------------------------------------------------- stepping
    def step(self, state_in, state_out, control, contacts, dt: float, *, observables=None) -> None:
        """Advance the particles by ``dt`` [s]: ``dt / sim.dt`` wdem steps. ``control`` and
        ``contacts`` are not used (wdem finds its own contacts)."""
        dt = float(dt)
        if self._newton_dt is None and self._dt_user is None and self.sim.steps == 0:
            k = max(1, math.ceil(dt / self.sim.dt * (1.0 - 1e-9)))
            if abs(dt / k - self.sim.dt) > 1e-12 * dt:
                self.sim = self._build(dt / k)
            self._newton_dt = dt
        n = dt / self.sim.dt
        k = int(round(n))
        if k < 1 or abs(n - k) > 1e-6 * max(1.0, n):
            raise ValueError(f"SolverDEM.step: the Newton step {dt:.6g} s is not a whole multiple of the DEM step "
                             f"{self.sim.dt:.6g} s ({n:.6g} steps): use a Newton step of k x {self.sim.dt:.6g} s, "
                             "or create the solver with dt = newton_dt / k")
        npart = self.model.particle_count
        for a, name in ((state_in.particle_q, "state_in"), (state_out.particle_q, "state_out")):
            if a is None or a.shape[0] != npart:
                raise ValueError(f"SolverDEM.step: {name} has no particles matching the model (model.state())")
        sim = self.sim
        wp.launch(self._k[0], npart, [state_in.particle_q, state_in.particle_qd, state_in.particle_f, sim.state,
                                      sim.external_forces], device=sim.device)
        sim.step(k)
        wp.launch(self._k[1], npart, [sim.state, state_out.particle_q, state_out.particle_qd], device=sim.device)
