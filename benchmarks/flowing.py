"""Flowing scenes at scale: a discharging hopper and a rotating drum, the rate against time with
and without re-sorting the spheres (``Scene.build(sort_every=...)``), against the settled bed.

Every GPU throughput figure before this one is for a settled bed, where the spheres keep the
spatial order they were listed in. Here the same spheres, law and step flow:

- **settled**: the settled bed of ``benchmarks/bed.py`` (SIDE^3 spheres, hooke law of the
  LIGGGHTS peer deck, dt = 1e-5 s), listed in Z-order: the yardstick, timed in the same process;
- **hopper**: that bed with its floor plane replaced by a mesh floor with a square orifice
  (side ``--orifice`` x the box) in its middle; the bed discharges into a bin below (the side
  planes go on down to a floor plane one box height lower);
- **drum**: a horizontal drum (a trimesh cylinder, radius from SIDE^3 at 40% fill, length half
  the radius) filled on a jittered lattice, turning at ``--omega`` from the start: the fill
  falls, then cascades;
- **mesh-floor**, **idle-wall** (diagnostics): the settled bed on a mesh floor without a hole
  (walls in contact, no flow), or with a mesh wall far below it (the wall path's own cost);
  **settled**: the yardstick bed run as a case (e.g. at another ``--skin``).

Each flowing case runs ``--steps`` steps for every ``--sort-every`` value (0: never re-sort) from
the same start, listed in Z-order. Every ``--chunk`` steps it records the simulated time, the rate
of that chunk [particle-steps/s], the list builds and re-sorts, and every ``--probe`` chunks the
locality of the pair lists (median and 90th percentile of |i - j| over the candidate pairs) and,
for the hopper, the fraction discharged.

    python benchmarks/flowing.py --device cuda:0 --side 100 --steps 200000 --json out/flowing.jsonl

Small runs on a CPU check the script (``--side 20 --steps 2000 --chunk 500``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import wdem  # noqa: E402
from bed import E, NU, R, RHO, bed_scene, hooke_kn, settled_bed_cached  # noqa: E402


def contact_law(fricr: float) -> wdem.ContactModel:
    """The settled bed's law (benchmarks/bed.py, ``law="hooke"``)."""
    return wdem.ContactModel(ndamp=0.215, tdamp=0.215, fric=0.5, fricr=fricr, normk=-hooke_kn(), sheark=2.0 / 7.0)


def holed_floor(box: float, hole: float):
    """A square floor [0, box]^2 at z = 0 with a square hole of side ``hole`` in its middle:
    (vertices, faces) of the eight triangles between the outer and the inner square."""
    c, h = 0.5 * box, 0.5 * hole
    outer = [(0, 0), (box, 0), (box, box), (0, box)]
    inner = [(c - h, c - h), (c + h, c - h), (c + h, c + h), (c - h, c + h)]
    verts = np.array([(x, y, 0.0) for x, y in outer + inner])
    faces = []
    for k in range(4):
        a, b = k, (k + 1) % 4
        faces += [(a, b, 4 + b), (a, 4 + b, 4 + a)]
    return verts, np.array(faces)


def full_floor(box: float, z: float = 0.0):
    """A square floor [0, box]^2 at height ``z``: (vertices, faces) of two triangles."""
    verts = np.array([(0.0, 0.0, z), (box, 0.0, z), (box, box, z), (0.0, box, z)])
    return verts, np.array([(0, 1, 2), (0, 2, 3)])


def hopper_scene(x, rad, v, w, box: float, orifice: float, fricr: float) -> wdem.Scene:
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact_law(fricr))
    scene.add_spheres(x, rad, material=mat, velocities=v, angular_velocities=w)
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box, 0), (0, -1, 0))
    scene.add_plane((0, 0, -box), (0, 0, 1))  # the bin's floor
    floor = holed_floor(box, orifice * box) if orifice > 0 else full_floor(box)
    scene.add_mesh(floor, coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.215), name="floor")
    return scene


