"""Warp-level (32-lane) primitives for CUDA kernels, as Warp functions over CUDA intrinsics.

The cooperative step kernel (:mod:`wdem.step`, ``StepConfig.cooperative``) shares the contacts of
the 32 spheres of a CUDA warp among its 32 lanes: each lane lists the touching entries of its own
row in a slot buffer of the warp in shared memory, a prefix sum over the lanes numbers them, and
the lanes then evaluate the warp's contacts 32 at a time, whoever owns them; each contact's force
and torque go back to the owning lane by shuffles, in row order. NVIDIA's CUDA C++ Programming
Guide, "Warp Shuffle Functions", "Warp Vote Functions" and "Warp Matrix Functions" describe the
intrinsics.

A lane's partners in a shuffle must be active and named in the mask: the kernels pass
:func:`active_mask` taken at the top of the kernel, where the active lanes of a warp are 0 .. m-1
(a launch's last warp may be partial; no lane leaves before the last shuffle).

On the CPU (where Warp compiles these too when a module is loaded for it) they are stubs: a
single "lane" 0 with mask 1, shuffles returning the caller's own value, and a slot buffer that is
not there (the CPU kernels never take this path).
"""

from __future__ import annotations

import warp as wp

__all__ = ["SLOTS_PER_LANE", "WARPS_PER_BLOCK", "active_mask", "lane_id", "last_lane", "shfl_f32", "shfl_f64", "shfl_i32", "scan_add",
           "any_lane", "warp_sync", "slot_store", "slot_load", "warp_slots"]

SLOTS_PER_LANE = 12  # touching entries a lane lists for the warp; more are evaluated by their owner alone
WARPS_PER_BLOCK = 8  # the slot buffer's warps per block: the cooperative kernel runs blocks of at most 256


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return (int)(threadIdx.x & 31);
#else
    return 0;
#endif
""")
def lane_id() -> int:
    """This thread's lane in its warp (0-31)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return (int)__activemask();
#else
    return 1;
#endif
""")
def active_mask() -> int:
    """The lanes of this warp that run here, as a bit mask (an int's bits)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __shfl_sync((unsigned)mask, value, lane);
#else
    return value;
#endif
""")
def shfl_f32(mask: int, value: wp.float32, lane: int) -> wp.float32:
    """``value`` as lane ``lane`` holds it (every lane of ``mask`` must call this together)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __shfl_sync((unsigned)mask, value, lane);
#else
    return value;
#endif
""")
def shfl_f64(mask: int, value: wp.float64, lane: int) -> wp.float64:
    """``value`` as lane ``lane`` holds it (every lane of ``mask`` must call this together)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return 31 - __clz((unsigned)mask);
#else
    return 0;
#endif
""")
def last_lane(mask: int) -> int:
    """The highest lane of ``mask``."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __shfl_sync((unsigned)mask, value, lane);
#else
    return value;
#endif
""")
def shfl_i32(mask: int, value: int, lane: int) -> int:
    """``value`` as lane ``lane`` holds it (every lane of ``mask`` must call this together)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    int x = value;
    int me = (int)(threadIdx.x & 31);
    for (int d = 1; d < 32; d <<= 1) {
        int y = __shfl_up_sync((unsigned)mask, x, d);
        if (me >= d) x += y;
    }
    return x;
#else
    return value;
#endif
""")
def scan_add(mask: int, value: int) -> int:
    """Inclusive prefix sum of ``value`` over lanes 0 .. this one (the mask's lanes are 0 .. m-1)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __any_sync((unsigned)mask, flag != 0) ? 1 : 0;
#else
    return flag != 0 ? 1 : 0;
#endif
""")
def any_lane(mask: int, flag: int) -> int:
    """1 if ``flag`` is non-zero in any lane of ``mask`` (the same answer in every lane)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    __syncwarp((unsigned)mask);
#endif
    return 0;
""")
def warp_sync(mask: int) -> int:
    """Make this warp's shared-memory writes before the call visible to its lanes after it."""
    ...


@wp.func_native(f"""
#if defined(__CUDA_ARCH__)
    __shared__ int wdem_lane_slots[{WARPS_PER_BLOCK * 32 * SLOTS_PER_LANE}];
    return (uint64_t)(wdem_lane_slots + ((threadIdx.x >> 5) % {WARPS_PER_BLOCK}) * {32 * SLOTS_PER_LANE});
#else
    return (uint64_t)0;
#endif
""")
def warp_slots() -> wp.uint64:
    """This warp's slot buffer in shared memory: ``32 SLOTS_PER_LANE`` ints, lane L's at
    ``L SLOTS_PER_LANE ..`` (a generic address; blocks of at most ``32 WARPS_PER_BLOCK`` threads)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    ((int*)base)[index] = value;
#endif
    return 0;
""")
def slot_store(base: wp.uint64, index: int, value: int) -> int:
    """Write ``value`` into slot ``index`` of the buffer at ``base``."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return ((const int*)base)[index];
#else
    return 0;
#endif
""")
def slot_load(base: wp.uint64, index: int) -> int:
    """Slot ``index`` of the buffer at ``base``."""
    ...
