"""Output benchmarks: USD frame time at 1M spheres, and memory over a long chunked run.

    python benchmarks/io_bench.py                    # 1M-sphere frames, 10,000 frames of 1000 spheres
    python benchmarks/io_bench.py --json out.json    # also write the figures as JSON
    python benchmarks/io_bench.py --quick            # smaller sizes, for a smoke test

1. Frame time: ``UsdWriter.write`` of N spheres (positions, radii, ids, prototype indices,
   velocities -> speed primvar), median over a few frames, and the time per frame including
   saving the chunk to disk (chunks of ``--chunk`` frames). The same for ``VtkWriter.write``
   (zlib-compressed and uncompressed) for comparison. Target: < 0.5 s per 1M-sphere USD frame on the CPU.
2. Memory: resident set size while writing ``--frames`` frames of ``--mem-n`` spheres in
   chunks of 250 frames (the default), in a fresh process; for contrast the same without
   chunks (one layer, samples held in memory until the end). Bounded: the RSS after the
   last frame is that after the first chunks.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc; else the peak from getrusage)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return peak_rss_mb()


def peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20


def frame_data(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 1.0, (n, 3)).astype(np.float32)
    vel = rng.normal(0.0, 0.1, (n, 3)).astype(np.float32)
    radii = rng.uniform(0.002, 0.004, n).astype(np.float32)
    mat = rng.integers(0, 2, n).astype(np.int32)
    return pos, vel, radii, np.arange(n, dtype=np.int64), mat


def time_usd(n: int, frames: int, chunk: int, workdir: Path) -> dict:
    from wdem.io import UsdWriter

    pos, vel, radii, ids, mat = frame_data(n)
    writes = []
    t0 = time.perf_counter()
    with UsdWriter(workdir / "big.usdc", ["a", "b"], chunk_frames=chunk) as w:
        for f in range(frames):
            x = pos + np.float32(1e-3 * f)  # a new array per frame, as from a simulation
            t = time.perf_counter()
            w.write(1e-3 * f, x, radii, ids=ids, proto_indices=mat, velocities=vel)
            writes.append(time.perf_counter() - t)
    total = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in workdir.rglob("big*.usdc"))
    return {"n": n, "frames": frames, "chunk_frames": chunk, "write_first_s": writes[0],
            "write_median_s": float(np.median(writes)), "per_frame_with_save_s": total / frames,
            "bytes_per_frame": size / frames}


def time_vtk(n: int, frames: int, workdir: Path, compression: str | None) -> dict:
    from wdem.io import VtkWriter

    pos, vel, radii, ids, mat = frame_data(n)
    writes = []
    with VtkWriter(workdir / "vtk", prefix=f"p_{compression}", compression=compression) as w:
        for f in range(frames):
            t = time.perf_counter()
            w.write(1e-3 * f, pos, radii, ids=ids, velocities=vel, materials=mat)
            writes.append(time.perf_counter() - t)
    size = sum(p.stat().st_size for p in (workdir / "vtk").glob(f"p_{compression}_*.vtu"))
    return {"n": n, "frames": frames, "compression": compression, "write_median_s": float(np.median(writes)),
            "bytes_per_frame": size / frames}


def memory_run(n: int, frames: int, chunked: bool, out: Path) -> dict:
    """Write ``frames`` frames of ``n`` spheres; RSS every 10% of the frames."""
    from wdem.io import UsdWriter

    import pxr.Usd  # noqa: F401  (the libraries' own memory is not the writer's)

    pos, vel, radii, ids, mat = frame_data(n)
    kwargs = {} if chunked else {"chunk_frames": None, "chunk_bytes": None}
    base = rss_mb()
    trace = []
    t0 = time.perf_counter()
    with UsdWriter(out, ["a", "b"], **kwargs) as w:
        for f in range(frames):
            w.write(1e-3 * f, pos + np.float32(1e-4 * f), radii, ids=ids, proto_indices=mat, velocities=vel)
            if (f + 1) % max(1, frames // 10) == 0:
                trace.append((f + 1, rss_mb()))
    elapsed = time.perf_counter() - t0
    return {"n": n, "frames": frames, "chunked": chunked, "rss_before_mb": base, "rss_trace_mb": trace,
            "peak_rss_mb": peak_rss_mb(), "seconds": elapsed, "frames_per_s": frames / elapsed}


def memory_in_subprocess(n: int, frames: int, chunked: bool, workdir: Path) -> dict:
    cmd = [sys.executable, __file__, "--_memory", str(n), str(frames), "1" if chunked else "0",
           str(workdir / ("mem_chunked.usdc" if chunked else "mem_single.usdc"))]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000, help="spheres per frame for the frame time")
    ap.add_argument("--timed-frames", type=int, default=5, help="frames in the frame-time runs")
    ap.add_argument("--chunk", type=int, default=5, help="frames per chunk in the frame-time run")
    ap.add_argument("--mem-n", type=int, default=1000, help="spheres per frame for the memory run")
    ap.add_argument("--frames", type=int, default=10_000, help="frames of the memory run")
    ap.add_argument("--no-single", action="store_true", help="skip the unchunked contrast run")
    ap.add_argument("--quick", action="store_true", help="100k spheres, 1000 frames")
    ap.add_argument("--json", help="write the results to this JSON file")
    ap.add_argument("--_memory", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._memory:
        n, frames, chunked, out = args._memory
        print(json.dumps(memory_run(int(n), int(frames), chunked == "1", Path(out))))
        return {}
    if args.quick:
        args.n, args.frames = 100_000, 1000

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        results["memory_chunked"] = memory_in_subprocess(args.mem_n, args.frames, True, work)
        if not args.no_single:
            results["memory_single_layer"] = memory_in_subprocess(args.mem_n, args.frames, False, work)
        results["usd_frame"] = time_usd(args.n, args.timed_frames, args.chunk, work)
        for comp in ("zlib", None):
            results[f"vtk_frame_{comp or 'uncompressed'}"] = time_vtk(args.n, min(3, args.timed_frames), work, comp)

    u = results["usd_frame"]
    print(f"USD frame of {u['n']:,} spheres: write() first {u['write_first_s']:.3f} s, median "
          f"{u['write_median_s']:.3f} s; with chunk saves {u['per_frame_with_save_s']:.3f} s/frame; "
          f"{u['bytes_per_frame'] / 1e6:.1f} MB/frame  (target < 0.5 s: "
          f"{'met' if u['per_frame_with_save_s'] < 0.5 else 'NOT met'})")
    for key in ("vtk_frame_zlib", "vtk_frame_uncompressed"):
        v = results[key]
        print(f"VTK frame of {v['n']:,} spheres ({v['compression'] or 'uncompressed'}): {v['write_median_s']:.3f} s, "
              f"{v['bytes_per_frame'] / 1e6:.1f} MB/frame")
    for key in ("memory_chunked", "memory_single_layer"):
        if key not in results:
            continue
        m = results[key]
        trace = ", ".join(f"{f}: {r:.0f}" for f, r in m["rss_trace_mb"])
        print(f"{key}: {m['frames']:,} frames of {m['n']:,} spheres in {m['seconds']:.1f} s "
              f"({m['frames_per_s']:.0f} frames/s); RSS [MB] before {m['rss_before_mb']:.0f}, after frames {trace}; "
              f"peak {m['peak_rss_mb']:.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