def drum_fill(n: int, seed: int = 0):
    """About ``n`` sphere centres on a jittered cubic lattice (pitch 2.2 R) in the lower part of a
    drum (axis y) of radius ``R_d`` and length ``R_d / 2`` filled to 40% at a packing of 0.6;
    returns (positions, radii, R_d)."""
    d = 2.0 * R
    r_drum = (n * (math.pi / 6.0) * d**3 / (0.6 * 0.4 * math.pi * 0.5)) ** (1.0 / 3.0)
    length = 0.5 * r_drum
    a = 2.2 * R
    rng = np.random.default_rng(seed)
    r_in = r_drum - 0.7 * a
    g = np.arange(-r_in, r_in + 1e-12, a)
    gy = np.arange(-0.5 * length + 0.7 * a, 0.5 * length - 0.7 * a + 1e-12, a)
    gx, gz = np.meshgrid(g, g, indexing="ij")
    keep = gx**2 + gz**2 <= r_in**2
    xz = np.column_stack([gx[keep], gz[keep]])
    xz = xz[np.argsort(xz[:, 1], kind="stable")]  # lowest sites first
    per_layer = len(gy)
    sites = np.repeat(xz, per_layer, axis=0)
    ys = np.tile(gy, len(xz))
    pos = np.column_stack([sites[:, 0], ys, sites[:, 1]])[:n]
    pos = pos + rng.uniform(-0.08, 0.08, pos.shape) * R
    rad = R * rng.uniform(0.9, 1.0, len(pos))
    return pos, rad, r_drum


def drum_scene(x, rad, r_drum: float, omega: float, fricr: float) -> wdem.Scene:
    import trimesh

    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact_law(fricr))
    scene.add_spheres(x, rad, material=mat)
    drum = trimesh.creation.cylinder(radius=r_drum, height=0.5 * r_drum, sections=128)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1.0, 0.0, 0.0]))
    scene.add_mesh(drum, coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.215),
                   motion=wdem.RigidMotion(angular_velocity=omega, axis=(0.0, 1.0, 0.0), center=(0.0, 0.0, 0.0)),
                   name="drum")
    return scene


def locality(sim) -> tuple[float, float]:
    """Median and 90th percentile of |i - j| over the candidate pairs of the lists (device slots)."""
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    owner = np.repeat(np.arange(sim.n), cnt)
    first = np.repeat(np.cumsum(cnt) - cnt, cnt)
    j = nbr[np.repeat(off, cnt) + (np.arange(int(cnt.sum())) - first)]
    pairs = j < sim.n
    d = np.abs(owner[pairs] - j[pairs])
    return float(np.median(d)), float(np.percentile(d, 90))


def profile_rebuild(sim) -> dict:
    """GPU time [ms] of each kernel of one list rebuild from the current state (launched directly,
    timed with ``wp.timing_begin``), summed by kernel name."""
    sim.rebuild_lists()  # warm: every kernel loaded
    wp.synchronize_device(sim.device)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    sim.rebuild_lists()
    results = wp.timing_end()
    out = {}
    for r in results:
        name = r.name.split("(")[0].replace("forward kernel ", "").strip()
        out[name] = out.get(name, 0.0) + r.elapsed
    return out


def profile_steps(sim, steps: int = 200) -> dict:
    """GPU time [ms] per step of each kernel over ``steps`` steps launched without a graph."""
    graph = sim.use_graph
    sim.use_graph = False
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    sim.step(steps)
    results = wp.timing_end()
    sim.use_graph = graph
    out = {}
    for r in results:
        name = r.name.split("(")[0].replace("forward kernel ", "").strip()
        out[name] = out.get(name, 0.0) + r.elapsed / steps
    return out


