"""How much L1 cache the CUDA step kernel needs: its rate against the L1 / shared-memory split.

On NVIDIA GPUs since Volta the L1 data cache and shared memory share one store per multiprocessor
(256 KB on an H100 or H200); a kernel's *carveout preference* asks the driver for the share of it
used as shared memory, the rest serving as L1 (CUDA Programming Guide, "Shared Memory": the
``cudaFuncAttributePreferredSharedMemoryCarveout`` attribute, in percent of the largest shared
memory). wdem's step kernel uses no shared memory, so the driver's default gives it the whole store
as L1. This script sets the attribute on the compiled step kernel (the driver API's
``cuFuncSetAttribute``, attribute 9) for each value asked for, recaptures the step graph and times
the settled bed of ``throughput.py``, then restores the default (-1). It reads the kernel's CUDA
function handle through a private Warp helper (``warp._src.context``, Warp 1.19), so it may need
a change for another Warp.

    python benchmarks/l1_carveout.py --side 100 --settle 1.3333 --carveout -1 5 13 20 30 40 -1
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import warp as wp  # noqa: E402

import wdem  # noqa: E402
from bed import bed_scene, settled_bed_cached, timed_rates  # noqa: E402

CU_FUNC_ATTRIBUTE_PREFERRED_SHARED_MEMORY_CARVEOUT = 9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--side", type=int, default=100, help="SIDE^3 spheres")
    ap.add_argument("--settle", type=float, default=1.3333, help="the bed's settling time [s]")
    ap.add_argument("--fricr", type=float, default=0.01)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--carveout", type=int, nargs="+", default=[-1, 0, 13, 20, 30, 50, -1],
                    help="shared-memory carveouts to time in turn [percent; -1: the driver's default]")
    ap.add_argument("--bed-cache", default=None, help="an .npz the settled bed is read from or written to")
    args = ap.parse_args()
    if any(c < -1 or c > 100 for c in args.carveout):
        ap.error("--carveout takes percentages from 0 to 100, or -1 for the default")
    wp.config.quiet = True
    from warp._src import context as wctx  # (the kernel's CUfunction handle)

    x, rad, box, v, w = settled_bed_cached(args.side, args.device, args.settle, args.fricr, args.bed_cache)
    idx = wdem.spatial_order(x, cell=2.0 * float(rad.max()))
    sim = bed_scene(x[idx], rad[idx], box, velocities=v[idx], angular_velocities=w[idx],
                    fricr=args.fricr).build(device=args.device, dt=1e-5)
    if not sim.device.is_cuda:
        ap.error("the carveout is a CUDA setting: pass a CUDA --device")
    sim.step(200)
    wp.synchronize_device(sim.device)
    cuda = ctypes.CDLL("libcuda.so.1")
    block = sim.launch_options["block_dim"]
    _, _module, handle, _ = wctx._resolve_cuda_kernel_forward_entry_point(sim.step_kernel, sim.device, block,
                                                                          "l1_carveout")
    try:
        for carve in args.carveout:
            rc = cuda.cuFuncSetAttribute(ctypes.c_void_p(handle),
                                         ctypes.c_int(CU_FUNC_ATTRIBUTE_PREFERRED_SHARED_MEMORY_CARVEOUT),
                                         ctypes.c_int(carve))
            if rc != 0:
                raise RuntimeError(f"cuFuncSetAttribute returned {rc} for carveout {carve}")
            sim.set_launch(block_dim=block)  # (drops the graph: recaptured with the attribute)
            sim.step(40)
            wp.synchronize_device(sim.device)
            rates = timed_rates(sim, args.steps, args.repeat)
            print(f"{sim.device.name} N={sim.n}: carveout {carve:>3}%: {statistics.median(rates):.4e} particle-steps/s "
                  f"({', '.join(f'{r:.4e}' for r in rates)})", flush=True)
    finally:
        cuda.cuFuncSetAttribute(ctypes.c_void_p(handle), ctypes.c_int(CU_FUNC_ATTRIBUTE_PREFERRED_SHARED_MEMORY_CARVEOUT),
                                ctypes.c_int(-1))


if __name__ == "__main__":
    main()
