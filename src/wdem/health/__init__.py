r"""Health checks: set-ups that would run to the end and return plausible-looking garbage are
reported when the simulation is built and while it runs.

**At build** (:func:`check_setup`, from :meth:`wdem.Scene.build`):

- two spheres at the same position (no contact normal exists): a ``ValueError`` naming them,
  whatever the policy;
- initial overlaps deeper than 1% of the smaller radius: their count, the deepest and its pair
  (or wall), logged; beyond 5% and beyond five times the estimated static overlap under gravity
  (below, the state of a settled bed, whose force chains carry up to about five times the mean
  force) a warning pointing to :meth:`wdem.Simulation.resolve_overlaps` (penalty springs would
  shoot the spheres apart); spheres whose centre lies behind a plane;
- the soft-sphere case: the static overlap under gravity of the bottom spheres of a bed
  resting on a wall, ``d = law.wall_overlap(n_layers m g, r)`` with ``n_layers`` the bed's
  height in diameters, logged beyond 1% of the radius and a warning beyond 5%, with the
  stiffness that would keep it under 1%;
- these are warnings (:class:`HealthWarning`): the cure, ``resolve_overlaps``, needs the
  simulation.

**While running** (:class:`HealthMonitor`): every time the host reads the status words (the end
of every chunk of :meth:`wdem.Simulation.step`, at most every ``Simulation.check_interval``
steps) and at least ``every`` steps after the previous survey, and at the end of a ``sim.run``
(:meth:`HealthMonitor.due_at_run_end`), one kernel
(:mod:`wdem.health.kernels`) surveys the state. No host synchronisation is added per step; the
survey costs about one pass over the neighbour rows per ``every`` steps, and the host reads a few
words of it (per-sphere results only when an overlap beyond the limit is to be named: copying a 1M
bed's overlap array to the host at each look cost 2% of its steps on an H100). It checks:

- **overlap**: the deepest overlap over pairs, planes and mesh walls above ``overlap_limit``
  (30% of the smaller radius: far outside the validity of any contact law; a sound set-up stays
  around 1%). Likely causes: ``dt`` too large, a stiffness too low for the load (NORMK), spheres
  pushed into each other by a wall;
- **energy**: with no energy source in the scene (no sources, moving or deformable walls,
  external forces, user force features or capillary bridges), the mechanical energy
  ``E = sum 1/2 m v^2 + 1/2 I w^2 - m g . x`` of a dissipative (or conservative) system cannot
  rise. It is flagged when ``E - E_0 > 0.25 S + E_el``, with ``E_0`` the energy at the start, the
  scale ``S = KE_0 + sum m |g| L + sum 1/2 m v_s^2`` (``L`` the scene's extent along gravity,
  ``v_s = 10^-3 r_med / dt_crit`` a floor for scenes at rest without gravity) and ``E_el`` a
  bound of the elastic energy stored in the initial overlaps (released into motion). A time step
  too large for the stiffness pumps energy into the contacts: ``dt = 10 dt_crit`` ends with
  kinetic energies 100 to 35,000 times the right ones;
- **through a wall**: a centre behind a plane (planes push from their front side: the sphere
  went through), or a centre that crossed a mesh wall while touching it (the side of its
  closest face changed between two surveys);
- **outside**: a centre outside the monitored box (the bounding box of the spheres, the planes'
  points, the other walls, sources and active region at build, grown by its largest size and at least ten largest radii
  on every side): nothing in the scene can reach such a sphere again; a scene that throws
  spheres away should remove them with an active region (:meth:`wdem.Scene.add_active_region`);
- non-finite values raise ``FloatingPointError`` (the step kernel flags them; unchanged).

The policy is ``Scene.build(checks="warn" | "raise" | "off")``: ``"warn"`` (the default: the
survey costs nothing measurable, see ``benchmarks/RESULTS.md``) issues a :class:`HealthWarning`
the first time each kind of fault is found (later ones go to the ``wdem`` logger) and keeps
running; ``"raise"`` raises :class:`HealthError` at the chunk that found it; ``"off"`` does
neither. Every message names the sphere(s), the step, the quantity, the likely cause and the
cure. All findings are kept in ``sim.health.findings``.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

__all__ = ["HealthError", "HealthWarning", "Finding", "HealthMonitor", "check_setup", "POLICIES"]

log = logging.getLogger("wdem")

POLICIES = ("warn", "raise", "off")
INITIAL_OVERLAP_WARN = 0.05  # initial overlaps beyond this fraction of the smaller radius warn (1%: logged)
STATIC_OVERLAP_WARN = 0.05  # estimated static overlaps under gravity beyond this fraction of the radius warn


class HealthError(RuntimeError):
    """A run-time health check failed with ``checks="raise"`` (see :mod:`wdem.health`)."""


class HealthWarning(UserWarning):
    """A suspicious set-up or state (see :mod:`wdem.health`)."""


@dataclass
class Finding:
    """One fault found by a health check.

    Attributes:
        kind: ``"overlap"``, ``"energy"``, ``"through_wall"``, ``"outside"`` (run time), or
            ``"initial_overlap"``, ``"static_overlap"``, ``"inside_wall"`` (build).
        step: the step at which it was found.
        spheres: the sphere indices involved (may be empty).
        value: the quantity (an overlap ratio [-], an energy rise [energy], a count).
        message: the full text, with the likely cause and the cure.
    """

    kind: str
    step: int
    spheres: tuple
    value: float
    message: str


def _partner_text(sim, j: int) -> str:
    """Who gives an overlap: sphere j, plane q or mesh wall k."""
    if j >= 0:
        return f"sphere {_ids(sim, [j])}"
    q = -1 - j
    if q < sim.n_planes:
        return f"plane {q}"
    return f"mesh wall {q - sim.n_planes}"


def _vec(x) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in x) + ")"


def _ids(sim, idx) -> str:
    """Sphere indices and, where they differ, the scene's ids."""
    ids = sim.slot_sphere_ids()  # pool scenes and re-sorted ones: the slot's sphere id
    if ids is None:
        return ", ".join(str(int(i)) for i in idx)
    return ", ".join(f"{int(i)} (id {int(ids[i])})" for i in idx)


