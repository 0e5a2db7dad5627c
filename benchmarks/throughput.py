"""Particle-steps per second on a settled bed, for the linear law or Hertz-Mindlin.

    python benchmarks/throughput.py --device cpu --side 30
    python benchmarks/throughput.py --device cuda:0 --side 100      # 1M spheres
    python benchmarks/throughput.py --device cpu --side 30 --law hertz

The bed (see bed.py) settles first (not timed), then ``--steps`` steps are timed
``--repeat`` times with friction, tangential history and (``--fricr``) rolling
resistance on; the median is reported with the contacts per sphere and the
device bytes per sphere.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import wdem  # noqa: E402

from bed import bed_scene, contacts_per_sphere, settled_bed_cached  # noqa: E402
from records import append_jsonl


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=30, help="SIDE^3 spheres")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--settle", type=float, default=None,
                    help="settling time [s] before timing (default 0.4 s x max(1, SIDE / 30): a taller bed settles longer)")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--fricr", type=float, default=0.01)
    ap.add_argument("--block-dim", type=int, nargs="+", default=[0],
                    help="CUDA threads per block of the step kernel (0: wdem's choice by registers); several "
                         "values: each is timed in turn")
    ap.add_argument("--max-registers", type=int, nargs="+", default=[-1],
                    help="CUDA register cap per thread of the step kernel (0: the compiler's choice, -1: wdem's, "
                         "which caps it with sliced rows); several values: each is timed with each --block-dim")
    ap.add_argument("--row-slice", type=int, nargs="+", default=[0],
                    help="sliced pair rows, wdem.Simulation.ROW_SLICE (0: wdem's default, 1: each row in consecutive "
                         "slots; e.g. 8 on CUDA with full lists); several values: a fresh build each, in turn")
    ap.add_argument("--slice-window", type=int, nargs="+", default=[0],
                    help="with sliced rows: windows of this many spheres (dividing 32) in which slices are formed by decreasing "
                         "row count, wdem.Simulation.SLICE_WINDOW (0: wdem's default, 32; 1: slices of consecutive "
                         "spheres); several values: a fresh build each, in turn")
    ap.add_argument("--fast-math", type=int, nargs="+", default=[1], choices=[0, 1],
                    help="CUDA step kernel with fast math (1, the library's default on CUDA) or IEEE-rounded "
                         "division and roots (0); several values: each is timed")
    ap.add_argument("--contacts-first", type=int, nargs="+", default=[1], choices=[0, 1],
                    help="rows list the spheres in contact at the build first (1, the default with full lists) or "
                         "sorted by id alone (0): wdem.Simulation.CONTACTS_FIRST; several values: a fresh build each, "
                         "in turn (e.g. 1 0 1 0)")
    ap.add_argument("--half-list", type=int, nargs="+", default=[-1], choices=[-1, 0, 1],
                    help="the schedule: -1 wdem's default for the device, 1 half lists (each contact once, its "
                         "reaction scattered with atomic additions), 0 full lists (the gather); several: a fresh "
                         "build each, in turn")
    ap.add_argument("--scheme", nargs="+", default=["resolved"], choices=["resolved", "plain"],
                    help="the contact scheme (several: each timed on the same bed, a fresh build each)")
    ap.add_argument("--skin", type=float, nargs="+", default=[0.0],
                    help="the lists' skin as a fraction of the median radius (0: the library's default, 0.2); "
                         "several: each timed in turn, a fresh build each")
    ap.add_argument("--json", default=None, help="append the result as one JSON line to this file")
    ap.add_argument("--law", default="hooke", choices=["hooke", "hertz"],
                    help="contact law timed on the (hooke-settled) bed: the linear law or Hertz-Mindlin")
    ap.add_argument("--order", nargs="+", default=["lattice"], choices=["lattice", "morton"],
                    help="sphere listing: the lattice's (x-major rows of z-columns) or wdem.spatial_order's Z-order "
                         "(cells of one diameter); several: each is timed in turn")
    ap.add_argument("--bed-cache", default=None,
                    help="an .npz to reuse the settled bed from (written on first use): A/B runs of two source "
                         "trees then time the identical bed")
    ap.add_argument("--tile", type=int, nargs="+", default=[1],
                    help="T [U]: the settled bed repeated T x U times side by side (U = T if left out; T U x SIDE^3 "
                         "spheres, e.g. 3 x 3 of the 1M bed for 9M, 5 x 2 for 1e7): a large bed without a long "
                         "settling run; every column keeps its load")
    args = ap.parse_args(argv)
    if len(args.tile) > 2 or min(args.tile) < 1:
        ap.error("--tile takes one or two counts, each >= 1")

    wp.config.quiet = True
    t0 = time.perf_counter()
    settle = args.settle if args.settle is not None else 0.4 * max(1.0, args.side / 30.0)
    x, rad, box, v, w = settled_bed_cached(args.side, args.device, settle, args.fricr, args.bed_cache)
    if max(args.tile) > 1:
        x, rad, v, w, box = tiled(x, rad, v, w, box, *args.tile)
    t_settle = time.perf_counter() - t0
    results = []
    for order in args.order:
        idx = np.arange(len(x)) if order == "lattice" else wdem.spatial_order(x, cell=2.0 * float(rad.max()))
        results += timed(args, x[idx], rad[idx], box, v[idx], w[idx], settle, t_settle, order)
    return results


def tiled(x, rad, v, w, box, t, u=None):
    """The settled bed (in the square [0, box]^2 column) copied t x u times side by side (u = t if
    None): the copies meet where the side planes were, which leave a bed-wide seam of wall-shaped
    gaps. The box becomes t box by u box; returned as (x, rad, v, w, (t box, u box))."""
    u = t if u is None else u
    shifts = [np.array([i * box, j * box, 0.0]) for i in range(t) for j in range(u)]
    x = np.concatenate([x + s for s in shifts])
    k = t * u
    return x, np.tile(rad, k), np.tile(v, (k, 1)), np.tile(w, (k, 1)), (box * t, box * u)


def timed(args, x, rad, box, v, w, settle, t_settle, order) -> list:
    """Time the bed listed in one order, for every scheme and launch configuration asked for."""
    results = []
    for first, half, sliced, window in itertools.product(args.contacts_first, args.half_list, args.row_slice,
                                                         args.slice_window):
        wdem.Simulation.CONTACTS_FIRST = bool(first)
        wdem.Simulation.ROW_SLICE = sliced or None
        wdem.Simulation.SLICE_WINDOW = window or None
        for scheme in args.scheme:
            for skin in args.skin:
                results += timed_scheme(args, x, rad, box, v, w, settle, t_settle, order, scheme,
                                        skin * float(np.median(rad)) if skin > 0 else None,
                                        None if half < 0 else bool(half))
    return results


def timed_scheme(args, x, rad, box, v, w, settle, t_settle, order, scheme, skin=None, half_list=None) -> list:
    scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=args.fricr, law=args.law, scheme=scheme)
    sim = scene.build(device=args.device, dt=1e-5, precision=args.precision, skin=skin, half_list=half_list)
    sim.step(200)  # warm-up: compilation, first rebuilds, graph capture
    wp.synchronize_device(sim.device)
    results = []
    for block_dim, max_registers, fast in itertools.product(args.block_dim, args.max_registers, args.fast_math):
        # the step kernel with this register cap and math (recompiled if needed), graph recaptured
        sim.set_launch(block_dim=block_dim or None, max_registers=None if max_registers < 0 else max_registers,
                       fast_math=bool(fast))
        block_dim = sim.launch_options["block_dim"]
        sim.step(40)
        wp.synchronize_device(sim.device)
        rates = []
        for _ in range(args.repeat):
            b0 = sim.stats().list_builds
            t = time.perf_counter()
            sim.step(args.steps)
            wp.synchronize_device(sim.device)
            dt = time.perf_counter() - t
            rates.append(sim.n * args.steps / dt)
        builds = sim.stats().list_builds - b0
        kprops = {}
        if sim.device.is_cuda and hasattr(wp, "get_cuda_kernel_properties"):
            kprops = wp.get_cuda_kernel_properties(sim.step_kernel, sim.device, block_dim=block_dim)
        res = {
            "device": str(sim.device),
            "device_name": sim.device.name,
            "n": sim.n,
            "steps": args.steps,
            "precision": args.precision,
            "fricr": args.fricr,
            "order": order,
            "law": args.law,
            "scheme": scheme,
            "block_dim": block_dim,
            "max_registers": sim.launch_options["max_registers"],
            "row_slice": sim.row_stride,
            "slice_window": sim.slice_window,
            "fast_math": bool(fast),
            "contacts_first": bool(wdem.Simulation.CONTACTS_FIRST),
            "half_list": bool(sim.half_list),
            "step_kernel_registers": kprops.get("register_count"),
            "step_kernel_local_bytes": kprops.get("local_memory_size"),
            "particle_steps_per_s": statistics.median(rates),
            "rates": rates,
            "contacts_per_sphere": contacts_per_sphere(sim.positions().astype(np.float64), rad),
            "pair_entries_per_sphere": sim.pair_list_size() / sim.n,
            "rebuilds_in_last_repeat": builds,
            "device_bytes_per_sphere": sim.device_bytes() / sim.n,
            "settle_s": settle,
            "settle_wall_s": t_settle,
        }
        results.append(res)
        print(json.dumps(res, indent=1))
        print(f"{res['device']} N={sim.n}: {res['particle_steps_per_s']:.3e} particle-steps/s, "
              f"{res['contacts_per_sphere']:.2f} contacts/sphere, {res['device_bytes_per_sphere']:.0f} B/sphere"
              + (f", {kprops['register_count']} registers, block {block_dim}" if kprops else "")
              + f", rows sliced by {sim.row_stride}" + (f" in windows of {sim.slice_window}" if sim.slice_window else "")
              + (f", block_dim {block_dim}, max_registers {max_registers}, fast_math {fast}"
                 if max(len(args.block_dim), len(args.max_registers), len(args.fast_math)) > 1
                 else "")
              + (f", {order} order" if len(args.order) > 1 else "")
              + (f", {scheme} scheme" if len(args.scheme) > 1 else "")
              + (f", skin {sim.skin:.3g} m, {builds} builds" if len(args.skin) > 1 else "")
              + (f", contacts first {int(wdem.Simulation.CONTACTS_FIRST)}" if len(args.contacts_first) > 1 else "")
              + (f", half list {int(sim.half_list)}" if len(args.half_list) > 1 else ""))
        append_jsonl(args.json, res)
    return results


if __name__ == "__main__":
    main()