def with_scheme(scene, scheme: str | None):
    """The scene with its contact law's onset scheme set (None: the default)."""
    if scheme:
        scene.contact = dataclasses.replace(scene.contact, scheme=scheme)
    return scene


def kernel_props(sim) -> dict:
    """The step kernel's registers and local memory per thread and its block size (CUDA; else {})."""
    if not sim.device.is_cuda or not hasattr(wp, "get_cuda_kernel_properties"):
        return {}
    block = sim.launch_options["block_dim"]
    p = wp.get_cuda_kernel_properties(sim.step_kernel, sim.device, block_dim=block)
    return {"registers": p.get("register_count"), "local_bytes": p.get("local_memory_size"), "block_dim": block}


def timed_run(scene, args, sort_every: int, case: str, skin: float | None = None, fast_skin=None,
              partial: bool = False) -> dict:
    scene = with_scheme(scene, args.scheme)
    sim = scene.build(device=args.device, dt=1e-5, sort_every=sort_every, checks="off", skin=skin, fast_skin=fast_skin,
                      partial_builds=partial or None, half_list=False if partial else None)
    if args.wall_block_dim and sim.walls is not None:
        sim.walls.block_dim = args.wall_block_dim  # CUDA threads per block of the wall contact kernel
    sim.step(200)  # compilation, first builds, graph capture
    wp.synchronize_device(sim.device)
    samples = []
    done, k = 0, 0
    t_all = time.perf_counter()
    wall = 0.0
    while done < args.steps:
        b0 = sim.stats().list_builds
        t = time.perf_counter()
        sim.step(args.chunk)
        wp.synchronize_device(sim.device)
        dt = time.perf_counter() - t
        wall += dt
        done += args.chunk
        st = sim.stats()
        s = {"t": sim.time, "rate": sim.n * args.chunk / dt, "builds": st.list_builds - b0,
             "sorts": sim.sorts, "redone": st.steps_redone, "rows_rebuilt": sim.rows_rebuilt() / sim.n,
             "fast_lists": sim.fast_lists}
        if args.probe and k % args.probe == 0:
            s["locality_median"], s["locality_p90"] = locality(sim)
            # the share of the spheres faster than the fast lists' v_fast (wdem.Simulation.FAST_AUTO_SHARE)
            s["fast_share"] = float(np.mean(np.linalg.norm(sim.velocities(), axis=1) > sim.fast_speed))
            if case == "hopper":
                s["discharged"] = float(np.mean(sim.positions()[:, 2] < 0.0))
        samples.append(s)
        k += 1
        print(f"  {case} sort_every={sort_every}: t = {s['t']:.3f} s  {s['rate']:.3e} particle-steps/s  "
              f"builds {s['builds']}  redone {s['redone']}  rows rebuilt at the last {s['rows_rebuilt']:.3f}"
              + ("  fast lists" if s["fast_lists"] else "") + (f"  |i-j| median {s['locality_median']:.0f}" if "locality_median" in s else "")
              + (f"  discharged {s['discharged']:.3f}" if "discharged" in s else "")
              + (f"  fast share {s['fast_share']:.3f}" if "fast_share" in s else ""), flush=True)
    rates = np.array([s["rate"] for s in samples])
    prof = {}
    if args.profile and sim.device.is_cuda:
        prof = profile_rebuild(sim)
        total = sum(prof.values())
        print(f"  one rebuild at t = {sim.time:.3f} s ({sim.rows_rebuilt() / sim.n:.3f} of the rows rebuilt: partial "
              f"builds, a second build at once rebuilds few): {total:.3f} ms GPU time: "
              + ", ".join(f"{k} {v:.3f}" for k, v in sorted(prof.items(), key=lambda kv: -kv[1])), flush=True)
        per_step = profile_steps(sim)
        prof = {"rebuild": prof, "per_step": per_step}
        print(f"  per step (200 steps, no graph, the builds among them included): {sum(per_step.values()):.3f} ms: "
              + ", ".join(f"{k} {v:.3f}" for k, v in sorted(per_step.items(), key=lambda kv: -kv[1])[:8]), flush=True)
    kp = kernel_props(sim)
    if kp:
        print(f"  step kernel: {kp['registers']} registers, {kp['local_bytes']} B local, block {kp['block_dim']}",
              flush=True)
    entries = sim.stats().pair_list_entries / sim.n
    print(f"  row entries per sphere at the last build: {entries:.2f}", flush=True)
    on = [s["t"] for s in samples if s["fast_lists"]]
    if on and not fast_skin:
        print(f"  fast lists switched on by the simulation (fast_skin=None) before t = {on[0]:.3f} s", flush=True)
    return {"case": case, "sort_every": sort_every, "skin": sim.skin, "fast_skin": sim.fast_skin,
            "fast_lists_from_t": on[0] if on else None,
            "fast_steps": sim.fast_steps, "rebuild_ms": prof,
            "partial_builds": bool(partial), "rows_rebuilt_last": sim.rows_rebuilt() / sim.n,
            "n": sim.n, "steps": done,
            "wall_block_dim": sim.walls.block_dim if sim.walls is not None else None,
            "entries_per_sphere": entries,
            "step_kernel": kp,
            "wall_s": wall,
            "mean_rate": sim.n * done / wall, "min_rate": float(rates.min()), "sorts": sim.sorts,
            "wall_total_s": time.perf_counter() - t_all, "samples": samples}


