"""Device-side bookkeeping of a scene's bonds, and their outputs.

Bonds are created once, when the scene is built (:func:`plan_bonds`, on the host), and are never
searched for again. :class:`BondSystem` holds them on the device and plugs into the step pipeline
of :class:`wdem.Simulation` as a force provider:

- ``apply(src)`` runs before the step kernel every step: the parallel bonds (one thread per
  bond: incremental forces, failure), the elastic bonds (one thread per sphere: dilatation; one
  thread per bond: forces, failure), then one thread per sphere sums the forces and torques of
  its own bond row into the simulation's accumulators (a gather: no atomics, the sum order is
  the row order, so results are deterministic);
- ``rebuild(src)`` has nothing to do: the bond rows are static; the candidate-pair kernels read
  them (:class:`wdem.neighbors.BondRows`) so that a pair with an intact bond gets no ordinary
  contact. A bond that breaks sets the REBUILD status word, so the next step rebuilds the pair
  lists and the pair takes part in contact again.

Layout: bond ids ``[0, n_parallel)`` are parallel bonds (BDFORM 1), ``[n_parallel, n_bonds)``
elastic bonds (BDFORM 2); ``pairs[k] = (a, b)`` with ``a < b``. Sphere i's row
``row_j[row_off[i] : row_off[i] + row_cnt[i]]`` lists its bonded partners sorted by index, with
the bond ids in ``row_bond``. ``broken[k]`` is 1 once bond k has failed.

Physics: :mod:`wdem.bonds.parallel`, :mod:`wdem.bonds.elastic`.
"""


import logging
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import warp as wp

from ..neighbors import BondRows, Status
from .elastic import ElasticGroup, make_elastic_kernels, plan_elastic
from ..feature import Feature
from .models import ParallelBond
from .parallel import ParallelGroup, make_parallel_kernels, plan_parallel

__all__ = ["BondPlan", "BondSystem", "BondForces", "plan_bonds"]

log = logging.getLogger("wdem")


@dataclass
class BondPlan:
    """The bonds of a scene, created on the host at build (before any device array exists)."""

    n: int
    parallel: ParallelGroup | None
    elastic: ElasticGroup | None
    mass: np.ndarray

    @property
    def n_parallel(self) -> int:
        return 0 if self.parallel is None else self.parallel.count

    @property
    def n_elastic(self) -> int:
        return 0 if self.elastic is None else self.elastic.count

    @property
    def pairs(self) -> np.ndarray:
        parts = [g.pairs for g in (self.parallel, self.elastic) if g is not None]
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros((0, 2), np.int64)

    def critical_time_step(self) -> float:
        """Critical time-step estimate of the bonds [time]: ``1 / omega`` with ``omega^2`` a
        (block-Gershgorin) upper bound of the squared frequencies of the linearised bond system,
        i.e. at most half the stability limit ``2 / omega_max`` of the central-difference scheme
        (the convention of :func:`wdem.timestep.critical_time_step`)."""
        lam = np.zeros(self.n)
        for g in (self.parallel, self.elastic):
            if g is not None:
                lam += g.lam
        top = float(lam.max()) if lam.size else 0.0
        return math.inf if top <= 0.0 else 1.0 / math.sqrt(top)


