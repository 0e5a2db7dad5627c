r"""Device kernels of the wdem-Newton coupling (no host copies).

Newton's state is float32 (``particle_q``, ``particle_qd``, ``particle_f``: vec3;
``body_q``: transform; ``body_qd``: spatial vector, linear velocity of the centre of mass
then angular velocity, world axes; ``body_f``: force at the centre of mass then torque,
world axes). wdem's wall reactions have the simulation's precision ``F``.

**Kinematics inside a Newton step** of length ``h = n dt`` (``n`` DEM steps of ``dt``):
at DEM sub-step ``s`` (time ``tau = s dt`` after the Newton state's time), a cloth vertex
is at ``x(tau) = x_N + v_N tau`` with velocity ``v_N``; a rigid body's centre of mass is at
``c(tau) = c_N + v_N tau`` and its orientation is ``R(tau) = exp([omega_N] tau) R_N``, so a
wall vertex with body-frame offset ``r`` from the centre of mass is at
``c(tau) + R(tau) r`` with velocity ``v_N + omega_N x R(tau) r``. The velocities are those of
the Newton state at the start of the step (Newton's own integrators are first order in
the same sense).

**Forces.** After each DEM sub-step the wall's per-vertex reactions ``f_v`` (and the
wall's couple ``C``) are summed; at the end of the Newton step their mean over the
sub-steps is added to ``particle_f`` (cloth) or to ``body_f`` as the force
``sum_v f_v`` and the torque ``sum_v (x_v - c_N) x f_v + C`` about the centre of mass at the
start of the Newton step, ``c_N``. Newton's semi-implicit Euler moves the body's angular
momentum about a fixed point ``o`` by ``(c_N - o) x F h + T h``, which is then exactly minus the
spheres' change ``sum_s sum_v (x_v - o) x f_v dt``: linear and angular momentum are exchanged
exactly (up to float32 rounding); a torque about ``c(tau)`` instead would leave an error of
order ``|v| h |F|`` per step.

Every kernel returns at once while the simulation is halted (``Status.HALT``: an
overflow being recovered), so a halted step is neither seen nor counted.
"""

from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..neighbors import Status

__all__ = ["make_coupling_kernels"]

HALT = Status.HALT


@wp.kernel(enable_backward=False)
def gather_cloth(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), idx: wp.array(dtype=wp.int32),
                 x0: wp.array(dtype=wp.vec3), v0: wp.array(dtype=wp.vec3)):
    """The cloth vertices' Newton state at the start of the Newton step (the coupling's own
    buffers, so a captured DEM graph never holds a Newton state's arrays)."""
    i = wp.tid()
    p = idx[i]
    x0[i] = q[p]
    v0[i] = qd[p]


@wp.kernel(enable_backward=False)
def gather_body(body_q: wp.array(dtype=wp.transform), body_qd: wp.array(dtype=wp.spatial_vector),
                body_com: wp.array(dtype=wp.vec3), b: int, pose: wp.array(dtype=wp.transform),
                twist: wp.array(dtype=wp.spatial_vector)):
    """The body's pose of its centre of mass and its twist at the start of the Newton step."""
    X = body_q[b]
    pose[0] = wp.transform(wp.transform_point(X, body_com[b]), wp.transform_get_rotation(X))
    twist[0] = body_qd[b]


@wp.kernel(enable_backward=False)
def cloth_in(x0: wp.array(dtype=wp.vec3), v0: wp.array(dtype=wp.vec3), sub: wp.array(dtype=wp.int32), dt: float,
             status: wp.array(dtype=wp.int32), pts: wp.array(dtype=wp.vec3), vel: wp.array(dtype=wp.vec3)):
    """Cloth vertices at the sub-step's time."""
    i = wp.tid()
    if status[HALT] != 0:
        return
    tau = float(sub[0]) * dt
    v = v0[i]
    pts[i] = x0[i] + v * tau
    vel[i] = v