def settled_rate(x, rad, box, v, w, args) -> float:
    scene = with_scheme(bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=args.fricr), args.scheme)
    sim = scene.build(device=args.device, dt=1e-5)
    sim.step(200)
    wp.synchronize_device(sim.device)
    t = time.perf_counter()
    sim.step(args.settled_steps)
    wp.synchronize_device(sim.device)
    rate = sim.n * args.settled_steps / (time.perf_counter() - t)
    print(f"  settled bed: row entries per sphere at the last build: {sim.stats().pair_list_entries / sim.n:.2f}",
          flush=True)
    if args.profile and sim.device.is_cuda:
        per_step = profile_steps(sim)
        print(f"  settled bed per step (200 steps, no graph): {sum(per_step.values()):.3f} ms: "
              + ", ".join(f"{k} {v:.3f}" for k, v in sorted(per_step.items(), key=lambda kv: -kv[1])[:8]), flush=True)
    kp = kernel_props(sim)
    if kp:
        print(f"  settled bed's step kernel: {kp['registers']} registers, {kp['local_bytes']} B local, "
              f"block {kp['block_dim']}", flush=True)
    return rate


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=20, help="SIDE^3 spheres in the bed and the drum")
    ap.add_argument("--case", nargs="+", default=["hopper", "drum"],
                    choices=["hopper", "drum", "mesh-floor", "idle-wall", "settled"],
                    help="mesh-floor, idle-wall: the settled bed on a mesh floor, or with a mesh wall far away "
                         "(what walls cost without flow); settled: the settled bed itself, timed as the flowing "
                         "cases (e.g. at another --skin)")
    ap.add_argument("--steps", type=int, default=2000, help="steps of each flowing run (dt = 1e-5 s)")
    ap.add_argument("--chunk", type=int, default=500, help="steps per rate sample")
    ap.add_argument("--probe", type=int, default=4, help="chunks between locality probes (0: none)")
    ap.add_argument("--sort-every", type=int, nargs="+", default=[0, 1000], help="re-sort intervals to run [steps]")
    ap.add_argument("--settled-steps", type=int, default=2000, help="steps of the settled bed's timing")
    ap.add_argument("--orifice", type=float, default=0.3, help="hopper orifice side / box side")
    ap.add_argument("--omega", type=float, default=1.5, help="drum angular velocity [rad/s]")
    ap.add_argument("--fricr", type=float, default=0.01)
    ap.add_argument("--scheme", default=None, choices=["resolved", "plain"],
                    help="the contact law's onset scheme in every scene, the settled bed's too (default: wdem's)")
    ap.add_argument("--bed-cache", default=None, help="an .npz for the settled bed (as throughput.py)")
    ap.add_argument("--skin", type=float, nargs="+", default=[0.0],
                    help="neighbour-list skins to run, in median radii (0: wdem's default, 0.2)")
    ap.add_argument("--fast-skin", type=float, nargs="+", default=[0.0],
                    help="fast lists' extra margin to run, in largest radii (Scene.build(fast_skin=...)); 0: wdem's "
                         "default (None: on CUDA fast lists switch on by themselves when builds come often and few "
                         "spheres are fast, Simulation.FAST_AUTO_BUILDS), -1: off (one skin, fast_skin=False)")
    ap.add_argument("--fast-steps", type=int, nargs="+", default=[0],
                    help="fast lists: runs with a sphere fast when it would use its half skin in fewer steps than "
                         "this (wdem.Simulation.FAST_STEPS; 0: wdem's default, 150 on CUDA, 50 on the CPU)")
    ap.add_argument("--keep-fast", type=int, nargs="+", default=[0],
                    help="fast lists on CUDA: runs with this many candidates kept per sphere by the count for the fill "
                         "(wdem.Simulation.KEEP_CUDA_FAST; 0: wdem's default)")
    ap.add_argument("--partial", type=int, nargs="+", default=[0],
                    help="runs with partial list builds (1) or full ones (0) (Scene.build(partial_builds=True), "
                         "full lists)")
    ap.add_argument("--contacts-first", type=int, nargs="+", default=[1], choices=[0, 1],
                    help="rows list the spheres in contact at the build first (1, wdem's default with full lists) "
                         "or by id alone (0): wdem.Simulation.CONTACTS_FIRST; several values: the settled bed and "
                         "every run again for each, in turn")
    ap.add_argument("--row-slice", type=int, nargs="+", default=[0],
                    help="sliced pair rows, wdem.Simulation.ROW_SLICE (0: wdem's default, 1: consecutive slots; e.g. "
                         "8); several values: the settled bed and every run again for each, in turn")
    ap.add_argument("--list-unroll", type=int, nargs="+", default=[0],
                    help="Warp's max_unroll for the list count and fill (wdem.Simulation.LIST_UNROLL; 0: wdem's "
                         "choice, 1 on CUDA); several values: every run again for each")
    ap.add_argument("--profile", action="store_true", help="time one rebuild's kernels after each run (CUDA)")
    ap.add_argument("--warm-steps", type=int, default=0,
                    help="steps of an untimed run of each case first, so that kernels the run switches to "
                         "(e.g. the list build keeping its candidates once builds come often) are compiled "
                         "beforehand, as the 200 warm-up steps do for the first ones (Warp caches them on disk)")
    ap.add_argument("--wall-block-dim", type=int, default=None,
                    help="CUDA threads per block of the mesh-wall contact kernel (default: wdem's, 128)")
    ap.add_argument("--json", default=None, help="append each run as one JSON line to this file")
    ap.add_argument("--log-level", default="warning", choices=["debug", "info", "warning"],
                    help="wdem's log messages to print (info: list and buffer growth, the fast-list switch)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(message)s")
    wp.config.quiet = True
    settle = 0.4 * max(1.0, args.side / 30.0)
    x, rad, box, v, w = settled_bed_cached(args.side, args.device, settle, args.fricr, args.bed_cache)
    idx = wdem.spatial_order(x, cell=2.0 * float(rad.max()))
    x, rad, v, w = x[idx], rad[idx], v[idx], w[idx]
    results = []
    for first in args.contacts_first:
        wdem.Simulation.CONTACTS_FIRST = bool(first)
        for sliced in args.row_slice:
            wdem.Simulation.ROW_SLICE = sliced or None
            results += timed_runs(args, x, rad, box, v, w)
    return results


