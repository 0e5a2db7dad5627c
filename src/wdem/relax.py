"""Gentle resolution of initial overlaps (spheres generated overlapping, e.g. by a
packing tool, would otherwise be shot apart by the penalty springs).

:meth:`wdem.Simulation.resolve_overlaps` steps the normal pipeline with gravity off and
caps every sphere's speed in each step at ``max_speed`` [length/time] (spin at
``max_speed / r``): the stored elastic energy ``1/2 Kn d^2`` is removed by the cap
instead of turning into velocity, so spheres creep apart at most ``max_speed dt`` per
step. It stops once the deepest overlap (sphere-sphere and sphere-plane) is below
``tolerance`` times the smaller radius, then zeroes all velocities and spins and
resets the clock to t = 0. Contact history is cleared at the end too.
"""

from functools import lru_cache

import warp as wp

from .particles import ParticleTypes

__all__ = ["make_relax_kernels"]


@lru_cache(maxsize=None)
def make_relax_kernels(types: ParticleTypes, n_planes: int):
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    zero = F(0.0)

    @wp.kernel(module="unique", enable_backward=False)
    def come_to_rest(state: wp.array(dtype=State)):
        i = wp.tid()
        s = state[i]
        s.v = V(zero, zero, zero)
        if wp.static(rot):
            s.w = V(zero, zero, zero)
        state[i] = s

    @wp.kernel(module="unique", enable_backward=False)
    def max_overlap(
        state: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        off: wp.array(dtype=wp.int32),
        cnt: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        out: wp.array(dtype=F),
        stride: int,
    ):
        # deepest overlap of sphere i as a fraction of the smaller radius of the pair (stride: the rows' entry
        # stride, wdem.neighbors "Sliced rows")
        i = wp.tid()
        xi = state[i].x
        ri = props[i].radius
        worst = zero
        start = off[i]
        for k in range(start, start + cnt[i] * stride, stride):
            j = nbr[k]
            if j < state.shape[0]:  # plane entries (j >= N) are measured below
                rj = props[j].radius
                d = ri + rj - wp.length(xi - state[j].x)
                worst = wp.max(worst, d / wp.min(ri, rj))
        for q in range(wp.static(n_planes)):
            d = ri - wp.dot(xi - plane_p[q], plane_n[q])
            worst = wp.max(worst, d / ri)
        out[i] = worst

    return come_to_rest, max_overlap