def plan_bonds(scene, spheres: dict, rotational: bool) -> BondPlan | None:
    """Create all bonds of ``scene`` (its ``add_bonds`` definitions) on the host."""
    if not scene.bonds:
        return None
    n = spheres["position"].shape[0]
    par, ela = [], []
    for ids, model, dim, volume in scene.bonds:
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and ids.max() >= n:
            raise ValueError(f"add_bonds: sphere id {int(ids.max())} out of range (the scene has {n} spheres)")
        (par if isinstance(model, ParallelBond) else ela).append((ids, model, dim, volume))
    plan = BondPlan(n=n, parallel=plan_parallel(par, spheres, rotational),
                    elastic=plan_elastic(ela, spheres, scene.materials), mass=spheres["mass"].copy())
    pairs = plan.pairs
    key = pairs[:, 0] * n + pairs[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    if np.any(counts > 1):
        dup = int(uniq[np.argmax(counts > 1)])
        raise ValueError(
            f"add_bonds: spheres {dup // n} and {dup % n} are bonded twice (two add_bonds selections both contain "
            "them); a pair takes one bond: make the selections disjoint or merge them into one add_bonds call"
        )
    log.info("wdem: %d parallel and %d elastic bonds", plan.n_parallel, plan.n_elastic)
    return plan


@dataclass
class BondForces:
    """Forces of every bond during the last step (numpy, world axes, float64).

    For bond ``k`` between spheres ``pairs[k] = (a, b)``, ``a < b``:

    Attributes:
        force: (B, 3) total force the bond exerts on sphere a [force] (b gets ``-force``);
            damping included, zero for broken bonds.
        normal: (B,) elastic normal force, tension > 0 [force]: ``F_n`` of a parallel bond,
            the axial part of ``force`` for an elastic bond (damping included there).
        shear: (B, 3) elastic shear force on a [force] (parallel bonds; zero for elastic ones).
        twist: (B,) twisting moment on a about ``n`` [force length] (parallel bonds).
        bending: (B, 3) bending moment on a [force length] (parallel bonds).
        torque_a, torque_b: (B, 3) total torques on a and b [force length] (parallel bonds in
            rotational scenes, about the sphere centres; zero otherwise).
    """

    force: np.ndarray
    normal: np.ndarray
    shear: np.ndarray
    twist: np.ndarray
    bending: np.ndarray
    torque_a: np.ndarray
    torque_b: np.ndarray


@lru_cache(maxsize=None)
def _gather_kernel(types, has_parallel: bool):
    F, V, State, Props = types.F, types.V, types.State, types.Props
    rot = types.rotational
    zero = F(0.0)

    @wp.kernel(module="unique", enable_backward=False)
    def gather(
        src: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        rows: BondRows,
        bf: wp.array(dtype=V),
        bta: wp.array(dtype=V),
        btb: wp.array(dtype=V),
        n_parallel: int,
        damping: F,
        status: wp.array(dtype=wp.int32),
        f_acc: wp.array(dtype=V),
        t_acc: wp.array(dtype=V),
    ):
        # one thread per sphere: the sum over its own bond row (deterministic, no atomics)
        i = wp.tid()
        if status[Status.HALT] != 0:
            return
        cnt = rows.cnt[i]
        if cnt == 0:
            return
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        start = rows.off[i]
        for k in range(start, start + cnt):
            g = rows.bond[k]
            if rows.j[k] > i:
                f += bf[g]
                if wp.static(rot and has_parallel):
                    if g < n_parallel:
                        t += bta[g]
            else:
                f -= bf[g]
                if wp.static(rot and has_parallel):
                    if g < n_parallel:
                        t += btb[g]
        p = props[i]
        if damping > zero and p.inv_mass > zero:
            f -= (damping / p.inv_mass) * src[i].v
        f_acc[i] = f_acc[i] + f
        if wp.static(rot):
            t_acc[i] = t_acc[i] + t

    return gather


@wp.kernel(module="unique", enable_backward=False)
def _break_slots(slots: wp.array(dtype=wp.int32), counters: wp.array(dtype=wp.int32), count_index: int,
                 rows: BondRows):
    """Break every bond of the freed slots ``slots[:counters[count_index]]``."""
    t = wp.tid()
    if t >= counters[count_index]:
        return
    i = slots[t]
    for k in range(rows.off[i], rows.off[i] + rows.cnt[i]):
        rows.broken[rows.bond[k]] = 1


class BondSystem(Feature):
    """The bonds of a compiled simulation (``sim.bonds``; created by :class:`wdem.Simulation`)."""

    def __init__(self, sim, plan: BondPlan) -> None:
        self.sim = sim
        self.plan = plan
        types = sim.types
        F, V = types.F, types.V
        self.F, self.V = F, V
        n = sim.n
        self.n_parallel = plan.n_parallel
        self.n_elastic = plan.n_elastic
        self.n_bonds = self.n_parallel + self.n_elastic
        pairs = plan.pairs
        self._pairs = pairs
        self._global_damping = 0.0
        # rows: each bond twice, sorted by (sphere, partner)
        ends = np.concatenate([pairs[:, 0], pairs[:, 1]])
        other = np.concatenate([pairs[:, 1], pairs[:, 0]])
        ids = np.concatenate([np.arange(self.n_bonds), np.arange(self.n_bonds)])
        order = np.lexsort((other, ends))
        ends, other, ids = ends[order], other[order], ids[order]
        cnt = np.bincount(ends, minlength=n).astype(np.int32)
        off = np.zeros(n, dtype=np.int32)
        off[1:] = np.cumsum(cnt)[:-1]
        self._initial_degree = cnt.copy()
        dev = sim.device
        with wp.ScopedDevice(dev):
            self.broken = wp.zeros(max(1, self.n_bonds), dtype=wp.int32)
            self.rows = BondRows()
            self.rows.off = wp.array(off, dtype=wp.int32)
            self.rows.cnt = wp.array(cnt, dtype=wp.int32)
            self.rows.j = wp.array(other.astype(np.int32) if len(other) else np.zeros(1, np.int32), dtype=wp.int32)
            self.rows.bond = wp.array(ids.astype(np.int32) if len(ids) else np.zeros(1, np.int32), dtype=wp.int32)
            self.rows.broken = self.broken
            self.bf = wp.zeros(max(1, self.n_bonds), dtype=V)
            rot = types.rotational and self.n_parallel > 0
            self.bta = wp.zeros(self.n_parallel if rot else 1, dtype=V)
            self.btb = wp.zeros(self.n_parallel if rot else 1, dtype=V)
            self._gather = _gather_kernel(types, self.n_parallel > 0)
            if self.n_parallel:
                g = plan.parallel
                pk = make_parallel_kernels(types)
                self._pk = pk
                PB = pk.types.PBond
                rec = np.zeros(self.n_parallel, dtype=PB.numpy_dtype())
                rec["a"], rec["b"] = g.pairs[:, 0], g.pairs[:, 1]
                rec["square"] = g.square
                for name in ("radius", "area", "inertia", "polar", "kn", "ks", "kb", "kt", "sn", "ss", "cn", "cs",
                             "cb", "ct"):
                    rec[name] = getattr(g, name)
                rec["plate"] = g.plate
                self.pbonds = wp.array(rec, dtype=PB)
                self.pstate = wp.zeros(self.n_parallel, dtype=pk.types.PState)
            if self.n_elastic:
                g = plan.elastic
                ek = make_elastic_kernels(types)
                self._ek = ek
                et = ek.types
                part = np.zeros(n, dtype=et.EPart.numpy_dtype())
                part["x0"] = g.x0
                for name in ("vol", "m", "kappa", "alpha", "dref"):
                    part[name] = getattr(g, name)
                part["nplane"] = g.nplane
                self.epart = wp.array(part, dtype=et.EPart)
                self.estate = wp.zeros(n, dtype=et.EState)
                rec = np.zeros(self.n_elastic, dtype=et.EBond.numpy_dtype())
                rec["a"], rec["b"] = g.pairs[:, 0], g.pairs[:, 1]
                rec["damp"], rec["wck"], rec["wcs"] = g.damp, g.wck, g.wcs
                self.ebonds = wp.array(rec, dtype=et.EBond)

    # ------------------------------------------------------------- pipeline
    name = "bonds"

    def after_rebuild(self, src) -> None:
        """Nothing to do: bonds are static; the pair-list kernels read :attr:`rows` themselves."""

    def reset_slots(self, slots, counters, count_index: int) -> None:
        """A sphere deleted by the active region (its slot to be reused by a source) loses its bonds."""
        sim = self.sim
        wp.launch(_break_slots, sim.n, [slots, counters, count_index, self.rows], device=sim.device)

    def accumulate(self, src) -> None:
        sim = self.sim
        dev = sim.device
        if self.n_parallel:
            wp.launch(self._pk.update, self.n_parallel,
                      [src, sim.props, self.pbonds, self.pstate, self.broken, sim.status, sim.context.dt, self.bf,
                       self.bta, self.btb], device=dev)
        if self.n_elastic:
            r = self.rows
            wp.launch(self._ek.particles, sim.n,
                      [src, self.epart, r.off, r.cnt, r.j, r.bond, self.broken, self.n_parallel, sim.status,
                       self.estate], device=dev)
            wp.launch(self._ek.bonds, self.n_elastic,
                      [src, self.epart, self.estate, self.ebonds, self.n_parallel, self.broken, sim.status, sim.context.dt,
                       self.bf],
                      device=dev)
        wp.launch(self._gather, sim.n,
                  [src, sim.props, self.rows, self.bf, self.bta, self.btb, self.n_parallel,
                   self.F(self._global_damping), sim.status, sim.context.forces, sim.context.torques], device=dev)

    def checkpoint_arrays(self) -> dict:
        """Device arrays that determine the next steps (for snapshots) or take memory."""
        out = {"bond_broken": self.broken, "bond_row_off": self.rows.off, "bond_row_cnt": self.rows.cnt,
               "bond_row_j": self.rows.j, "bond_row_bond": self.rows.bond, "bond_force": self.bf,
               "bond_torque_a": self.bta, "bond_torque_b": self.btb}
        if self.n_parallel:
            out["pbond"] = self.pbonds
            out["pbond_state"] = self.pstate
        if self.n_elastic:
            out["ebond"] = self.ebonds
            out["ebond_part"] = self.epart
            out["ebond_state"] = self.estate
        return out

    def device_bytes(self) -> int:
        return int(sum(a.capacity for a in self.checkpoint_arrays().values()))

    # ------------------------------------------------------------- controls
    @property
    def global_damping(self) -> float:
        """Mass-proportional damping of the bonded spheres [1/time]: a force ``-c m v`` on every
        sphere that has bonds (as ``*DAMPING_GLOBAL``), for dynamic relaxation to a static state
        (quasi-static tests); it damps rigid motion too. Default 0. Critical for a mode of
        angular frequency ``omega`` at ``c = 2 omega``; keep ``c dt < 1``. Settable between steps."""
        return self._global_damping

    @global_damping.setter
    def global_damping(self, c: float) -> None:
        c = float(c)
        if not math.isfinite(c) or c < 0.0:
            raise ValueError(f"global_damping must be finite and >= 0 [1/time], got {c!r}")
        if c * self.sim.dt >= 1.0:
            raise ValueError(f"global_damping {c:g} is too large for dt = {self.sim.dt:.4g}: keep c dt < 1")
        self._global_damping = c
        self.sim.invalidate_graph()  # the value is a launch argument captured in the CUDA graph

    # ---------------------------------------------------------------- output
    @property
    def count(self) -> int:
        """Number of bonds created."""
        return self.n_bonds

    def bond_pairs(self) -> np.ndarray:
        """(B, 2) int64 sphere ids of every bond, ``a < b`` per row; parallel bonds first."""
        return self._pairs.copy()

    def broken_mask(self) -> np.ndarray:
        """(B,) bool: bonds that have failed."""
        if self.n_bonds == 0:
            return np.zeros(0, dtype=bool)
        return self.broken.numpy()[: self.n_bonds] != 0

    def broken_count(self) -> int:
        """Number of failed bonds (micro-cracks)."""
        return int(self.broken_mask().sum())

    def intact_fraction(self) -> np.ndarray:
        """(N,) float64: per sphere, the fraction of its bonds (as created) still intact; NaN for
        spheres that never had a bond. 1 = fully bonded, 0 = fully debonded (paper Fig. 15)."""
        n = self.sim.n
        deg = self._initial_degree.astype(np.float64)
        br = self._pairs[self.broken_mask()]
        lost = np.bincount(br.ravel(), minlength=n).astype(np.float64) if len(br) else np.zeros(n)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(deg > 0, (deg - lost) / np.where(deg > 0, deg, 1.0), np.nan)

    def bond_forces(self) -> BondForces:
        """Forces and moments of every bond during the last step (:class:`BondForces`)."""
        nb = self.n_bonds
        force = np.array(self.bf.numpy()[:nb], dtype=np.float64).reshape(nb, 3)
        normal = np.zeros(nb)
        shear = np.zeros((nb, 3))
        twist = np.zeros(nb)
        bending = np.zeros((nb, 3))
        ta = np.zeros((nb, 3))
        tb = np.zeros((nb, 3))
        npar = self.n_parallel
        if npar:
            st = self.pstate.numpy()
            normal[:npar] = st["fn"]
            shear[:npar] = st["fs"]
            twist[:npar] = st["mt"]
            bending[:npar] = st["mb"]
            if self.sim.rotational:
                ta[:npar] = self.bta.numpy()
                tb[:npar] = self.btb.numpy()
            dead = self.broken_mask()[:npar]
            normal[:npar][dead] = 0.0
            shear[:npar][dead] = 0.0
            twist[:npar][dead] = 0.0
            bending[:npar][dead] = 0.0
        if self.n_elastic:
            normal[npar:] = self.ebonds.numpy()["force"]
        return BondForces(force, normal, shear, twist, bending, ta, tb)

    def sphere_forces(self) -> np.ndarray:
        """(N, 3) float64: total bond force on each sphere during the last step [force] (e.g. the
        reaction on fixed grip spheres). Global damping not included."""
        f = self.bond_forces().force
        out = np.zeros((self.sim.n, 3))
        np.add.at(out, self._pairs[:, 0], f)
        np.add.at(out, self._pairs[:, 1], -f)
        return out

    def fracture_energy(self) -> float:
        """Energy released by the broken elastic bonds [energy]: the sum of the work each had
        taken (its share of the strain energy, :mod:`wdem.bonds.elastic`) when it broke."""
        if not self.n_elastic:
            return 0.0
        return float(np.sum(self.ebonds.numpy()["w_break"], dtype=np.float64))

    def volumes(self) -> np.ndarray:
        """(N,) represented volume of each sphere of an elastic solid [length^3] (0 elsewhere)."""
        if not self.n_elastic:
            return np.zeros(self.sim.n)
        return self.plan.elastic.vol.copy()

    def strain_energy(self) -> float:
        """Elastic energy stored in the intact elastic bonds [energy] (the last step's state)."""
        if not self.n_elastic:
            return 0.0
        g = self.plan.elastic
        x = self.sim.positions().astype(np.float64)
        st = self.estate.numpy()
        theta = np.asarray(st["theta"], dtype=np.float64)
        ok = ~self.broken_mask()[self.n_parallel:]
        a, b = g.pairs[ok, 0], g.pairs[ok, 1]
        ln = np.linalg.norm(g.x0[b] - g.x0[a], axis=1)
        e = np.linalg.norm(x[b] - x[a], axis=1) - ln
        d = np.where(g.dref > 0, g.dref, 1.0)
        eda = e - theta[a] * ln / d[a]
        edb = e - theta[b] * ln / d[b]
        w_dev = 0.5 * g.vol[a] * g.vol[b] * (g.alpha[a] * eda**2 + g.alpha[b] * edb**2)
        w_vol = 0.5 * g.kappa * g.vol * theta**2
        return float(np.sum(w_dev) + np.sum(w_vol[g.dref > 0]))