def timed_runs(args, x, rad, box, v, w) -> list:
    """The settled bed's rate, then every flowing run asked for, each against it."""
    ref = settled_rate(x, rad, box, v, w, args)
    print(f"settled bed N={len(x)}: {ref:.3e} particle-steps/s"
          + (f" (contacts first {int(wdem.Simulation.CONTACTS_FIRST)})" if len(args.contacts_first) > 1 else "")
          + (f" (ROW_SLICE {wdem.Simulation.ROW_SLICE or 'default'})" if len(args.row_slice) > 1 else ""),
          flush=True)
    results = []
    runs = [(case, sort_every, skin, fast, fs, part, kf, lu) for case in args.case for skin in args.skin
            for fast in args.fast_skin
            for fs in (args.fast_steps if fast >= 0 else [0]) for kf in (args.keep_fast if fast >= 0 else [0])
            for part in args.partial for sort_every in args.sort_every
            for lu in args.list_unroll]
    warmed = set()
    keep_default = wdem.Simulation.KEEP_CUDA_FAST
    for case, sort_every, skin, fast, fs, part, kf, lu in runs:
        wdem.Simulation.LIST_UNROLL = lu or None
        wdem.Simulation.KEEP_CUDA_FAST = kf if kf > 0 else keep_default
        wdem.Simulation.FAST_STEPS = fs or None
        if case == "hopper":
            scene = hopper_scene(x, rad, v, w, box, args.orifice, args.fricr)
        elif case == "mesh-floor":  # the settled bed on a mesh floor without a hole: walls at work, no flow
            scene = hopper_scene(x, rad, v, w, box, 0.0, args.fricr)
        elif case == "settled":
            scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=args.fricr)
        elif case == "idle-wall":  # the settled bed with a mesh wall far below it: the wall path's own cost
            scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=args.fricr)
            scene.add_mesh(full_floor(box, z=-box), coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.215),
                           name="idle")
        else:
            xd, rd, r_drum = drum_fill(len(x))
            o = wdem.spatial_order(xd, cell=2.0 * float(rd.max()))
            scene = drum_scene(xd[o], rd[o], r_drum, args.omega, args.fricr)
        if args.warm_steps and case not in warmed:
            warm = with_scheme(scene, args.scheme).build(device=args.device, dt=1e-5, checks="off")
            warm.step(args.warm_steps)
            wp.synchronize_device(warm.device)
            del warm
            warmed.add(case)
        res = timed_run(scene, args, sort_every, case, skin * float(np.median(rad)) if skin > 0 else None,
                        fast * float(rad.max()) if fast > 0 else (False if fast < 0 else None), bool(part))
        res.update(settled_rate=ref, device_name=wp.get_device(args.device).name, scheme=args.scheme or "default",
                   mean_vs_settled=res["mean_rate"] / ref, min_vs_settled=res["min_rate"] / ref)
        res["keep_cuda_fast"] = wdem.Simulation.KEEP_CUDA_FAST
        res["contacts_first"] = bool(wdem.Simulation.CONTACTS_FIRST)
        res["list_unroll"] = lu
        print(f"{case} N={res['n']} sort_every={sort_every} partial={int(bool(part))} skin={res['skin']:.3g} "
              f"fast_skin={res['fast_skin']:.3g} keep_fast={res['keep_cuda_fast']} "
              f"fast_steps={res['fast_steps']} list_unroll={lu}: mean {res['mean_rate']:.3e} "
              f"({res['mean_vs_settled']:.3f} of settled), lowest chunk {res['min_rate']:.3e} "
              f"({res['min_vs_settled']:.3f}), {res['sorts']} sorts, {res['wall_s']:.1f} s", flush=True)
        results.append(res)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(res) + "\n")
    return results


if __name__ == "__main__":
    main()
