r"""Sphere orientations, for output (``Scene.build(orientations=True)``).

The dynamics of isotropic spheres never need their orientation, so wdem does not carry it by
default. When asked, each sphere gets a unit quaternion ``q`` (Warp's ``(x, y, z, w)`` order)
advanced after every step with the angular velocity of the new half step,

    q_{n+1} = exp(w_{n+1/2} dt / 2) q_n,

the exact rotation by ``|w| dt`` about ``w / |w|`` (a constant spin is integrated exactly),
renormalised. Fixed and central-force (FRIC = 0) spheres keep the identity. 16 bytes per
sphere; one extra kernel launch per step.
"""


from functools import lru_cache

import numpy as np
import warp as wp

from .feature import Feature
from .neighbors import Status
from .particles import ParticleTypes

__all__ = ["OrientationTracker"]


@lru_cache(maxsize=None)
def _kernel(types: ParticleTypes):
    F = types.F
    State = types.State
    Q = wp.types.quaternion(F)
    rot = types.rotational

    @wp.kernel(module="unique", enable_backward=False)
    def advance(dst: wp.array(dtype=State), quat: wp.array(dtype=Q), dt: F, status: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if status[Status.HALT] != 0:
            return
        if wp.static(rot):
            w = dst[i].w
            angle = wp.length(w) * dt
            if angle > F(0.0):
                dq = wp.quat_from_axis_angle(w / wp.length(w), angle)
                quat[i] = wp.normalize(dq * quat[i])

    return advance


class OrientationTracker(Feature):
    """Per-sphere orientation quaternions of a simulation (a feature that runs after each step)."""

    name = "orientations"
    supports_reorder = True

    def __init__(self, sim) -> None:
        self.sim = sim
        Q = wp.types.quaternion(sim.types.F)
        q0 = np.zeros((sim.n, 4), dtype=sim.context.np_float)
        q0[:, 3] = 1.0
        self.quat = wp.array(q0, dtype=Q, device=sim.device)
        self._advance = _kernel(sim.types)
        self._reset = _reset_kernel(sim.types.F)

    def after_step(self, dst) -> None:
        sim = self.sim
        wp.launch(self._advance, sim.n, [dst, self.quat, sim.context.dt, sim.status], device=sim.device)

    def reset_slots(self, slots, counters, count_index: int) -> None:
        """A reused slot's sphere starts unrotated."""
        wp.launch(self._reset, self.sim.n, [slots, counters, count_index, self.quat], device=self.sim.device)

    def reorder(self, perm, inv) -> None:
        """Each quaternion follows its sphere to its new slot."""
        from .simulation.reorder import permute

        permute(self.quat, perm)

    def checkpoint_arrays(self) -> dict:
        return {"orientations": self.quat}


@lru_cache(maxsize=None)
def _reset_kernel(F):
    Q = wp.types.quaternion(F)

    @wp.kernel(module="unique", enable_backward=False)
    def reset(slots: wp.array(dtype=wp.int32), counters: wp.array(dtype=wp.int32), count_index: int,
              quat: wp.array(dtype=Q)):
        t = wp.tid()
        if t < counters[count_index]:
            quat[slots[t]] = Q(F(0.0), F(0.0), F(0.0), F(1.0))

    return reset