class HealthMonitor:
    """Run-time checks of a :class:`wdem.Simulation` (created by it; see the module notes).

    Attributes:
        policy: ``"warn"``, ``"raise"`` or ``"off"``.
        every: minimum steps between two surveys.
        overlap_limit: deepest overlap tolerated, fraction of the smaller radius [-].
        energy_tolerance: energy rise tolerated, fraction of the scale ``S`` [-].
        findings: every :class:`Finding` so far.
        energy_sources: what makes the energy check meaningless in this scene (empty: checked).
    """

    def __init__(self, sim, policy: str = "warn", every: int = 200) -> None:
        if policy not in POLICIES:
            raise ValueError(f"checks must be one of {POLICIES}, got {policy!r}")
        self.sim = sim
        self.policy = policy
        self.every = int(every)
        self.overlap_limit = 0.3
        self.energy_tolerance = 0.25
        self.findings: list[Finding] = []
        self._warned: set[str] = set()
        self._last = None  # step of the last survey
        self._ran = False  # a run-time survey has happened
        self.energy_sources: list[str] = []
        self._e0 = None
        self._scale = 0.0
        self._e_el = 0.0
        if policy == "off":
            return
        from .kernels import FLAG_WORDS, SUM_SLOTS, make_health_kernels

        types = sim.types
        walls = sim.walls
        self._n_meshes = walls.n_meshes if walls is not None else 0
        from ..coupling.mesh import make_wall_types

        pose = make_wall_types(types.F).Pose
        self._kernel = make_health_kernels(types, sim.n_planes, self._n_meshes, pose)
        n = sim.n
        dev = sim.device
        with wp.ScopedDevice(dev):
            # the per-sphere results of a detailed survey (.kernels): placeholders between them
            self._no_f = wp.zeros(1, dtype=types.F)
            self._no_i = wp.zeros(1, dtype=wp.int32)
            self.ratio, self.partner, self.touch = self._no_f, self._no_i, self._no_i
            self.sums = wp.zeros(2 * SUM_SLOTS, dtype=wp.float64)  # (partial sums, see .kernels)
            self.flags = wp.zeros(FLAG_WORDS, dtype=wp.int32)
            m = self._n_meshes > 0
            self.side_known = wp.zeros(n if m else 1, dtype=wp.int32)
            self.side_pos = wp.zeros(n if m else 1, dtype=wp.int32)
            if m:
                self._mesh_ids, self._poses = walls.mesh_ids, walls.poses
            else:
                self._mesh_ids = wp.zeros(1, dtype=wp.uint64)
                self._poses = wp.zeros(1, dtype=pose)
        self._flag_init = np.zeros(FLAG_WORDS, dtype=np.int32)
        self._flag_init[1::3] = np.iinfo(np.int32).max
        self._box = self._monitored_box()
        self.energy_sources = self._find_sources()

    # ------------------------------------------------------------------ set-up
    def _monitored_box(self):
        sim, scene = self.sim, self.sim.scene
        pts = [sim.positions()] if sim.count else []
        for pl in scene.planes:
            pts.append(np.asarray(pl.point, dtype=np.float64))  # a sphere falls onto its floor
        for w in scene.meshes:
            pts.append(np.asarray(w.vertices, dtype=np.float64))
        for b in scene.beams:
            pts.append(np.asarray(b.points, dtype=np.float64))
        for src in scene.injections:
            pts.append(np.asarray(src.cell_centres(), dtype=np.float64))
        if scene.active_region is not None:
            pts.append(np.array([scene.active_region.lo, scene.active_region.hi], dtype=np.float64))
        pts = np.vstack([p.reshape(-1, 3) for p in pts if len(p)]) if pts else np.zeros((1, 3))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = np.maximum((hi - lo).max(), 10.0 * sim.context.r_max)
        return lo - pad, hi + pad

    def _find_sources(self) -> list[str]:
        sim, scene = self.sim, self.sim.scene
        out = []
        if scene.injections:
            out.append("sources")
        if scene.active_region is not None:
            out.append("an active region")
        walls = sim.walls
        if walls is not None and (walls._moving or walls._host_motion or any(w.deformable for w in scene.meshes)
                                  or any(getattr(w.coupling, "belt_velocity", None) is not None for w in scene.meshes)):
            out.append("moving walls")
        if sim.capillary:
            out.append("capillary bridges")
        return out

    def note_source(self, what: str) -> None:
        """Record an energy source added after the build (external forces, a force feature)."""
        if what not in self.energy_sources:
            self.energy_sources.append(what)

    def reorder(self, perm, inv) -> None:
        """The spheres were re-sorted (wdem.simulation.reorder): the per-sphere wall sides follow them
        (the survey's other per-sphere arrays are rewritten by each survey)."""
        from ..simulation.reorder import permute

        permute(getattr(self, "side_known", None), perm)  # (checks="off": no survey arrays)
        permute(getattr(self, "side_pos", None), perm)

    def baseline(self, e_el: float = 0.0, survey: bool = True) -> None:
        """Take the energy reference ``E_0`` at the current state (build, after
        ``resolve_overlaps``, after a restore); ``e_el`` bounds the stored elastic energy [energy];
        ``survey=False``: the last survey is of this state already (its sums are used)."""
        if self.policy == "off":
            return
        sim = self.sim
        if survey:
            self._survey()
        ke, pe = self._energies()
        self._e0 = ke + pe
        moving = ~sim.fixed()
        m = sim.masses()[moving] if moving.any() else np.zeros(0)
        g = np.asarray(sim.scene.gravity, dtype=np.float64)
        gn = float(np.linalg.norm(g))
        lo, hi = self._box
        extent = float(abs(np.dot(hi - lo, g / gn))) if gn > 0 else 0.0
        r = sim.radii()
        r_med = float(np.median(r)) if r.size else sim.context.r_max
        v_s = 1e-3 * r_med / sim.dt_critical if math.isfinite(sim.dt_critical) else 0.0
        self._e_el = float(e_el)
        self._scale = ke + float(m.sum()) * (gn * extent + 0.5 * v_s * v_s)
        self._last = sim.steps

    # ------------------------------------------------------------------ run time
    def device_bytes(self) -> int:
        """Bytes of device memory the monitor holds between surveys (the mesh-wall sides, the sums and
        flags; the per-sphere results of a detailed survey only while it is read)."""
        if self.policy == "off":
            return 0
        return int(sum(a.capacity for a in (self.sums, self.flags, self.side_known, self.side_pos, self._no_f,
                                            self._no_i)))

    def _survey(self, detail: bool = False) -> None:
        """Survey the current state (.kernels); ``detail``: with the per-sphere ``ratio``, ``partner`` and
        ``touch``, allocated for it (:meth:`_drop_detail` frees them)."""
        sim = self.sim
        if detail and self.ratio is self._no_f:
            with wp.ScopedDevice(sim.device):
                self.ratio = wp.zeros(sim.n, dtype=sim.types.F)
                self.partner = wp.zeros(sim.n, dtype=wp.int32)
                self.touch = wp.zeros(sim.n, dtype=wp.int32)
        elif not detail:
            self._drop_detail()
        self.sums.zero_()
        self.flags.assign(self._flag_init)
        F, V = sim.types.F, sim.types.V
        lo, hi = self._box
        wp.launch(self._kernel, sim.n, [sim.state, sim.props, sim.off, sim.cnt, sim.nbr, sim.plane_p, sim.plane_n,
                                        self._mesh_ids, self._poses, self.side_known, self.side_pos,
                                        V(*[F(x) for x in lo]), V(*[F(x) for x in hi]), V(*[F(x) for x in sim.scene.gravity]),
                                        self.ratio, self.partner, self.touch, self.sums, self.flags, sim.row_stride,
                                        F(self.overlap_limit), int(detail)],
                  device=sim.device)

    def _drop_detail(self) -> None:
        self.ratio, self.partner, self.touch = self._no_f, self._no_i, self._no_i

    def _energies(self) -> tuple[float, float]:
        """The last survey's kinetic and potential energy [energy] (its partial sums added in float64)."""
        ke, pe = self.sums.numpy().reshape(-1, 2).sum(axis=0)
        return float(ke), float(pe)

    def due(self) -> bool:
        """Is a survey due at this step?"""
        return self.policy != "off" and self._last is not None and self.sim.steps - self._last >= self.every

    def due_at_run_end(self) -> bool:
        """At the end of ``sim.run``: the first run since the build always ends with a survey (a short
        run would otherwise have none); later ones when a tenth of ``every`` steps has passed, so a
        loop of short runs pays at most one survey per ``every / 10`` steps (about 4% at 0.36 of a step
        per survey, 0.2% for runs of ``every`` steps)."""
        if self.policy == "off" or self._last is None:
            return False
        since = self.sim.steps - self._last
        return since > 0 and (not self._ran or since >= max(1, self.every // 10))

    def check(self) -> list[Finding]:
        """Survey the current state now and act on what is found (the policy); returns the new findings."""
        if self.policy == "off":
            return []
        sim = self.sim
        self._survey()
        self._last = step = sim.steps
        self._ran = True
        new = []
        dt_ratio = sim.dt / sim.dt_critical if math.isfinite(sim.dt_critical) else 0.0
        if not self.energy_sources and self._e0 is not None:
            ke, pe = self._energies()
            rise = ke + pe - self._e0
            allowed = self.energy_tolerance * self._scale + self._e_el
            if rise > allowed:
                new.append(Finding(
                    "energy", step, (), rise,
                    f"wdem health: at step {step} (t = {step * sim.dt:.6g}) the mechanical energy rose by {rise:.4g} "
                    f"[energy] (kinetic energy now {ke:.4g}) with no energy source in the scene (allowed: {allowed:.4g}). "
                    f"Likely cause: dt too large for the contact stiffness (dt = {dt_ratio:.3g} x the critical "
                    "estimate): use dt=None or a smaller dt.",
                ))
        fl = self.flags.numpy()
        from .kernels import FLAG_BEHIND, FLAG_CROSSED, FLAG_DEEP, FLAG_OUTSIDE

        if fl[FLAG_DEEP] > 0:  # (else nothing per sphere is written or read)
            self._survey(detail=True)  # (the same state: its sums and flags as above)
            ratio = self.ratio.numpy()
            i = int(np.argmax(ratio))
            worst = float(ratio[i])
            j = int(self.partner.numpy()[i])
            self._drop_detail()
            n_deep = int(fl[FLAG_DEEP])
            new.append(Finding(
                "overlap", step, (i, j) if j >= 0 else (i,), worst,
                f"wdem health: at step {step} (t = {step * sim.dt:.6g}) sphere {_ids(sim, [i])} overlaps "
                f"{_partner_text(sim, j)} by {worst:.3g} of the smaller radius ({n_deep} spheres beyond "
                f"{self.overlap_limit:.2g}). Likely causes: dt too large (dt = {dt_ratio:.3g} x the critical estimate), "
                "a stiffness too low for the load (raise NORMK / the Young's modulus), or spheres pressed by a wall. "
                "Cures: a smaller dt (dt=None), a stiffer law, sim.resolve_overlaps() for initial overlaps.",
            ))
        if fl[FLAG_BEHIND] > 0:
            k = int(fl[FLAG_BEHIND + 1])
            x = sim.state.numpy()["x"][k]  # (k: a device slot)
            h = [float(np.dot(x - p.point, p.normal)) for p in sim.scene.planes]
            q = int(np.argmin(h))
            new.append(Finding(
                "through_wall", step, (k,), float(fl[FLAG_BEHIND]),
                f"wdem health: at step {step} (t = {step * sim.dt:.6g}) {fl[FLAG_BEHIND]} sphere(s) have their centre "
                f"behind a plane; sphere {_ids(sim, [k])} is {-h[q]:.4g} [length] behind plane {q}: it went "
                "through the wall. Likely causes: a load too heavy for the stiffness (raise NORMK / the Young's "
                f"modulus), dt too large (dt = {dt_ratio:.3g} x the critical estimate), or a sphere placed behind the "
                "plane at the start.",
            ))
        if fl[FLAG_CROSSED] > 0:
            k, w = int(fl[FLAG_CROSSED + 1]), int(fl[FLAG_CROSSED + 2])
            new.append(Finding(
                "through_wall", step, (k,), float(fl[FLAG_CROSSED]),
                f"wdem health: at step {step} (t = {step * sim.dt:.6g}) {fl[FLAG_CROSSED]} sphere(s) passed through a "
                f"mesh wall while touching it; the first: sphere {_ids(sim, [k])} through mesh wall {w}. Likely causes: "
                "a load too heavy for the wall stiffness (SurfaceCoupling sfp, NORMK), a wall moving more than a "
                f"radius per step, or dt too large (dt = {dt_ratio:.3g} x the critical estimate).",
            ))
        if fl[FLAG_OUTSIDE] > 0:
            k = int(fl[FLAG_OUTSIDE + 1])
            lo, hi = self._box
            new.append(Finding(
                "outside", step, (k,), float(fl[FLAG_OUTSIDE]),
                f"wdem health: at step {step} (t = {step * sim.dt:.6g}) {fl[FLAG_OUTSIDE]} sphere(s) left the region "
                f"around the scene's objects ({_vec(lo)} to {_vec(hi)}); the first: "
                f"sphere {_ids(sim, [k])}. Nothing can reach them again: add a floor or wall, or an active region "
                "(Scene.add_active_region) that removes them; if they were shot out, see the overlap and energy checks.",
            ))
        if self.policy == "raise" and new:
            self.findings.extend(new)
            raise HealthError("\n".join(f.message for f in new))
        for f in new:
            self._act(f)
        return new

    def _act(self, f: Finding, build: bool = False) -> None:
        """Keep ``f`` and apply the policy (build-time findings only warn: their cure needs the simulation)."""
        self.findings.append(f)
        if self.policy == "raise" and not build:
            raise HealthError(f.message)
        if f.kind in self._warned:
            log.info("%s", f.message)
        else:
            self._warned.add(f.kind)
            warnings.warn(f.message, HealthWarning, stacklevel=4)


def check_setup(sim, monitor: HealthMonitor) -> None:
    """The build-time checks (see the module notes); warnings through ``monitor``'s policy."""
    _coincident(sim)
    if monitor.policy == "off":
        return
    monitor._survey(detail=True)
    ratio = monitor.ratio.numpy()
    partner = monitor.partner.numpy()
    touch = monitor.touch.numpy()
    monitor._drop_detail()
    pos = sim.state.numpy()["x"].astype(np.float64)
    radius, mass, moving, mats = _slot_arrays(sim)
    step = sim.steps
    law = sim.contact_table.laws[0]
    # the soft-sphere estimate (reported here), also the scale of a settled state's overlaps below
    static = _static_overlap(sim, monitor, law, pos, radius, mass, moving, mats)
    over = ratio > 0.01
    if over.any():
        i = int(np.argmax(ratio))
        j = int(partner[i])
        text = (f"wdem health: {int(over.sum())} spheres start overlapping by more than 1% of the smaller radius; the "
                f"deepest: sphere {_ids(sim, [i])} and {_partner_text(sim, j)}, by {ratio[i]:.3g}.")
        # a state taken from a settled run rests at its static overlaps, whose force chains carry up to
        # about five times the mean force (the exponential tail of P(f / <f>), Radjai et al., PRL 77,
        # 274 (1996)): only deeper ones warn
        settled = 5.0 * static
        if ratio[i] > max(INITIAL_OVERLAP_WARN, settled):
            monitor._act(Finding(
                "initial_overlap", step, (i, j) if j >= 0 else (i,), float(ratio[i]),
                text + " The penalty springs would shoot them apart: call sim.resolve_overlaps() before running, or "
                "place them apart.",
            ), build=True)
        else:
            log.info("%s", text)
    fl = monitor.flags.numpy()
    from .kernels import FLAG_BEHIND

    if fl[FLAG_BEHIND] > 0:
        k = int(fl[FLAG_BEHIND + 1])
        monitor._act(Finding(
            "inside_wall", step, (k,), float(fl[FLAG_BEHIND]),
            f"wdem health: {fl[FLAG_BEHIND]} spheres start with their centre behind a plane (the first: sphere "
            f"{_ids(sim, [k])}); planes push from their front side, so these are shot out through it: move them, "
            "flip the plane's normal, or call sim.resolve_overlaps().",
        ), build=True)
    # the stored elastic energy (a bound: every contact of a sphere at its deepest overlap)
    e_el = 0.0
    touching = (touch > 0) & moving
    if touching.any() and hasattr(law, "wall_overlap"):
        d = ratio[touching] * radius[touching]
        e = law.elastic_energy(d, radius[touching], mats[touching], sim.materials)
        if e is not None:
            e_el = float((touch[touching] * e).sum())
    monitor.baseline(e_el, survey=False)  # the survey above is of this state


def _slot_arrays(sim):
    """Per slot of the device arrays: radius [length], mass [mass], moving (not fixed, frozen or a
    free pool slot) and material index, from the simulation's public data."""
    pr = sim.props.numpy()
    radius = np.asarray(pr["radius"], dtype=np.float64)
    inv_m = np.asarray(pr["inv_mass"], dtype=np.float64)
    moving = inv_m > 0.0
    if "flags" in pr.dtype.names:
        moving &= pr["flags"] == 0
    mass = np.where(moving, 1.0 / np.where(moving, inv_m, 1.0), 0.0)
    mats = sim.pool.mats.numpy().astype(np.int64) if sim.pooled else sim.to_slot_order(sim.material_indices())
    return radius, mass, moving, mats


def _coincident(sim) -> None:
    """Two spheres at the same position (to 1e-6 of the smallest radius): no contact normal exists
    between them, and the first step would produce a NaN. An error whatever the policy."""
    radius = np.asarray(sim.props.numpy()["radius"], dtype=np.float64)
    pos = sim.state.numpy()["x"].astype(np.float64)
    keep = np.nonzero(radius > 0)[0]  # free pool slots have radius 0
    if keep.size < 2:
        return
    q = np.floor(pos[keep] / (1e-6 * float(radius[keep].min()))).astype(np.int64)
    _, first, inverse, counts = np.unique(q, axis=0, return_index=True, return_inverse=True, return_counts=True)
    dup = np.nonzero(counts > 1)[0]
    if dup.size:
        members = keep[np.nonzero(inverse.reshape(-1) == dup[0])[0]]
        i, j = int(members[0]), int(members[1])
        raise ValueError(
            f"spheres {_ids(sim, [i])} and {_ids(sim, [j])} are at the same position {pos[i].tolist()}: "
            f"no contact normal exists between them ({int(counts[dup].sum())} spheres share {dup.size} positions); "
            "move one of them (or drop the duplicate)"
        )


def _static_overlap(sim, monitor, law, pos, radius, mass, moving, mats) -> float:
    """The estimated static overlap of a resting bed's bottom spheres on its walls, a fraction of the
    radius (0 where there is none); logged, and a warning when the spheres would sink into the
    wall (the soft-sphere case)."""
    g = np.asarray(sim.scene.gravity, dtype=np.float64)
    gn = float(np.linalg.norm(g))
    scene = sim.scene
    if gn == 0.0 or not (scene.planes or scene.meshes) or not moving.any():
        return 0.0
    idx = np.nonzero(moving)[0]
    heights = pos[idx] @ (-g / gn)
    r_med = float(np.median(radius[idx]))
    layers = max(1.0, (float(heights.max() - heights.min()) + 2.0 * r_med) / (2.0 * r_med))
    mass = mass[idx]
    load = layers * mass * gn
    d = law.wall_overlap(load, radius[idx], mats[idx], sim.materials)
    if d is None:
        return 0.0
    frac = d / radius[idx]
    k = int(np.argmax(frac))
    if frac[k] > 0.01:
        log.info("wdem health: estimated static overlap of the bottom spheres under gravity: %.3g of the radius",
                 float(frac[k]))
    if frac[k] > STATIC_OVERLAP_WARN:
        i = int(idx[k])
        monitor._act(Finding(
            "static_overlap", sim.steps, (i,), float(frac[k]),
            f"wdem health: under gravity, the bottom spheres of this bed ({layers:.3g} diameters high) would rest "
            f"with an overlap of about {frac[k]:.3g} of their radius on the walls (sphere {_ids(sim, [i])}: load "
            f"{load[k]:.4g} [force]); a contact law stays valid to about 1%. "
            + law.stiffness_hint(0.01 / frac[k]),
        ), build=True)
    return float(frac[k])