@wp.func
def body_at(pose: wp.transform, twist: wp.spatial_vector, tau: float):
    """Centre of mass and rotation at ``tau`` after the step's start (constant twist)."""
    v = wp.spatial_top(twist)
    om = wp.spatial_bottom(twist)
    c = wp.transform_get_translation(pose) + v * tau
    rot = wp.transform_get_rotation(pose)
    ang = wp.length(om) * tau
    if ang > 0.0:
        rot = wp.quat_from_axis_angle(wp.normalize(om), ang) * rot
    return c, rot


@wp.kernel(enable_backward=False)
def body_in(pose: wp.array(dtype=wp.transform), twist: wp.array(dtype=wp.spatial_vector),
            rest: wp.array(dtype=wp.vec3), sub: wp.array(dtype=wp.int32), dt: float,
            status: wp.array(dtype=wp.int32), pts: wp.array(dtype=wp.vec3), vel: wp.array(dtype=wp.vec3)):
    """Body-wall vertices at the sub-step's time; ``rest``: body-frame offsets from the centre
    of mass."""
    i = wp.tid()
    if status[HALT] != 0:
        return
    tw = twist[0]
    c, rot = body_at(pose[0], tw, float(sub[0]) * dt)
    r = wp.quat_rotate(rot, rest[i])
    pts[i] = c + r
    vel[i] = wp.spatial_top(tw) + wp.cross(wp.spatial_bottom(tw), r)


@wp.kernel(enable_backward=False)
def count_sub(sub: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32)):
    if status[HALT] == 0:
        sub[0] = sub[0] + 1


@wp.kernel(enable_backward=False)
def particle_out(acc: wp.array(dtype=wp.vec3), idx: wp.array(dtype=wp.int32), sub: wp.array(dtype=wp.int32),
                 particle_f: wp.array(dtype=wp.vec3)):
    """Mean reaction over the Newton step into Newton's particle forces."""
    i = wp.tid()
    n = sub[0]
    if n > 0:
        wp.atomic_add(particle_f, idx[i], acc[i] / float(n))


@wp.kernel(enable_backward=False)
def body_out(acc: wp.array(dtype=wp.vec3), b: int, sub: wp.array(dtype=wp.int32),
             body_f: wp.array(dtype=wp.spatial_vector)):
    """Mean force and torque (about the centre of mass) over the Newton step into ``body_f``."""
    n = sub[0]
    if n > 0:
        s = 1.0 / float(n)
        wp.atomic_add(body_f, b, wp.spatial_vector(acc[0] * s, acc[1] * s))


@lru_cache(maxsize=None)
def make_coupling_kernels(V):
    """Kernels that read wall reactions of precision ``V`` (wdem's vec3 type)."""
    @wp.kernel(module="unique", enable_backward=False)
    def cloth_sum(vf: wp.array(dtype=V), status: wp.array(dtype=wp.int32), acc: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        if status[HALT] != 0:
            return
        acc[i] = acc[i] + wp.vec3(vf[i])

    @wp.kernel(module="unique", enable_backward=False)
    def body_sum(vf: wp.array(dtype=V), couple: wp.array(dtype=V), pts: wp.array(dtype=wp.vec3),
                 pose: wp.array(dtype=wp.transform), twist: wp.array(dtype=wp.spatial_vector),
                 sub: wp.array(dtype=wp.int32), dt: float, status: wp.array(dtype=wp.int32),
                 acc: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        if status[HALT] != 0:
            return
        c = wp.transform_get_translation(pose[0])  # the centre of mass at the Newton step's start
        f = wp.vec3(vf[i])
        wp.atomic_add(acc, 0, f)
        t = wp.cross(pts[i] - c, f)
        if i == 0:
            t = t + wp.vec3(couple[0])
        wp.atomic_add(acc, 1, t)

    return SimpleNamespace(cloth_sum=cloth_sum, body_sum=body_sum)


@wp.kernel(enable_backward=False)
def particle_drag(qd: wp.array(dtype=wp.vec3), mass: wp.array(dtype=float), rate: float,
                  particle_f: wp.array(dtype=wp.vec3)):
    """Viscous drag ``-rate m v`` on every Newton particle (zero for fixed ones, m = 0)."""
    i = wp.tid()
    particle_f[i] = particle_f[i] - rate * mass[i] * qd[i]
