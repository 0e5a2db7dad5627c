"""The specialised step kernel: gather contact forces per sphere, then integrate.

One thread per sphere reads the state of step n (``src``), sums the forces and
torques of its neighbour row and of the planes, and writes its own state of step
n + 1 (``dst``): buffers ping-pong, so one launch is a whole step and no atomics
are needed (deterministic).

Integration is the explicit central-difference (leapfrog / symplectic Euler)
scheme LS-DYNA uses, with the velocity living at half steps:

    v_{n+1/2} = v_{n-1/2} + dt (F_n / m + g)         [length/time]
    x_{n+1}   = x_n + dt v_{n+1/2}                   [length]
    w_{n+1/2} = w_{n-1/2} + dt T_n / I               [1/time]

Spheres are isotropic (``I`` scalar) so no orientation is needed for the dynamics.
Fixed spheres (inverse mass 0) never move.

The kernel also flags a list rebuild when a sphere has moved more than half the
skin since the last build (safe mode) and records the smallest index of a sphere
whose state became non-finite.
"""


from dataclasses import dataclass
from functools import lru_cache

import warp as wp

from .coupling.plane import make_plane_functions
from .interactions.particle_particle import make_contact_functions
from .neighbors import Status
from .particles import ParticleTypes

__all__ = ["StepConfig", "make_step_kernels"]


@dataclass(frozen=True)
class StepConfig:
    """What a step kernel is specialised on (each combination compiles once)."""

    types: ParticleTypes
    normk_absolute: bool
    clamp: bool
    rolling: bool
    n_planes: int
    external_force: bool
    speed_cap: bool = False  # cap speeds at v_cap (overlap relaxation only)


@lru_cache(maxsize=None)
def make_step_kernels(cfg: StepConfig):
    """Return ``(pre_step, step)`` kernels for ``cfg``."""
    types = cfg.types
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    cf = make_contact_functions(types, cfg.normk_absolute, cfg.clamp, cfg.rolling)
    pf = make_plane_functions(types, cfg.normk_absolute, cfg.clamp, cfg.rolling)
    Params = cf.Params
    n_planes = cfg.n_planes
    ext = cfg.external_force
    zero = F(0.0)
    one = F(1.0)

    @wp.kernel(module="unique")
    def pre_step(status: wp.array(dtype=wp.int32), n: int, bsort: int):
        # one thread: book-keeping between two steps (no other kernel runs meanwhile)
        if status[Status.HALT] != 0 or status[Status.NAN_INDEX] < n:
            # halted: no rebuild either (it would overwrite the last valid list)
            status[Status.HALT] = 1
            status[Status.REBUILD] = 0
            return
        s = status[Status.STEPS]
        if bsort > 0:
            if s % bsort == 0:
                status[Status.REBUILD] = 1
        status[Status.STEPS] = s + 1

    @wp.kernel(module="unique")
    def step(
        src: wp.array(dtype=State),
        dst: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        off: wp.array(dtype=wp.int32),
        cnt: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32),
        hist: wp.array(dtype=V),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        plane_hist: wp.array(dtype=V),
        f_ext: wp.array(dtype=V),
        xref: wp.array(dtype=V),
        prm: Params,
        gravity: V,
        dt: F,
        half_skin_sq: F,
        status: wp.array(dtype=wp.int32),
        v_cap: F,
    ):
        i = wp.tid()
        if status[Status.HALT] != 0:
            return
        s = src[i]
        p = props[i]
        if p.inv_mass == zero:
            dst[i] = s
            return
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        start = off[i]
        for k in range(start, start + cnt[i]):
            j = nbr[k]
            sj = src[j]
            pj = props[j]
            dx = s.x - sj.x
            reach = p.radius + pj.radius
            dist_sq = wp.dot(dx, dx)
            if dist_sq < reach * reach:
                dist = wp.sqrt(dist_sq)
                nrm = dx / dist
                d = reach - dist
                kn = cf.stiffness(p.kr, pj.kr, prm)
                m_eff = one / (p.inv_mass + pj.inv_mass)
                if wp.static(rot):
                    v_rel = s.v - sj.v - wp.cross(p.radius * s.w + pj.radius * sj.w, nrm)
                    r_eff = p.radius * pj.radius / reach
                    inv_m_t = (p.inv_mass + pj.inv_mass + p.radius * p.radius * p.inv_inertia
                               + pj.radius * pj.radius * pj.inv_inertia)
                    # the rolling-torque limiter is shared among the contacts of either sphere
                    n_share = F(wp.max(wp.max(cnt[i], cnt[j]), 1) + wp.static(n_planes))
                    fij, ft, troll, h = cf.frictional(
                        nrm, d, v_rel, s.w - sj.w, m_eff, inv_m_t, kn, r_eff,
                        (p.inv_inertia + pj.inv_inertia) * n_share, hist[k], prm, dt,
                    )
                    hist[k] = h
                    f += fij
                    t += wp.cross(-p.radius * nrm, ft) + troll
                else:
                    f += cf.normal_force(nrm, d, s.v - sj.v, m_eff, kn, prm, dt) * nrm
            elif wp.static(rot):
                hist[k] = V(zero, zero, zero)
        for q in range(wp.static(n_planes)):
            if wp.static(rot):
                fq, tq, hq = pf.frictional(
                    s.x, s.v, s.w, p.radius, p.inv_mass, p.inv_inertia, p.inv_inertia * F(cnt[i] + wp.static(n_planes)), p.kr,
                    plane_p[q], plane_n[q], plane_hist[i * wp.static(n_planes) + q], prm, dt,
                )
                plane_hist[i * wp.static(n_planes) + q] = hq
                f += fq
                t += tq
            else:
                f += pf.central(s.x, s.v, p.radius, p.inv_mass, p.kr, plane_p[q], plane_n[q], prm, dt)
        if wp.static(ext):
            f += f_ext[i]
        v = s.v + dt * (f * p.inv_mass + gravity)
        if wp.static(cfg.speed_cap):
            speed = wp.length(v)
            if speed > v_cap:
                v = v * (v_cap / speed)
        x = s.x + dt * v
        out = State()
        out.x = x
        out.v = v
        finite = wp.isfinite(x) and wp.isfinite(v)
        if wp.static(rot):
            w = s.w + dt * (t * p.inv_inertia)
            if wp.static(cfg.speed_cap):
                spin = wp.length(w) * p.radius
                if spin > v_cap:
                    w = w * (v_cap / spin)
            out.w = w
            finite = finite and wp.isfinite(w)
        dst[i] = out
        moved = x - xref[i]
        if wp.dot(moved, moved) > half_skin_sq:
            status[Status.REBUILD] = 1
        if not finite:
            wp.atomic_min(status, Status.NAN_INDEX, i)

    return pre_step, step
