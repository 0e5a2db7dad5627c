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


class OrientationTracker:
    """Per-sphere orientation quaternions of a simulation (a post-step provider)."""

    def __init__(self, sim) -> None:
        self.sim = sim
        Q = wp.types.quaternion(sim.types.F)
        q0 = np.zeros((sim.n, 4), dtype=sim._np_float)
        q0[:, 3] = 1.0
        self.quat = wp.array(q0, dtype=Q, device=sim.device)
        self._advance = _kernel(sim.types)

    def post_step(self, dst) -> None:
        sim = self.sim
        wp.launch(self._advance, sim.n, [dst, self.quat, sim._dt_w, sim.status], device=sim.device)

    def rebuild(self, src) -> None:
        pass

    def apply(self, src) -> None:
        pass

    def arrays(self) -> dict:
        return {"orientations": self.quat}

    def device_bytes(self) -> int:
        return int(self.quat.capacity)
